//! pbrt-v4's built-in named spectra (`"spectrum eta" "metal-Au-eta"`, `"glass-BK7"`,
//! `"stdillum-D65"`, ...).

use glam::Vec3;

use super::named_data::NAMED;
use super::piecewise::{PiecewiseLinear, interpolate};
use super::{Spectrum, illuminant_to_rgb, reflectance_to_rgb};

/// What a named spectrum measures, which decides how it becomes RGB.
///
/// pbrt treats the roles differently (illuminants are normalised to luminance 1, material
/// quantities are not), so callers need to know the role without parsing the name.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum NamedKind {
    /// Real part of a conductor's complex index of refraction (`metal-*-eta`).
    ConductorEta,
    /// Imaginary part (absorption) of a conductor's index of refraction (`metal-*-k`).
    ConductorK,
    /// Index of refraction of a dielectric (`glass-*`).
    DielectricEta,
    /// An emission spectrum (`stdillum-*`), stored normalised to luminance 1 as pbrt does.
    Illuminant,
}

/// One of pbrt-v4's named spectra: a static (wavelength nm, value) table.
///
/// Callers both project it to RGB (a conductor's eta/k) and evaluate it at one wavelength (a
/// glass's eta at 550 nm for an RGB dielectric), so the raw table is exposed, not only its
/// RGB.
#[derive(Debug)]
pub struct NamedSpectrum {
    pub(super) name: &'static str,
    pub(super) kind: NamedKind,
    pub(super) lambdas: &'static [f32],
    pub(super) values: &'static [f32],
}

impl NamedSpectrum {
    /// The pbrt name, e.g. `"metal-Au-eta"`.
    pub fn name(&self) -> &'static str {
        self.name
    }

    /// What the spectrum measures.
    pub fn kind(&self) -> NamedKind {
        self.kind
    }

    /// Sample wavelengths in nm, strictly increasing.
    pub fn lambdas(&self) -> &'static [f32] {
        self.lambdas
    }

    /// Sample values, one per wavelength.
    pub fn values(&self) -> &'static [f32] {
        self.values
    }

    /// Linear sRGB for its role: [`illuminant_to_rgb`] for illuminants (luminance 1, to be
    /// multiplied by the light's `scale`), [`reflectance_to_rgb`] for eta and k.
    pub fn rgb(&self) -> Vec3 {
        match self.kind {
            NamedKind::Illuminant => illuminant_to_rgb(self),
            NamedKind::ConductorEta | NamedKind::ConductorK | NamedKind::DielectricEta => {
                reflectance_to_rgb(self)
            }
        }
    }

    /// An owned copy, for code that stores user spectra and named ones the same way.
    pub fn to_piecewise_linear(&self) -> PiecewiseLinear {
        PiecewiseLinear::new(self.lambdas.to_vec(), self.values.to_vec())
            .expect("built-in tables are valid (checked by tests)")
    }
}

impl Spectrum for NamedSpectrum {
    /// pbrt's piecewise-linear rule: interpolated inside the table, zero outside.
    fn eval(&self, lambda: f32) -> f32 {
        interpolate(self.lambdas, self.values, lambda)
    }
}

/// Looks up a pbrt-v4 named spectrum (case-sensitive, as in pbrt). `None` means the string is
/// not a built-in name; pbrt would then try it as an `.spd` file path.
pub fn named_spectrum(name: &str) -> Option<&'static NamedSpectrum> {
    NAMED.iter().find(|s| s.name == name)
}

/// All built-in names, in pbrt's order, for "unknown spectrum; known names are ..." messages.
pub fn named_spectrum_names() -> impl Iterator<Item = &'static str> {
    NAMED.iter().map(|s| s.name)
}

#[cfg(test)]
mod tests {
    use super::super::{CIE_Y_INTEGRAL, Constant, cie_data};
    use super::*;

    const EXPECTED: [&str; 36] = [
        "metal-Ag-eta",
        "metal-Ag-k",
        "metal-Al-eta",
        "metal-Al-k",
        "metal-Au-eta",
        "metal-Au-k",
        "metal-Cu-eta",
        "metal-Cu-k",
        "metal-CuZn-eta",
        "metal-CuZn-k",
        "metal-MgO-eta",
        "metal-MgO-k",
        "metal-TiO2-eta",
        "metal-TiO2-k",
        "glass-BK7",
        "glass-BAF10",
        "glass-FK51A",
        "glass-LASF9",
        "glass-F5",
        "glass-F10",
        "glass-F11",
        "stdillum-A",
        "stdillum-D50",
        "stdillum-D65",
        "stdillum-F1",
        "stdillum-F2",
        "stdillum-F3",
        "stdillum-F4",
        "stdillum-F5",
        "stdillum-F6",
        "stdillum-F7",
        "stdillum-F8",
        "stdillum-F9",
        "stdillum-F10",
        "stdillum-F11",
        "stdillum-F12",
    ];

