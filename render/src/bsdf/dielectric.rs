//! Glass: pbrt-v4's `DielectricBxDF` (smooth or rough, with the generalized half vector
//! for microfacet transmission) and `ThinDielectricBxDF`.

use super::frame::{abs_cos_theta, cos_theta, face_forward, reflect, refract, same_hemisphere};
use super::fresnel::fr_dielectric;
use super::microfacet::TrowbridgeReitz;
use super::{BsdfSample, BxdfFlags, SampleFlags, TransportMode};
use glam::{Vec2, Vec3};

/// Replaces a zero or non-finite index (bad input) by 1, as pbrt's materials map
/// `eta == 0` to 1.
fn sane_eta(eta: f32) -> f32 {
    if eta == 0.0 || !eta.is_finite() {
        1.0
    } else {
        eta
    }
}

/// Dielectric interface with relative index `eta` = η_inside / η_outside (inside is the
/// local `-z` side).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DielectricBxdf {
    /// Relative index of refraction.
    pub eta: f32,
    /// Microfacet roughness; effectively smooth means perfect specular R/T.
    pub distrib: TrowbridgeReitz,
}

impl DielectricBxdf {
    /// Interface with index `eta` (0 / non-finite treated as 1).
    pub fn new(eta: f32, distrib: TrowbridgeReitz) -> DielectricBxdf {
        DielectricBxdf {
            eta: sane_eta(eta),
            distrib,
        }
    }

    /// Reflection (unless index-matched) and transmission, specular or glossy.
    pub fn flags(&self) -> BxdfFlags {
        let mut fl = if self.eta == 1.0 {
            BxdfFlags::TRANSMISSION
        } else {
            BxdfFlags::REFLECTION | BxdfFlags::TRANSMISSION
        };
        fl |= if self.distrib.effectively_smooth() {
            BxdfFlags::SPECULAR
        } else {
            BxdfFlags::GLOSSY
        };
        fl
    }

    fn is_specular(&self) -> bool {
        self.eta == 1.0 || self.distrib.effectively_smooth()
    }

    /// Lobe probabilities for a Fresnel reflectance `r`, restricted by `allowed`.
    fn lobe_probs(r: f32, allowed: SampleFlags) -> (f32, f32) {
        let pr = if allowed.reflection() { r } else { 0.0 };
        let pt = if allowed.transmission() { 1.0 - r } else { 0.0 };
        (pr, pt)
    }

    /// Samples reflection or refraction, chosen in proportion to Fresnel.
    pub fn sample_f(
        &self,
        wo: Vec3,
        uc: f32,
        u: Vec2,
        mode: TransportMode,
        allowed: SampleFlags,
    ) -> Option<BsdfSample> {
        if self.is_specular() {
            let r = fr_dielectric(cos_theta(wo), self.eta);
            let t = 1.0 - r;
            let (pr, pt) = Self::lobe_probs(r, allowed);
            if !(pr > 0.0 || pt > 0.0) {
                return None;
            }
            if uc < pr / (pr + pt) {
                let wi = Vec3::new(-wo.x, -wo.y, wo.z);
                let f = Vec3::splat(r / abs_cos_theta(wi));
                return Some(BsdfSample::new(
                    f,
                    wi,
                    pr / (pr + pt),
                    BxdfFlags::SPECULAR_REFLECTION,
                ));
            }
            let (wi, etap) = refract(wo, Vec3::Z, self.eta)?;
            let mut ft = t / abs_cos_theta(wi);
            if mode == TransportMode::Radiance {
                ft /= etap * etap;
            }
            let mut s = BsdfSample::new(
                Vec3::splat(ft),
                wi,
                pt / (pr + pt),
                BxdfFlags::SPECULAR_TRANSMISSION,
            );
            s.eta = etap;
            return Some(s);
        }

        // Rough interface: visible normal, then Fresnel-weighted lobe choice.
        let wm = self.distrib.sample_wm(wo, u);
        let r = fr_dielectric(wo.dot(wm), self.eta);
        let t = 1.0 - r;
        let (pr, pt) = Self::lobe_probs(r, allowed);
        if !(pr > 0.0 || pt > 0.0) {
            return None;
        }
        if uc < pr / (pr + pt) {
            let wi = reflect(wo, wm);
            if !same_hemisphere(wo, wi) {
                return None;
            }
            let pdf = self.distrib.pdf(wo, wm) / (4.0 * wo.dot(wm).abs()) * pr / (pr + pt);
            let f = self.distrib.d(wm) * self.distrib.g(wo, wi) * r
                / (4.0 * cos_theta(wi) * cos_theta(wo)).abs();
            Some(BsdfSample::new(
                Vec3::splat(f),
                wi,
                pdf,
                BxdfFlags::GLOSSY_REFLECTION,
            ))
        } else {
            let (wi, etap) = refract(wo, wm, self.eta)?;
            if same_hemisphere(wo, wi) || wi.z == 0.0 {
                return None;
            }
            let denom = (wi.dot(wm) + wo.dot(wm) / etap).powi(2);
            let dwm_dwi = wi.dot(wm).abs() / denom;
            let pdf = self.distrib.pdf(wo, wm) * dwm_dwi * pt / (pr + pt);
            let mut ft = t
                * self.distrib.d(wm)
                * self.distrib.g(wo, wi)
                * (wi.dot(wm) * wo.dot(wm) / (cos_theta(wi) * cos_theta(wo) * denom)).abs();
            if mode == TransportMode::Radiance {
                ft /= etap * etap;
            }
            let mut s = BsdfSample::new(Vec3::splat(ft), wi, pdf, BxdfFlags::GLOSSY_TRANSMISSION);
            s.eta = etap;
            Some(s)
        }
    }

