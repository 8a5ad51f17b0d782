//! Lambertian BxDFs: pbrt-v4's `DiffuseBxDF` and `DiffuseTransmissionBxDF`.

use super::frame::{abs_cos_theta, same_hemisphere};
use super::{BsdfSample, BxdfFlags, SampleFlags, TransportMode, nonzero};
use crate::math::warp::{cosine_hemisphere as sample_cosine_hemisphere, cosine_hemisphere_pdf};
use glam::{Vec2, Vec3};
use std::f32::consts::FRAC_1_PI;

/// Ideal diffuse reflector `R/π`, sampled with a cosine-weighted hemisphere.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DiffuseBxdf {
    /// Reflectance (albedo).
    pub r: Vec3,
}

impl DiffuseBxdf {
    /// Reflector with reflectance `r`.
    pub fn new(r: Vec3) -> DiffuseBxdf {
        DiffuseBxdf { r }
    }

    /// Diffuse reflection, or nothing for a black reflectance.
    pub fn flags(&self) -> BxdfFlags {
        if nonzero(self.r) {
            BxdfFlags::DIFFUSE_REFLECTION
        } else {
            BxdfFlags::UNSET
        }
    }

    /// `R/π` for directions on the same side.
    pub fn f(&self, wo: Vec3, wi: Vec3, _mode: TransportMode) -> Vec3 {
        if !same_hemisphere(wo, wi) {
            return Vec3::ZERO;
        }
        self.r * FRAC_1_PI
    }

    /// Cosine-weighted sample on `wo`'s side.
    pub fn sample_f(
        &self,
        wo: Vec3,
        _uc: f32,
        u: Vec2,
        _mode: TransportMode,
        allowed: SampleFlags,
    ) -> Option<BsdfSample> {
        if !allowed.reflection() {
            return None;
        }
        let mut wi = sample_cosine_hemisphere(u);
        if wo.z < 0.0 {
            wi.z = -wi.z;
        }
        let pdf = cosine_hemisphere_pdf(abs_cos_theta(wi));
        Some(BsdfSample::new(
            self.r * FRAC_1_PI,
            wi,
            pdf,
            BxdfFlags::DIFFUSE_REFLECTION,
        ))
    }

    /// Cosine density on `wo`'s side.
    pub fn pdf(&self, wo: Vec3, wi: Vec3, _mode: TransportMode, allowed: SampleFlags) -> f32 {
        if !allowed.reflection() || !same_hemisphere(wo, wi) {
            return 0.0;
        }
        cosine_hemisphere_pdf(abs_cos_theta(wi))
    }

    /// Nothing to regularise.
    pub fn regularize(&mut self) {}
}

/// Diffuse reflection `R/π` on `wo`'s side plus diffuse transmission `T/π` on the other
/// (pbrt's `diffusetransmission` material); the lobe is chosen in proportion to the
/// maximum channel of `R` and `T`, as pbrt does.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DiffuseTransmissionBxdf {
    /// Reflectance.
    pub r: Vec3,
    /// Transmittance.
    pub t: Vec3,
}

impl DiffuseTransmissionBxdf {
    /// Lobes with reflectance `r` and transmittance `t`.
    pub fn new(r: Vec3, t: Vec3) -> DiffuseTransmissionBxdf {
        DiffuseTransmissionBxdf { r, t }
    }

    /// Diffuse reflection and/or transmission, depending on which are nonzero.
    pub fn flags(&self) -> BxdfFlags {
        let mut fl = BxdfFlags::UNSET;
        if nonzero(self.r) {
            fl |= BxdfFlags::DIFFUSE_REFLECTION;
        }
        if nonzero(self.t) {
            fl |= BxdfFlags::DIFFUSE_TRANSMISSION;
        }
        fl
    }

    /// `R/π` on the same side, `T/π` across.
    pub fn f(&self, wo: Vec3, wi: Vec3, _mode: TransportMode) -> Vec3 {
        if same_hemisphere(wo, wi) {
            self.r * FRAC_1_PI
        } else {
            self.t * FRAC_1_PI
        }
    }

    fn lobe_probs(&self, allowed: SampleFlags) -> (f32, f32) {
        let pr = if allowed.reflection() {
            self.r.max_element()
        } else {
            0.0
        };
        let pt = if allowed.transmission() {
            self.t.max_element()
        } else {
            0.0
        };
        (pr, pt)
    }