    /// The first 8 lines of the scene asset killeroo-gold/spds/Au.eta.spd and Au.k.spd, which
    /// are pbrt's gold data; checks our transcription without needing the file.
    const AU_ETA_SPD_HEAD: &str = "298.757050 1.795000\n302.400421 1.812000\n\
        306.133759 1.822625\n309.960449 1.830000\n313.884003 1.837125\n317.908142 1.840000\n\
        322.036835 1.834250\n326.274139 1.824000\n";

    #[test]
    fn every_expected_name_exists_with_a_valid_table() {
        let names: Vec<&str> = named_spectrum_names().collect();
        assert_eq!(names.len(), EXPECTED.len());
        for name in EXPECTED {
            let s = named_spectrum(name).unwrap_or_else(|| panic!("{name} missing"));
            assert_eq!(s.name(), name);
            assert!(names.contains(&name));
            assert_eq!(s.lambdas().len(), s.values().len(), "{name}");
            assert!(s.lambdas().windows(2).all(|w| w[0] < w[1]), "{name}");
            assert!(s.values().iter().all(|v| v.is_finite()), "{name}");
            // Every table covers most of the visible range.
            assert!(
                s.lambdas()[0] <= 380.0 && *s.lambdas().last().unwrap() >= 760.0,
                "{name}"
            );
            let rgb = s.rgb();
            assert!(rgb.is_finite(), "{name}: {rgb}");
            let expected_kind = if name.starts_with("stdillum-") {
                NamedKind::Illuminant
            } else if name.starts_with("glass-") {
                NamedKind::DielectricEta
            } else if name.ends_with("-eta") {
                NamedKind::ConductorEta
            } else {
                NamedKind::ConductorK
            };
            assert_eq!(s.kind(), expected_kind, "{name}");
            assert_eq!(s.to_piecewise_linear().values(), s.values());
        }
        assert!(
            named_spectrum("metal-au-eta").is_none(),
            "lookup is case-sensitive"
        );
        assert!(named_spectrum("spds/Au.eta.spd").is_none());
    }

    #[test]
    fn illuminants_are_normalised_to_luminance_one() {
        for s in NAMED.iter().filter(|s| s.kind == NamedKind::Illuminant) {
            let y: f64 = (0..cie_data::CIE_SAMPLES)
                .map(|i| f64::from(s.eval(360.0 + i as f32)) * f64::from(cie_data::CIE_Y[i]))
                .sum();
            let rel = y / f64::from(CIE_Y_INTEGRAL) - 1.0;
            assert!(
                rel.abs() < 1e-5,
                "{}: relative luminance error {rel}",
                s.name
            );
        }
    }

    #[test]
    fn gold_matches_the_scene_spd_excerpt() {
        let spd = super::super::parse_spd_text(AU_ETA_SPD_HEAD, "Au.eta.spd".as_ref()).unwrap();
        let au = named_spectrum("metal-Au-eta").unwrap();
        for (i, (&l, &v)) in spd.lambdas().iter().zip(spd.values()).enumerate() {
            assert_eq!(au.lambdas()[i], l);
            assert_eq!(au.values()[i], v);
        }
    }