    /// The generalized half vector of `(wo, wi)` (facing `+z`), the relative index
    /// crossed and whether it is a reflection; `None` for degenerate or back-facing
    /// configurations, which have zero value and density.
    fn half_vector(&self, wo: Vec3, wi: Vec3) -> Option<(Vec3, f32, bool)> {
        let cos_o = cos_theta(wo);
        let cos_i = cos_theta(wi);
        let reflect = cos_i * cos_o > 0.0;
        let etap = if reflect {
            1.0
        } else if cos_o > 0.0 {
            self.eta
        } else {
            1.0 / self.eta
        };
        let wm = wi * etap + wo;
        if cos_i == 0.0 || cos_o == 0.0 || wm.length_squared() == 0.0 {
            return None;
        }
        let wm = face_forward(wm.normalize(), Vec3::Z);
        // Discard back-facing microfacets.
        if wm.dot(wi) * cos_i < 0.0 || wm.dot(wo) * cos_o < 0.0 {
            return None;
        }
        Some((wm, etap, reflect))
    }

    /// Microfacet reflection/transmission value (zero for the specular case).
    pub fn f(&self, wo: Vec3, wi: Vec3, mode: TransportMode) -> Vec3 {
        if self.is_specular() {
            return Vec3::ZERO;
        }
        let Some((wm, etap, is_reflect)) = self.half_vector(wo, wi) else {
            return Vec3::ZERO;
        };
        let (cos_o, cos_i) = (cos_theta(wo), cos_theta(wi));
        let fr = fr_dielectric(wo.dot(wm), self.eta);
        if is_reflect {
            let f = self.distrib.d(wm) * self.distrib.g(wo, wi) * fr / (4.0 * cos_i * cos_o).abs();
            return Vec3::splat(f);
        }
        let denom = (wi.dot(wm) + wo.dot(wm) / etap).powi(2) * cos_i * cos_o;
        let mut ft = self.distrib.d(wm)
            * (1.0 - fr)
            * self.distrib.g(wo, wi)
            * (wi.dot(wm) * wo.dot(wm) / denom).abs();
        if mode == TransportMode::Radiance {
            ft /= etap * etap;
        }
        Vec3::splat(ft)
    }

    /// Density of [`Self::sample_f`] (zero for the specular case).
    pub fn pdf(&self, wo: Vec3, wi: Vec3, _mode: TransportMode, allowed: SampleFlags) -> f32 {
        if self.is_specular() {
            return 0.0;
        }
        let Some((wm, etap, is_reflect)) = self.half_vector(wo, wi) else {
            return 0.0;
        };
        let r = fr_dielectric(wo.dot(wm), self.eta);
        let (pr, pt) = Self::lobe_probs(r, allowed);
        if !(pr > 0.0 || pt > 0.0) {
            return 0.0;
        }
        if is_reflect {
            self.distrib.pdf(wo, wm) / (4.0 * wo.dot(wm).abs()) * pr / (pr + pt)
        } else {
            let denom = (wi.dot(wm) + wo.dot(wm) / etap).powi(2);
            let dwm_dwi = wi.dot(wm).abs() / denom;
            self.distrib.pdf(wo, wm) * dwm_dwi * pt / (pr + pt)
        }
    }

    /// Roughens a near-specular interface (pbrt's regularisation).
    pub fn regularize(&mut self) {
        self.distrib.regularize();
    }
}

/// Infinitely thin glass sheet: specular reflection with the inter-reflections between
/// its two faces summed analytically, and undeviated transmission (pbrt-v4's
/// `ThinDielectricBxDF`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ThinDielectricBxdf {
    /// Index of refraction of the sheet.
    pub eta: f32,
}

