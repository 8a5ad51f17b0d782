//! Tests of the RGB projections and colour-space helpers.

use glam::Vec3;

use super::*;

fn max_abs_diff(a: Vec3, b: Vec3) -> f32 {
    (a - b).abs().max_element()
}

#[test]
fn constant_one_reflectance_is_white() {
    let rgb = reflectance_to_rgb(&Constant(1.0));
    println!(
        "constant 1 -> {rgb:?}, residual {:e}",
        max_abs_diff(rgb, Vec3::ONE)
    );
    // Measured residual: 0 in f32 (asserted < 1e-6). The sRGB matrix is built from the D65 table
    // as pbrt builds it, so the D65 white maps to (1, 1, 1) up to f64 rounding.
    assert!(max_abs_diff(rgb, Vec3::ONE) < 1e-6, "{rgb}");
    let half = reflectance_to_rgb(&Constant(0.5));
    assert!(max_abs_diff(half, Vec3::splat(0.5)) < 1e-6, "{half}");
    assert_eq!(reflectance_to_rgb(&Constant(0.0)), Vec3::ZERO);
}

#[test]
fn d65_emission_is_white_with_luminance_one() {
    let d65 = named_spectrum("stdillum-D65").unwrap();
    let rgb = illuminant_to_rgb(d65);
    println!(
        "D65 -> {rgb:?}, residual {:e}",
        max_abs_diff(rgb, Vec3::ONE)
    );
    assert!(max_abs_diff(rgb, Vec3::ONE) < 1e-5, "{rgb}");
    assert_eq!(d65.rgb(), rgb);
}

#[test]
fn illuminant_projection_ignores_the_spectrum_level() {
    // The shimmer-cornell-bunny light: `"spectrum L" [400 50 500 50 600 50 700 50]`.
    let at_50 =
        PiecewiseLinear::from_interleaved(&[400., 50., 500., 50., 600., 50., 700., 50.]).unwrap();
    let at_1 =
        PiecewiseLinear::from_interleaved(&[400., 1., 500., 1., 600., 1., 700., 1.]).unwrap();
    let a = illuminant_to_rgb(&at_50);
    let b = illuminant_to_rgb(&at_1);
    println!("flat 400-700 nm emission = {a}");
    assert!(max_abs_diff(a, b) < 1e-6, "{a} vs {b}");
    assert!((luminance(a) - 1.0).abs() < 1e-3, "{a}");
    // Flat over 400-700 nm is close to equal-energy white, which is warmer than D65: red
    // above green and blue. Measured (1.2007, 0.9500, 0.9045).
    assert!(
        max_abs_diff(a, Vec3::new(1.2007, 0.9500, 0.9045)) < 1e-3,
        "{a}"
    );
}

#[test]
fn zero_emission_does_not_divide_by_zero() {
    assert_eq!(illuminant_to_rgb(&Constant(0.0)), Vec3::ZERO);
    // Entirely outside 360..830 nm.
    let uv = PiecewiseLinear::from_interleaved(&[300.0, 5.0, 350.0, 5.0]).unwrap();
    assert_eq!(illuminant_to_rgb(&uv), Vec3::ZERO);
    assert_eq!(blackbody_rgb(0.0), Vec3::ZERO);
    assert_eq!(blackbody_rgb(-100.0), Vec3::ZERO);
    assert_eq!(blackbody_rgb(f32::NAN), Vec3::ZERO);
}

#[test]
fn blackbody_colours() {
    let white = blackbody_rgb(6504.0);
    println!("blackbody 6504 K = {white}");
    assert!((luminance(white) - 1.0).abs() < 1e-3, "{white}");
    // Near white: the Planckian locus at 6504 K sits close to (not on) D65.
    assert!(max_abs_diff(white, Vec3::ONE) < 0.1, "{white}");

    let warm = blackbody_rgb(2700.0);
    println!("blackbody 2700 K = {warm}");
    assert!((luminance(warm) - 1.0).abs() < 1e-3, "{warm}");
    // Orange: red > green > blue, with little blue.
    assert!(warm.x > 1.2 && warm.x > warm.y && warm.y > warm.z, "{warm}");
    assert!(warm.z < 0.5 * warm.x, "{warm}");

    // Hotter means bluer.
    let hot = blackbody_rgb(12000.0);
    assert!(hot.z > hot.x, "{hot}");
}

