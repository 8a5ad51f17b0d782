//! pbrt-v4 spectra turned into rayfarm's linear sRGB (Rec.709 primaries, D65 white).
//!
//! pbrt-v4 is spectral; rayfarm is RGB. Scenes still give colours as spectra (inline
//! `"spectrum"` pairs, `.spd` files, named spectra such as `"metal-Au-eta"`, `"blackbody"`),
//! so each one is projected once, at load time, to the RGB that pbrt's film would record for
//! it. pbrt treats spectra differently by role, hence two projections:
//!
//! * [`reflectance_to_rgb`]: reflectances, transmittances and unbounded material quantities
//!   (conductor eta and k, glass eta). Seen under D65 and normalised by D65's luminance, so a
//!   constant spectrum `c` becomes `(c, c, c)`.
//! * [`illuminant_to_rgb`]: emission given as a spectrum (`"spectrum L"`, `stdillum-*`,
//!   [`blackbody_rgb`]). pbrt divides a light's `scale` by the spectrum's photometric integral
//!   `∫ L ȳ dλ` (`scale /= SpectrumToPhotometric(L)` in the lights' `Create` functions in
//!   lights.cpp: area, distant, point, spot, projection, goniometric, uniform infinite), so only
//!   the spectrum's *shape* matters: the result has luminance 1, and the emitted radiance in
//!   rayfarm is `scale * illuminant_to_rgb(s)`.
//!
//! What pbrt-v4 records for a directly visible emitter with `"float scale" [s]`, default film
//! (`Film "rgb"`, sensor `cie1931`, no white balance, `iso` 100, exposure 1, so imaging ratio
//! 1): the `cie1931` `PixelSensor` returns `∫ L(λ) (x̄, ȳ, z̄) dλ` with no further
//! normalisation, and `RGBFilm` maps that XYZ to sRGB. Hence:
//!
//! * `"rgb L" [r g b]`: pbrt builds `RGBIlluminantSpectrum` = (sigmoid spectrum of the rgb) ×
//!   (sRGB's D65, normalised to Y = 1) and divides `scale` by the photometric integral of the
//!   *D65 part only*. Pixel = `s * (r, g, b)` up to pbrt's RGB→spectrum table round trip
//!   (exact for greys). rayfarm: emit `s * rgb`; no function here is needed.
//! * `"spectrum L"` (inline pairs, `.spd` file or a named spectrum): pixel =
//!   `s * illuminant_to_rgb(L)`; the absolute level of `L` is irrelevant (pairs at 50 give
//!   the same pixels as pairs at 1).
//! * `"blackbody L" [T]`: pixel = `s * blackbody_rgb(T)`, luminance `s`.
//!
//! With a non-default film, multiply by pbrt's imaging ratio `exposuretime * iso / 100`; a
//! `"whitebalance"` temperature adds a von Kries adaptation that this module does not model.
//!
//! Integration follows pbrt's `SpectrumToXYZ`: a plain sum at 1 nm steps over 360..=830 nm.

mod cie_data;
mod illum_data;
mod named;
mod named_data;
mod piecewise;

use std::sync::OnceLock;

use glam::{DMat3, DVec3, Vec3};

pub use named::{NamedKind, NamedSpectrum, named_spectrum, named_spectrum_names};
pub use piecewise::{PiecewiseLinear, SpectrumError, parse_spd_text, read_spd_file};

/// Shortest wavelength (nm) the RGB projections integrate over, as in pbrt (`Lambda_min`).
pub const LAMBDA_MIN: f32 = 360.0;
/// Longest wavelength (nm) the RGB projections integrate over, as in pbrt (`Lambda_max`).
pub const LAMBDA_MAX: f32 = 830.0;
/// pbrt's `CIE_Y_integral`: sum of ȳ over 360..=830 nm at 1 nm, the luminance of a constant 1
/// spectrum in these units (our table sums to 106.856917, within 2e-7).
pub const CIE_Y_INTEGRAL: f32 = 106.856_895;