impl ThinDielectricBxdf {
    /// Sheet with index `eta` (0 / non-finite treated as 1).
    pub fn new(eta: f32) -> ThinDielectricBxdf {
        ThinDielectricBxdf { eta: sane_eta(eta) }
    }

    /// Always specular reflection and transmission (as pbrt, even for `eta == 1`).
    pub fn flags(&self) -> BxdfFlags {
        BxdfFlags::REFLECTION | BxdfFlags::TRANSMISSION | BxdfFlags::SPECULAR
    }

    /// Total reflectance and transmittance of the sheet at `|cos θ|`:
    /// `R' = R + T² R / (1 − R²)`, `T' = 1 − R'`.
    pub fn reflectance_transmittance(&self, abs_cos: f32) -> (f32, f32) {
        let mut r = fr_dielectric(abs_cos, self.eta);
        let mut t = 1.0 - r;
        if r < 1.0 {
            r += t * t * r / (1.0 - r * r);
            t = 1.0 - r;
        }
        (r, t)
    }

    /// Delta lobes only: zero.
    pub fn f(&self, _wo: Vec3, _wi: Vec3, _mode: TransportMode) -> Vec3 {
        Vec3::ZERO
    }

    /// Mirror reflection or straight-through transmission, chosen by `R'`/`T'`.
    pub fn sample_f(
        &self,
        wo: Vec3,
        uc: f32,
        _u: Vec2,
        _mode: TransportMode,
        allowed: SampleFlags,
    ) -> Option<BsdfSample> {
        let (r, t) = self.reflectance_transmittance(abs_cos_theta(wo));
        let pr = if allowed.reflection() { r } else { 0.0 };
        let pt = if allowed.transmission() { t } else { 0.0 };
        if !(pr > 0.0 || pt > 0.0) {
            return None;
        }
        if uc < pr / (pr + pt) {
            let wi = Vec3::new(-wo.x, -wo.y, wo.z);
            let f = Vec3::splat(r / abs_cos_theta(wi));
            Some(BsdfSample::new(
                f,
                wi,
                pr / (pr + pt),
                BxdfFlags::SPECULAR_REFLECTION,
            ))
        } else {
            let wi = -wo;
            let f = Vec3::splat(t / abs_cos_theta(wi));
            Some(BsdfSample::new(
                f,
                wi,
                pt / (pr + pt),
                BxdfFlags::SPECULAR_TRANSMISSION,
            ))
        }
    }

    /// Delta lobes only: zero.
    pub fn pdf(&self, _wo: Vec3, _wi: Vec3, _mode: TransportMode, _allowed: SampleFlags) -> f32 {
        0.0
    }

    /// pbrt leaves this unregularised too.
    pub fn regularize(&mut self) {}
}

#[cfg(test)]
mod tests {
    use super::*;

    const M_RAD: TransportMode = TransportMode::Radiance;
    const M_IMP: TransportMode = TransportMode::Importance;

    fn smooth(eta: f32) -> DielectricBxdf {
        DielectricBxdf::new(eta, TrowbridgeReitz::new(0.0, 0.0))
    }

    /// Every sample of a smooth dielectric in Importance mode has weight
    /// `f |cos| / pdf` exactly 1 (`R + T = 1` with lobe probabilities R and T), from
    /// either side and including total internal reflection.
    #[test]
    fn smooth_importance_weights_are_one() {
        let g = smooth(1.5);
        for wo in [
            Vec3::new(0.0, 0.0, 1.0),
            Vec3::new(0.6, 0.0, 0.8),
            Vec3::new(0.3, 0.9, 0.31).normalize(),
            Vec3::new(0.5, 0.0, -0.866_025_4),
            Vec3::new(0.9, 0.0, -0.435_889_9), // beyond the critical angle: TIR
        ] {
            let mut n_refl = 0;
            for i in 0..100 {
                let uc = (i as f32 + 0.5) / 100.0;
                let s = g
                    .sample_f(wo, uc, Vec2::splat(0.5), M_IMP, SampleFlags::ALL)
                    .unwrap();
                let w = s.f.x * abs_cos_theta(s.wi) / s.pdf;
                assert!((w - 1.0).abs() < 1e-5, "{wo} uc {uc}: weight {w}");
                if s.is_reflection() {
                    n_refl += 1;
                    assert_eq!(s.wi, Vec3::new(-wo.x, -wo.y, wo.z));
                } else {
                    assert!(s.wi.z * wo.z < 0.0);
                }
            }
            // Stratified uc: the reflected fraction is F to within 1/100.
            let fr = fr_dielectric(wo.z, 1.5);
            assert!(
                (n_refl as f32 / 100.0 - fr).abs() <= 0.011,
                "{wo}: {n_refl} vs {fr}"
            );
        }
    }