    /// Full check against the scene files when the shared scene folder sits beside the
    /// repository (it does on developer machines and in CI); prints a note otherwise.
    #[test]
    fn gold_matches_the_scene_spd_files() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../shared/scenes/killeroo-gold/spds");
        if !dir.is_dir() {
            eprintln!(
                "note: {} not found; full Au .spd comparison skipped",
                dir.display()
            );
            return;
        }
        for (file, name) in [("Au.eta.spd", "metal-Au-eta"), ("Au.k.spd", "metal-Au-k")] {
            let spd = super::super::read_spd_file(&dir.join(file)).unwrap();
            let named = named_spectrum(name).unwrap();
            assert_eq!(spd.lambdas(), named.lambdas(), "{file}");
            assert_eq!(spd.values(), named.values(), "{file}");
            // Same data, so the same RGB.
            assert_eq!(reflectance_to_rgb(&spd), named.rgb());
        }
    }

    #[test]
    fn glass_and_metal_point_values() {
        // Table knots, straight from pbrt's data.
        assert_eq!(
            named_spectrum("glass-BK7").unwrap().eval(542.0),
            1.518_933_5
        );
        assert_eq!(named_spectrum("metal-CuZn-k").unwrap().eval(550.0), 2.765);
        // Interpolated between 542 (1.5189335) and 564 (1.5178426).
        let bk7 = named_spectrum("glass-BK7").unwrap().eval(550.0);
        assert!((bk7 - 1.518_537).abs() < 1e-5, "{bk7}");
        // Zero outside the table, like pbrt.
        assert_eq!(named_spectrum("glass-BK7").unwrap().eval(299.0), 0.0);
        assert_eq!(named_spectrum("metal-Au-eta").unwrap().eval(900.0), 0.0);
    }

    /// Prints the RGB table for the report (`cargo test -- --nocapture`) and pins the values
    /// so a data or weighting change is noticed.
    #[test]
    fn metal_rgb_table() {
        println!("{:<8} {:>26} {:>26}", "metal", "eta (r g b)", "k (r g b)");
        for metal in ["Ag", "Al", "Au", "Cu", "CuZn", "MgO", "TiO2"] {
            let eta = named_spectrum(&format!("metal-{metal}-eta")).unwrap().rgb();
            let k = named_spectrum(&format!("metal-{metal}-k")).unwrap().rgb();
            println!(
                "{metal:<8} {:>8.4} {:>8.4} {:>8.4} {:>8.4} {:>8.4} {:>8.4}",
                eta.x, eta.y, eta.z, k.x, k.y, k.z
            );
        }
        for glass in ["BK7", "BAF10", "FK51A", "LASF9", "F5", "F10", "F11"] {
            let s = named_spectrum(&format!("glass-{glass}")).unwrap();
            println!("glass-{glass:<6} eta(550 nm) = {:.5}", s.eval(550.0));
        }
        // Pinned: our D65-weighted gold (see the module docs for why D65).
        let eta = named_spectrum("metal-Au-eta").unwrap().rgb();
        let k = named_spectrum("metal-Au-k").unwrap().rgb();
        assert!(
            (eta - Vec3::new(0.0800, 0.4047, 1.5614))
                .abs()
                .max_element()
                < 1e-3,
            "{eta}"
        );
        assert!(
            (k - Vec3::new(3.3904, 2.5038, 1.7709)).abs().max_element() < 1e-3,
            "{k}"
        );
    }

    /// RGB renderers (Mitsuba, Tungsten) publish gold as eta ~ (0.143, 0.374, 1.442),
    /// k ~ (3.983, 2.386, 1.603): that is the same data weighted by equal energy instead of
    /// D65 (XYZ = sum of s * cmf / sum of ybar, then to sRGB). Reproducing them checks both
    /// our tables and the projection pipeline.
    #[test]
    fn equal_energy_weighting_reproduces_published_gold() {
        let e_weighted = |name: &str| {
            let s = named_spectrum(name).unwrap();
            super::super::xyz_to_linear_srgb(super::super::spectrum_to_xyz(s))
        };
        let eta = e_weighted("metal-Au-eta");
        let k = e_weighted("metal-Au-k");
        println!("equal-energy gold eta = {eta}, k = {k}");
        assert!(
            (eta - Vec3::new(0.143, 0.374, 1.442)).abs().max_element() < 5e-3,
            "{eta}"
        );
        assert!(
            (k - Vec3::new(3.983, 2.386, 1.603)).abs().max_element() < 5e-3,
            "{k}"
        );
    }

    /// Normal-incidence Fresnel reflectance of a conductor.
    fn f0(eta: f32, k: f32) -> f32 {
        ((eta - 1.0).powi(2) + k * k) / ((eta + 1.0).powi(2) + k * k)
    }

    /// How far an RGB conductor built from the projected eta and k is from pbrt's spectral
    /// result, at normal incidence: RGB of the spectral F0 versus F0 of the RGB eta/k.
    #[test]
    fn conductor_f0_error_of_rgb_eta_k() {
        for metal in ["Ag", "Al", "Au", "Cu", "CuZn"] {
            let eta = named_spectrum(&format!("metal-{metal}-eta")).unwrap();
            let k = named_spectrum(&format!("metal-{metal}-k")).unwrap();
            let spectral = super::super::conductor_f0_rgb(eta, k);
            let (e, kk) = (eta.rgb(), k.rgb());
            let from_rgb = Vec3::new(f0(e.x, kk.x), f0(e.y, kk.y), f0(e.z, kk.z));
            let err = (spectral - from_rgb).abs().max_element();
            println!(
                "{metal:<5} F0 spectral {spectral:.4}  from RGB eta/k {from_rgb:.4}  max err {err:.4}"
            );
            assert!(err < 0.05, "{metal}: {spectral} vs {from_rgb}");
        }
        // Pinned gold F0, and a dielectric check: glass at eta 1.5 has F0 = 0.04.
        let au = super::super::conductor_f0_rgb(
            named_spectrum("metal-Au-eta").unwrap(),
            named_spectrum("metal-Au-k").unwrap(),
        );
        assert!(
            (au - Vec3::new(1.0219, 0.7825, 0.3434)).abs().max_element() < 1e-3,
            "{au}"
        );
        let glass = super::super::conductor_f0_rgb(&Constant(1.5), &Constant(0.0));
        assert!(
            (glass - Vec3::splat(0.04)).abs().max_element() < 1e-6,
            "{glass}"
        );
    }
}
