//! Metals: pbrt-v4's `ConductorBxDF` (specular or Trowbridge–Reitz microfacet reflection
//! with the complex Fresnel term, per RGB channel).

use super::frame::{abs_cos_theta, face_forward, reflect, same_hemisphere};
use super::fresnel::fr_complex_rgb;
use super::microfacet::TrowbridgeReitz;
use super::{BsdfSample, BxdfFlags, SampleFlags, TransportMode};
use glam::{Vec2, Vec3};

/// Conductor with complex index `eta + i k` relative to the medium above it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ConductorBxdf {
    /// Microfacet roughness; effectively smooth means a perfect mirror.
    pub distrib: TrowbridgeReitz,
    /// Real part of the relative index, per channel.
    pub eta: Vec3,
    /// Absorption coefficient (imaginary part), per channel.
    pub k: Vec3,
}

impl ConductorBxdf {
    /// Conductor with roughness `distrib` and relative index `eta + i k`.
    pub fn new(distrib: TrowbridgeReitz, eta: Vec3, k: Vec3) -> ConductorBxdf {
        ConductorBxdf { distrib, eta, k }
    }

    /// Specular or glossy reflection.
    pub fn flags(&self) -> BxdfFlags {
        if self.distrib.effectively_smooth() {
            BxdfFlags::SPECULAR_REFLECTION
        } else {
            BxdfFlags::GLOSSY_REFLECTION
        }
    }

    /// Torrance–Sparrow value `D F G / (4 cos θo cos θi)` (zero when smooth).
    pub fn f(&self, wo: Vec3, wi: Vec3, _mode: TransportMode) -> Vec3 {
        if !same_hemisphere(wo, wi) || self.distrib.effectively_smooth() {
            return Vec3::ZERO;
        }
        let cos_o = abs_cos_theta(wo);
        let cos_i = abs_cos_theta(wi);
        if cos_i == 0.0 || cos_o == 0.0 {
            return Vec3::ZERO;
        }
        let wm = wi + wo;
        if wm.length_squared() == 0.0 {
            return Vec3::ZERO;
        }
        let wm = wm.normalize();
        let fr = fr_complex_rgb(wo.dot(wm).abs(), self.eta, self.k);
        self.distrib.d(wm) * fr * self.distrib.g(wo, wi) / (4.0 * cos_i * cos_o)
    }

    /// Mirror direction when smooth, else a visible-normal sample reflected about.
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
        if self.distrib.effectively_smooth() {
            let wi = Vec3::new(-wo.x, -wo.y, wo.z);
            let c = abs_cos_theta(wi);
            let f = fr_complex_rgb(c, self.eta, self.k) / c;
            return Some(BsdfSample::new(f, wi, 1.0, BxdfFlags::SPECULAR_REFLECTION));
        }
        if wo.z == 0.0 {
            return None;
        }
        let wm = self.distrib.sample_wm(wo, u);
        let wi = reflect(wo, wm);
        if !same_hemisphere(wo, wi) {
            return None;
        }
        let pdf = self.distrib.pdf(wo, wm) / (4.0 * wo.dot(wm).abs());
        let cos_o = abs_cos_theta(wo);
        let cos_i = abs_cos_theta(wi);
        if cos_i == 0.0 || cos_o == 0.0 {
            return None;
        }
        let fr = fr_complex_rgb(wo.dot(wm).abs(), self.eta, self.k);
        let f = self.distrib.d(wm) * fr * self.distrib.g(wo, wi) / (4.0 * cos_i * cos_o);
        Some(BsdfSample::new(f, wi, pdf, BxdfFlags::GLOSSY_REFLECTION))
    }

    /// Visible-normal density transformed to `wi` by the reflection Jacobian.
    pub fn pdf(&self, wo: Vec3, wi: Vec3, _mode: TransportMode, allowed: SampleFlags) -> f32 {
        if !allowed.reflection() || !same_hemisphere(wo, wi) || self.distrib.effectively_smooth() {
            return 0.0;
        }
        let wm = wo + wi;
        if wm.length_squared() == 0.0 {
            return 0.0;
        }
        let wm = face_forward(wm.normalize(), Vec3::Z);
        self.distrib.pdf(wo, wm) / (4.0 * wo.dot(wm).abs())
    }

    /// Roughens a near-mirror (pbrt's regularisation).
    pub fn regularize(&mut self) {
        self.distrib.regularize();
    }
}

#[cfg(test)]
mod tests {
    use super::super::fresnel::conductor_eta_k_from_reflectance;
    use super::*;

    #[test]
    fn smooth_conductor_is_a_fresnel_mirror() {
        let (eta, k) = (Vec3::new(0.2, 0.9, 1.1), Vec3::new(3.9, 2.4, 2.2));
        let c = ConductorBxdf::new(TrowbridgeReitz::new(0.0, 0.0), eta, k);
        let wo = Vec3::new(0.3, -0.4, 0.866_025_4);
        let m = TransportMode::Radiance;
        let s = c
            .sample_f(wo, 0.1, Vec2::splat(0.3), m, SampleFlags::ALL)
            .unwrap();
        assert_eq!(s.wi, Vec3::new(-0.3, 0.4, wo.z));
        assert_eq!(s.pdf, 1.0);
        assert!(s.is_specular());
        // Weight f |cos| / pdf is exactly the Fresnel reflectance.
        let w = s.f * s.wi.z / s.pdf;
        assert!((w - fr_complex_rgb(wo.z, eta, k)).abs().max_element() < 1e-6);
        assert_eq!(c.f(wo, s.wi, m), Vec3::ZERO);
        assert_eq!(c.pdf(wo, s.wi, m, SampleFlags::ALL), 0.0);
        assert!(
            c.sample_f(wo, 0.1, Vec2::splat(0.3), m, SampleFlags::TRANSMISSION)
                .is_none()
        );
    }

    #[test]
    fn reflectance_parameterised_mirror_reflects_r_at_normal_incidence() {
        let r = Vec3::new(0.95, 0.64, 0.54);
        let (eta, k) = conductor_eta_k_from_reflectance(r);
        let c = ConductorBxdf::new(TrowbridgeReitz::new(0.0, 0.0), eta, k);
        let s = c
            .sample_f(
                Vec3::Z,
                0.0,
                Vec2::ZERO,
                TransportMode::Radiance,
                SampleFlags::ALL,
            )
            .unwrap();
        assert!((s.f - r).abs().max_element() < 1e-4);
    }
}