    /// Picks a lobe by `uc`, then a cosine-weighted direction on that side.
    pub fn sample_f(
        &self,
        wo: Vec3,
        uc: f32,
        u: Vec2,
        mode: TransportMode,
        allowed: SampleFlags,
    ) -> Option<BsdfSample> {
        let (pr, pt) = self.lobe_probs(allowed);
        if !(pr > 0.0 || pt > 0.0) {
            return None;
        }
        let mut wi = sample_cosine_hemisphere(u);
        if uc < pr / (pr + pt) {
            if wo.z < 0.0 {
                wi.z = -wi.z;
            }
            let pdf = cosine_hemisphere_pdf(abs_cos_theta(wi)) * pr / (pr + pt);
            Some(BsdfSample::new(
                self.f(wo, wi, mode),
                wi,
                pdf,
                BxdfFlags::DIFFUSE_REFLECTION,
            ))
        } else {
            if wo.z > 0.0 {
                wi.z = -wi.z;
            }
            let pdf = cosine_hemisphere_pdf(abs_cos_theta(wi)) * pt / (pr + pt);
            Some(BsdfSample::new(
                self.f(wo, wi, mode),
                wi,
                pdf,
                BxdfFlags::DIFFUSE_TRANSMISSION,
            ))
        }
    }

    /// Lobe probability times the cosine density.
    pub fn pdf(&self, wo: Vec3, wi: Vec3, _mode: TransportMode, allowed: SampleFlags) -> f32 {
        let (pr, pt) = self.lobe_probs(allowed);
        if !(pr > 0.0 || pt > 0.0) {
            return 0.0;
        }
        let p = if same_hemisphere(wo, wi) { pr } else { pt };
        p / (pr + pt) * cosine_hemisphere_pdf(abs_cos_theta(wi))
    }

    /// Nothing to regularise.
    pub fn regularize(&mut self) {}
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn diffuse_values_and_sides() {
        let d = DiffuseBxdf::new(Vec3::new(0.2, 0.5, 0.9));
        let up = Vec3::new(0.0, 0.6, 0.8);
        let down = Vec3::new(0.3, 0.0, -0.9539392);
        let m = TransportMode::Radiance;
        assert!((d.f(up, up, m) - d.r / std::f32::consts::PI).length() < 1e-7);
        assert_eq!(d.f(up, down, m), Vec3::ZERO);
        let s = d
            .sample_f(down, 0.5, Vec2::new(0.3, 0.7), m, SampleFlags::ALL)
            .unwrap();
        assert!(s.wi.z < 0.0);
        assert!(
            d.sample_f(up, 0.5, Vec2::splat(0.5), m, SampleFlags::TRANSMISSION)
                .is_none()
        );
        assert_eq!(DiffuseBxdf::new(Vec3::ZERO).flags(), BxdfFlags::UNSET);
    }

    #[test]
    fn diffuse_transmission_lobe_choice_follows_max_component() {
        let d = DiffuseTransmissionBxdf::new(Vec3::new(0.1, 0.6, 0.2), Vec3::new(0.3, 0.1, 0.0));
        let wo = Vec3::new(0.0, 0.0, 1.0);
        let m = TransportMode::Radiance;
        // pr = 0.6, pt = 0.3: uc below 2/3 reflects.
        let r = d
            .sample_f(wo, 0.66, Vec2::splat(0.4), m, SampleFlags::ALL)
            .unwrap();
        assert!(r.is_reflection() && r.wi.z > 0.0);
        assert!((r.pdf - r.wi.z / std::f32::consts::PI * (2.0 / 3.0)).abs() < 1e-6);
        let t = d
            .sample_f(wo, 0.67, Vec2::splat(0.4), m, SampleFlags::ALL)
            .unwrap();
        assert!(t.is_transmission() && t.wi.z < 0.0);
        assert_eq!(t.f, d.t / std::f32::consts::PI);
        // Restricted to transmission, every sample transmits with full probability.
        let t = d
            .sample_f(wo, 0.0, Vec2::splat(0.4), m, SampleFlags::TRANSMISSION)
            .unwrap();
        assert!(t.is_transmission());
        assert!((t.pdf - d.pdf(wo, t.wi, m, SampleFlags::TRANSMISSION)).abs() < 1e-6);
        assert!((t.pdf - (-t.wi.z) / std::f32::consts::PI).abs() < 1e-6);
        assert_eq!(
            DiffuseTransmissionBxdf::new(Vec3::ZERO, Vec3::ONE).flags(),
            BxdfFlags::DIFFUSE_TRANSMISSION
        );
    }
}