    /// In Radiance mode transmitted radiance is scaled by 1/η² entering the glass and
    /// by η² leaving it; the sample reports the crossed relative index.
    #[test]
    fn smooth_radiance_scaling() {
        let g = smooth(1.5);
        let enter = g
            .sample_f(
                Vec3::new(0.6, 0.0, 0.8),
                0.999,
                Vec2::ZERO,
                M_RAD,
                SampleFlags::ALL,
            )
            .unwrap();
        assert!(enter.is_transmission());
        assert!((enter.eta - 1.5).abs() < 1e-6);
        let w = enter.f.x * abs_cos_theta(enter.wi) / enter.pdf;
        assert!((w - 1.0 / 2.25).abs() < 1e-5, "{w}");
        let exit = g
            .sample_f(
                Vec3::new(0.3, 0.0, -0.953_939_2),
                0.999,
                Vec2::ZERO,
                M_RAD,
                SampleFlags::ALL,
            )
            .unwrap();
        assert!(exit.is_transmission() && exit.wi.z > 0.0);
        assert!((exit.eta - 1.0 / 1.5).abs() < 1e-6);
        let w = exit.f.x * abs_cos_theta(exit.wi) / exit.pdf;
        assert!((w - 2.25).abs() < 1e-4, "{w}");
        // Transmission-only sampling always refracts with probability 1.
        let t = g
            .sample_f(Vec3::Z, 0.0, Vec2::ZERO, M_IMP, SampleFlags::TRANSMISSION)
            .unwrap();
        assert_eq!(t.pdf, 1.0);
        assert!((t.f.x - 0.96).abs() < 1e-5);
    }

    #[test]
    fn index_matched_dielectric_passes_straight_through() {
        let g = DielectricBxdf::new(1.0, TrowbridgeReitz::isotropic(0.5));
        assert_eq!(g.flags(), BxdfFlags::TRANSMISSION | BxdfFlags::GLOSSY);
        let wo = Vec3::new(0.3, -0.2, 0.932_737_9);
        let s = g
            .sample_f(wo, 0.0, Vec2::splat(0.3), M_RAD, SampleFlags::ALL)
            .unwrap();
        assert!((s.wi + wo).length() < 1e-6);
        assert!(s.is_specular() && s.pdf == 1.0);
        assert!((s.f.x * abs_cos_theta(s.wi) - 1.0).abs() < 1e-6);
        assert_eq!(g.f(wo, -wo, M_RAD), Vec3::ZERO);
        assert_eq!(g.pdf(wo, -wo, M_RAD, SampleFlags::ALL), 0.0);
        assert_eq!(
            DielectricBxdf::new(0.0, TrowbridgeReitz::isotropic(0.1)).eta,
            1.0
        );
    }

    /// Thin sheet: `R' = R + T²R/(1−R²)` (the geometric series of inter-reflections).
    #[test]
    fn thin_dielectric_sums_interreflections() {
        let th = ThinDielectricBxdf::new(1.5);
        let wo = Vec3::new(0.6, 0.0, 0.8);
        let r = fr_dielectric(0.8, 1.5);
        let t = 1.0 - r;
        let series: f32 = r + (0..50).map(|k| t * t * r.powi(2 * k + 1)).sum::<f32>();
        let (rr, tt) = th.reflectance_transmittance(0.8);
        assert!((rr - series).abs() < 1e-6 && (rr + tt - 1.0).abs() < 1e-6);
        let s = th
            .sample_f(wo, rr * 0.99, Vec2::ZERO, M_RAD, SampleFlags::ALL)
            .unwrap();
        assert!(s.is_reflection() && (s.pdf - rr).abs() < 1e-6);
        assert!((s.f.x * 0.8 / s.pdf - 1.0).abs() < 1e-5);
        let s = th
            .sample_f(wo, rr * 1.01, Vec2::ZERO, M_RAD, SampleFlags::ALL)
            .unwrap();
        assert!(s.is_transmission() && s.wi == -wo && s.eta == 1.0);
        assert!((s.f.x * 0.8 / s.pdf - 1.0).abs() < 1e-5);
        // Backside behaves the same (|cos| is used).
        let (rb, _) = th.reflectance_transmittance(0.8);
        let s = th
            .sample_f(-wo, 0.0, Vec2::ZERO, M_RAD, SampleFlags::ALL)
            .unwrap();
        assert!(s.wi.z < 0.0 && (s.pdf - rb).abs() < 1e-6);
    }
}