#[test]
fn blackbody_is_peak_normalised_planck() {
    let b = Blackbody::new(5000.0);
    assert_eq!(b.kelvin(), 5000.0);
    // Peak (Wien) at 579.55 nm has value 1; neighbours are lower.
    let peak = 2.897_772_1e-3 / 5000.0 * 1e9;
    assert!((b.eval(peak as f32) - 1.0).abs() < 1e-5);
    assert!(b.eval(450.0) < 1.0 && b.eval(750.0) < 1.0);
    // Planck ratio between two wavelengths, computed independently.
    let ratio = f64::from(b.eval(450.0)) / f64::from(b.eval(700.0));
    let hc_k = 6.626_069_57e-34 * 299_792_458.0 / 1.380_648_8e-23;
    let planck = |l: f64| 1.0 / (l.powi(5) * ((hc_k / (l * 5000.0)).exp() - 1.0));
    let expected = planck(450e-9) / planck(700e-9);
    assert!(
        (ratio / expected - 1.0).abs() < 1e-5,
        "{ratio} vs {expected}"
    );
    assert_eq!(Blackbody::new(0.0).eval(500.0), 0.0);
}

#[test]
fn matrix_matches_the_published_srgb_matrix() {
    // IEC 61966-2-1 XYZ -> linear sRGB; ours uses the D65 table's white, so it differs in the
    // fourth decimal.
    let published = [
        [3.2406, -1.5372, -0.4986],
        [-0.9689, 1.8758, 0.0415],
        [0.0557, -0.2040, 1.0570],
    ];
    for (col, axis) in [Vec3::X, Vec3::Y, Vec3::Z].into_iter().enumerate() {
        let c = xyz_to_linear_srgb(axis);
        for (row, v) in c.to_array().into_iter().enumerate() {
            assert!(
                (v - published[row][col]).abs() < 2e-3,
                "m[{row}][{col}] = {v} vs {}",
                published[row][col]
            );
        }
    }
}

#[test]
fn colour_space_round_trip_and_luminance() {
    for rgb in [
        Vec3::new(0.2, 0.5, 0.9),
        Vec3::new(1.0, 0.0, 0.0),
        Vec3::new(3.0, 2.0, 0.1),
    ] {
        let back = xyz_to_linear_srgb(linear_srgb_to_xyz(rgb));
        assert!(max_abs_diff(back, rgb) < 1e-5, "{rgb} -> {back}");
        // Rec.709 luminance agrees with the Y of our matrix.
        let y = linear_srgb_to_xyz(rgb).y;
        assert!(
            (luminance(rgb) - y).abs() < 1e-4 * rgb.max_element(),
            "{rgb}"
        );
    }
    assert!((luminance(Vec3::ONE) - 1.0).abs() < 1e-6);
    // White point: sRGB (1,1,1) is the D65 table's XYZ, x = 0.3127, y = 0.3290.
    let w = linear_srgb_to_xyz(Vec3::ONE);
    let (x, y) = (w.x / w.element_sum(), w.y / w.element_sum());
    assert!(
        (x - 0.3127).abs() < 2e-4 && (y - 0.3290).abs() < 2e-4,
        "{x} {y}"
    );
}

#[test]
fn spectrum_to_xyz_matches_pbrt_units() {
    // pbrt: a constant 1 has Y = 1 in SpectrumToXYZ (sum of ybar / CIE_Y_integral).
    let xyz = spectrum_to_xyz(&Constant(1.0));
    assert!((xyz.y - 1.0).abs() < 1e-6, "{xyz}");
    // Equal-energy white: X = Y = Z up to the CMF normalisation.
    assert!(
        (xyz.x - 1.0).abs() < 1e-3 && (xyz.z - 1.0).abs() < 2e-3,
        "{xyz}"
    );
    let cie_sum: f64 = cie_data::CIE_Y.iter().map(|&v| f64::from(v)).sum();
    assert!(
        (cie_sum / f64::from(CIE_Y_INTEGRAL) - 1.0).abs() < 1e-6,
        "{cie_sum}"
    );
}

#[test]
fn clamp01_limits_each_wavelength() {
    let s = PiecewiseLinear::from_interleaved(&[400.0, 0.0, 500.0, 8.0, 600.0, 15.6, 700.0, 18.4])
        .unwrap();
    let c = Clamp01(&s);
    assert_eq!(c.eval(400.0), 0.0);
    assert_eq!(c.eval(406.25), 0.5);
    assert_eq!(c.eval(650.0), 1.0);
    assert_eq!(Clamp01(Constant(-2.0)).eval(500.0), 0.0);
    let rgb = reflectance_to_rgb(&c);
    println!("clamped shimmer reflectance = {rgb}");
    // 1 over 412.5-700 nm, a ramp below, zero outside 400-700 nm: near white, with one
    // channel slightly above 1 (a non-flat spectrum need not stay inside the unit cube).
    assert!(max_abs_diff(rgb, Vec3::ONE) < 0.02, "{rgb}");
}

#[test]
fn trait_objects_and_references_work() {
    let boxed: Box<dyn Spectrum> = Box::new(Constant(0.25));
    let rgb = reflectance_to_rgb(boxed.as_ref());
    assert!(max_abs_diff(rgb, Vec3::splat(0.25)) < 1e-6);
    let au = named_spectrum("metal-Au-k").unwrap();
    assert_eq!(reflectance_to_rgb(&au), reflectance_to_rgb(au));
}