/// Rec.709 luminance weights of linear sRGB (the Y row of the sRGB→XYZ matrix).
pub const REC709_LUMINANCE: Vec3 = Vec3::new(0.2126, 0.7152, 0.0722);

/// A function of wavelength, so every pbrt spectrum form goes through the same projections.
pub trait Spectrum {
    /// Value at wavelength `lambda` in nm.
    fn eval(&self, lambda: f32) -> f32;
}

impl<S: Spectrum + ?Sized> Spectrum for &S {
    fn eval(&self, lambda: f32) -> f32 {
        (**self).eval(lambda)
    }
}

/// The same value at every wavelength (pbrt's `ConstantSpectrum`), e.g. a scalar `eta`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Constant(pub f32);

impl Spectrum for Constant {
    fn eval(&self, _lambda: f32) -> f32 {
        self.0
    }
}

/// Clamps another spectrum to [0, 1] at every wavelength.
///
/// pbrt's `diffuse` and `coateddiffuse` clamp their reflectance per wavelength before use
/// (`Clamp(texEval(reflectance, ...), 0, 1)` in materials.h), and inline reflectance spectra
/// may exceed 1 (a test scene has `[400 0 500 8 600 15.6 700 18.4]`). Project
/// `reflectance_to_rgb(&Clamp01(&s))` to get what pbrt actually renders for such materials.
#[derive(Clone, Copy, Debug)]
pub struct Clamp01<S>(pub S);

impl<S: Spectrum> Spectrum for Clamp01<S> {
    fn eval(&self, lambda: f32) -> f32 {
        self.0.eval(lambda).clamp(0.0, 1.0)
    }
}

/// Planck's law, normalised to peak 1 like pbrt-v4's `BlackbodySpectrum`.
///
/// The peak normalisation does not change emission (which is normalised to luminance 1
/// anyway) but keeps values in [0, 1] for anyone evaluating it directly.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Blackbody {
    kelvin: f32,
    normalization: f64,
}

impl Blackbody {
    /// A blackbody at `kelvin`. A temperature that is not positive and finite emits nothing
    /// (pbrt returns 0 for `T <= 0`).
    pub fn new(kelvin: f32) -> Self {
        let t = f64::from(kelvin);
        let normalization = if t > 0.0 && t.is_finite() {
            // Wien's displacement law gives the peak wavelength.
            let peak_nm = 2.897_772_1e-3 / t * 1e9;
            1.0 / planck(peak_nm, t)
        } else {
            0.0
        };
        Self {
            kelvin,
            normalization,
        }
    }

    /// The temperature in kelvin.
    pub fn kelvin(&self) -> f32 {
        self.kelvin
    }
}

impl Spectrum for Blackbody {
    fn eval(&self, lambda: f32) -> f32 {
        if self.normalization == 0.0 {
            return 0.0;
        }
        (planck(f64::from(lambda), f64::from(self.kelvin)) * self.normalization) as f32
    }
}

/// Spectral radiance of a blackbody (W·sr⁻¹·m⁻³) with pbrt-v4's physical constants.
fn planck(lambda_nm: f64, t: f64) -> f64 {
    if t <= 0.0 || lambda_nm <= 0.0 {
        return 0.0;
    }
    const C: f64 = 299_792_458.0;
    const H: f64 = 6.626_069_57e-34;
    const KB: f64 = 1.380_648_8e-23;
    let l = lambda_nm * 1e-9;
    (2.0 * H * C * C) / (l.powi(5) * (((H * C) / (l * KB * t)).exp_m1()))
}

/// Colour-space tables, built once from the CIE data.
struct Tables {
    /// Linear sRGB → XYZ and back, built the way pbrt's `RGBColorSpace` builds them: from the
    /// Rec.709 primaries and the XYZ of the D65 *table*, so D65 maps exactly to white.
    xyz_from_rgb: DMat3,
    rgb_from_xyz: DMat3,
    /// `rgb_from_xyz · (x̄, ȳ, z̄)(λᵢ)` for each 1 nm sample: emission weights.
    rgb_cmf: Vec<DVec3>,
    /// `rgb_cmf(λᵢ) · D65(λᵢ) / Σ D65 ȳ`: reflectance weights.
    rgb_reflect: Vec<DVec3>,
}

fn tables() -> &'static Tables {
    static TABLES: OnceLock<Tables> = OnceLock::new();
    TABLES.get_or_init(|| {
        let cmf = |i: usize| {
            DVec3::new(
                f64::from(cie_data::CIE_X[i]),
                f64::from(cie_data::CIE_Y[i]),
                f64::from(cie_data::CIE_Z[i]),
            )
        };
        let d65 = named_spectrum("stdillum-D65").expect("built-in D65");
        let d65_at = |i: usize| f64::from(d65.eval(wavelength(i)));

        let mut white = DVec3::ZERO;
        for i in 0..cie_data::CIE_SAMPLES {
            white += cmf(i) * d65_at(i);
        }
        let d65_y = white.y;
        white /= d65_y;

        // Primaries as XYZ with Y = 1, scaled so that they add up to the white.
        let from_xy = |x: f64, y: f64| DVec3::new(x / y, 1.0, (1.0 - x - y) / y);
        let primaries = DMat3::from_cols(
            from_xy(0.64, 0.33),
            from_xy(0.30, 0.60),
            from_xy(0.15, 0.06),
        );
        let weights = primaries.inverse() * white;
        let xyz_from_rgb = primaries * DMat3::from_diagonal(weights);
        let rgb_from_xyz = xyz_from_rgb.inverse();

        let rgb_cmf: Vec<DVec3> = (0..cie_data::CIE_SAMPLES)
            .map(|i| rgb_from_xyz * cmf(i))
            .collect();
        let rgb_reflect = rgb_cmf
            .iter()
            .enumerate()
            .map(|(i, w)| *w * (d65_at(i) / d65_y))
            .collect();
        Tables {
            xyz_from_rgb,
            rgb_from_xyz,
            rgb_cmf,
            rgb_reflect,
        }
    })
}

// The public range and the CIE tables must agree.
const _: () = assert!(
    cie_data::CIE_LAMBDA_MIN as f32 == LAMBDA_MIN
        && cie_data::CIE_LAMBDA_MAX as f32 == LAMBDA_MAX
        && (cie_data::CIE_LAMBDA_MAX - cie_data::CIE_LAMBDA_MIN) as usize + 1
            == cie_data::CIE_SAMPLES
);

/// Wavelength (nm) of CIE sample `i`.
fn wavelength(i: usize) -> f32 {
    (cie_data::CIE_LAMBDA_MIN + i as u32) as f32
}

/// Linear sRGB of a reflectance-like or unbounded spectrum (reflectance, transmittance,
/// conductor eta and k, glass eta): `XYZ = Σ s·D65·(x̄,ȳ,z̄) / Σ D65·ȳ`, then XYZ → sRGB.
///
/// A constant `c` gives `(c, c, c)` (residual below 1e-6 for `c = 1`), so greys stay grey and
/// an RGB renderer's white reflector matches pbrt's.
pub fn reflectance_to_rgb<S: Spectrum + ?Sized>(s: &S) -> Vec3 {
    let t = tables();
    let mut rgb = DVec3::ZERO;
    for (i, w) in t.rgb_reflect.iter().enumerate() {
        rgb += *w * f64::from(s.eval(wavelength(i)));
    }
    rgb.as_vec3()
}

/// Linear sRGB of an emission spectrum, normalised to luminance 1: `XYZ = Σ s·(x̄,ȳ,z̄) / Σ s·ȳ`.
///
/// This is pbrt-v4's light normalisation (the light's `scale` is divided by the spectrum's
/// photometric integral), so a light's radiance in rayfarm is `scale * illuminant_to_rgb(L)`.
/// D65 gives (1, 1, 1). A spectrum with no positive luminance (all zero, or zero inside
/// 360..830 nm) returns `Vec3::ZERO` instead of pbrt's division by zero.
pub fn illuminant_to_rgb<S: Spectrum + ?Sized>(s: &S) -> Vec3 {
    let t = tables();
    let mut rgb = DVec3::ZERO;
    let mut y = 0.0;
    for (i, w) in t.rgb_cmf.iter().enumerate() {
        let v = f64::from(s.eval(wavelength(i)));
        rgb += *w * v;
        y += v * f64::from(cie_data::CIE_Y[i]);
    }
    if !(y > 0.0 && y.is_finite()) {
        return Vec3::ZERO;
    }
    (rgb / y).as_vec3()
}

/// Linear sRGB (luminance 1) of pbrt's `"blackbody" [kelvin]` emission; multiply by the
/// light's `scale`. A non-positive temperature gives `Vec3::ZERO`.
pub fn blackbody_rgb(kelvin: f32) -> Vec3 {
    illuminant_to_rgb(&Blackbody::new(kelvin))
}

/// Normal-incidence Fresnel reflectance (F0) of a conductor with spectral `eta` and `k`,
/// computed per wavelength as pbrt does and then projected like a reflectance.
///
/// An RGB Fresnel evaluated from `reflectance_to_rgb(eta)` and `reflectance_to_rgb(k)` is
/// close for most metals but not exact (gold's red F0 is 0.975 that way, 1.022 spectrally;
/// the spectral value exceeds 1 because gold's colour lies slightly outside sRGB), so a BSDF
/// that wants pbrt's colour can use this value to check or rescale its Fresnel term.
pub fn conductor_f0_rgb<E: Spectrum + ?Sized, K: Spectrum + ?Sized>(eta: &E, k: &K) -> Vec3 {
    struct F0<'a, E: ?Sized, K: ?Sized>(&'a E, &'a K);
    impl<E: Spectrum + ?Sized, K: Spectrum + ?Sized> Spectrum for F0<'_, E, K> {
        fn eval(&self, lambda: f32) -> f32 {
            let (n, k) = (self.0.eval(lambda), self.1.eval(lambda));
            let k2 = k * k;
            let denominator = (n + 1.0) * (n + 1.0) + k2;
            if denominator > 0.0 {
                ((n - 1.0) * (n - 1.0) + k2) / denominator
            } else {
                0.0
            }
        }
    }
    reflectance_to_rgb(&F0(eta, k))
}

/// CIE XYZ of a spectrum as pbrt's `SpectrumToXYZ` computes it: `Σ s·(x̄,ȳ,z̄) / CIE_Y_INTEGRAL`.
///
/// For callers that need pbrt's unnormalised XYZ (e.g. to compare with pbrt's own numbers).
pub fn spectrum_to_xyz<S: Spectrum + ?Sized>(s: &S) -> Vec3 {
    let mut xyz = DVec3::ZERO;
    for i in 0..cie_data::CIE_SAMPLES {
        let v = f64::from(s.eval(wavelength(i)));
        xyz += DVec3::new(
            f64::from(cie_data::CIE_X[i]),
            f64::from(cie_data::CIE_Y[i]),
            f64::from(cie_data::CIE_Z[i]),
        ) * v;
    }
    (xyz / f64::from(CIE_Y_INTEGRAL)).as_vec3()
}

/// CIE XYZ → linear sRGB (Rec.709 primaries, white = XYZ of the CIE D65 table), the matrix
/// pbrt's `RGBFilm` applies with the default sRGB colour space.
pub fn xyz_to_linear_srgb(xyz: Vec3) -> Vec3 {
    (tables().rgb_from_xyz * xyz.as_dvec3()).as_vec3()
}

/// Linear sRGB → CIE XYZ, the inverse of [`xyz_to_linear_srgb`].
pub fn linear_srgb_to_xyz(rgb: Vec3) -> Vec3 {
    (tables().xyz_from_rgb * rgb.as_dvec3()).as_vec3()
}

/// Luminance (CIE Y) of a linear sRGB colour with the Rec.709 weights, e.g. for light
/// sampling by power or Russian roulette.
pub fn luminance(rgb: Vec3) -> f32 {
    rgb.dot(REC709_LUMINANCE)
}

#[cfg(test)]
mod tests;
