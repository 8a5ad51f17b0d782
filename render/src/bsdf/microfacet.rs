//! Anisotropic Trowbridge–Reitz (GGX) microfacet distribution with visible-normal
//! sampling, following pbrt-v4's `TrowbridgeReitzDistribution`.

use super::frame::{abs_cos_theta, cos_phi, cos2_theta, sin_phi, tan2_theta};
use crate::math::warp::uniform_disk_polar as sample_uniform_disk_polar;
use glam::{Vec2, Vec3};
use std::f32::consts::PI;

/// Microfacet normal distribution shared by rough conductors and dielectrics;
/// `alpha_x` / `alpha_y` are the roughnesses along the local x (∂p/∂u) and y axes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrowbridgeReitz {
    /// Roughness along local x.
    pub alpha_x: f32,
    /// Roughness along local y.
    pub alpha_y: f32,
}

impl TrowbridgeReitz {
    /// Distribution with the given alphas. Negative or NaN alphas (bad scene input)
    /// become 0, i.e. a smooth surface, instead of producing NaNs later.
    pub fn new(alpha_x: f32, alpha_y: f32) -> TrowbridgeReitz {
        let fix = |a: f32| if a > 0.0 { a } else { 0.0 };
        TrowbridgeReitz {
            alpha_x: fix(alpha_x),
            alpha_y: fix(alpha_y),
        }
    }

    /// Isotropic distribution.
    pub fn isotropic(alpha: f32) -> TrowbridgeReitz {
        TrowbridgeReitz::new(alpha, alpha)
    }

    /// pbrt-v4's mapping of the user-facing `roughness` parameter to alpha when
    /// `remaproughness` is true: `sqrt(roughness)`.
    pub fn roughness_to_alpha(roughness: f32) -> f32 {
        roughness.max(0.0).sqrt()
    }

    /// Below this roughness pbrt treats the surface as a perfect specular one (both
    /// alphas must be below 1e-3).
    pub fn effectively_smooth(&self) -> bool {
        self.alpha_x.max(self.alpha_y) < 1e-3
    }

    /// Normal distribution `D(ωm)` (density of microfacet normals per projected area).
    pub fn d(&self, wm: Vec3) -> f32 {
        let tan2 = tan2_theta(wm);
        if tan2.is_infinite() || tan2.is_nan() {
            return 0.0;
        }
        let cos4 = cos2_theta(wm) * cos2_theta(wm);
        if cos4 < 1e-16 {
            return 0.0;
        }
        let e =
            tan2 * ((cos_phi(wm) / self.alpha_x).powi(2) + (sin_phi(wm) / self.alpha_y).powi(2));
        1.0 / (PI * self.alpha_x * self.alpha_y * cos4 * (1.0 + e) * (1.0 + e))
    }

    /// Smith's auxiliary function Λ(ω).
    pub fn lambda(&self, w: Vec3) -> f32 {
        let tan2 = tan2_theta(w);
        if tan2.is_infinite() || tan2.is_nan() {
            return 0.0;
        }
        let alpha2 = (cos_phi(w) * self.alpha_x).powi(2) + (sin_phi(w) * self.alpha_y).powi(2);
        ((1.0 + alpha2 * tan2).sqrt() - 1.0) / 2.0
    }

    /// Smith masking `G1(ω) = 1 / (1 + Λ(ω))`.
    pub fn g1(&self, w: Vec3) -> f32 {
        1.0 / (1.0 + self.lambda(w))
    }

    /// Height-correlated masking–shadowing `G(ωo, ωi)`.
    pub fn g(&self, wo: Vec3, wi: Vec3) -> f32 {
        1.0 / (1.0 + self.lambda(wo) + self.lambda(wi))
    }

    /// Distribution of normals visible from `w`: `G1(w) / |cos θ_w| · D(ωm) · |w·ωm|`.
    /// Like pbrt it uses `|w·ωm|`, so it is only normalised over the normals facing `w`
    /// (the only ones [`Self::sample_wm`] returns and the BxDFs ever pass in).
    pub fn d_visible(&self, w: Vec3, wm: Vec3) -> f32 {
        self.g1(w) / abs_cos_theta(w) * self.d(wm) * w.dot(wm).abs()
    }

    /// Density (over solid angle of `wm`) with which [`Self::sample_wm`] picks `wm`.
    pub fn pdf(&self, w: Vec3, wm: Vec3) -> f32 {
        self.d_visible(w, wm)
    }

    /// Samples a microfacet normal visible from `w` (always in the upper hemisphere,
    /// for `w` on either side), by pbrt-v4's hemisphere-projection method.
    pub fn sample_wm(&self, w: Vec3, u: Vec2) -> Vec3 {
        // Stretch w into the configuration where the distribution is a hemisphere.
        let mut wh = Vec3::new(self.alpha_x * w.x, self.alpha_y * w.y, w.z).normalize();
        if wh.z < 0.0 {
            wh = -wh;
        }
        let t1 = if wh.z < 0.99999 {
            Vec3::Z.cross(wh).normalize()
        } else {
            Vec3::X
        };
        let t2 = wh.cross(t1);
        let mut p = sample_uniform_disk_polar(u);
        // Warp the disk so that it covers the visible part of the projected hemisphere.
        let h = (1.0 - p.x * p.x).max(0.0).sqrt();
        let s = (1.0 + wh.z) / 2.0;
        p.y = (1.0 - s) * h + s * p.y;
        let pz = (1.0 - p.length_squared()).max(0.0).sqrt();
        let nh = p.x * t1 + p.y * t2 + pz * wh;
        Vec3::new(self.alpha_x * nh.x, self.alpha_y * nh.y, nh.z.max(1e-6)).normalize()
    }

    /// pbrt's path regularisation: roughen near-specular lobes (alpha < 0.3 becomes
    /// `clamp(2 alpha, 0.1, 0.3)`) to tame caustic noise when the integrator asks.
    pub fn regularize(&mut self) {
        if self.alpha_x < 0.3 {
            self.alpha_x = (2.0 * self.alpha_x).clamp(0.1, 0.3);
        }
        if self.alpha_y < 0.3 {
            self.alpha_y = (2.0 * self.alpha_y).clamp(0.1, 0.3);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::testutil::{Stat, TestRng, assert_agree, uniform_sphere};
    use super::*;

    /// ∫ D(ωm) cos θm dωm = 1 (projected-area normalisation), by uniform hemisphere
    /// sampling. Bound: 6 standard errors of the estimate, computed from the samples.
    #[test]
    fn d_is_normalised() {
        let mut rng = TestRng::new(7);
        for (ax, ay) in [(0.3f32, 0.3f32), (0.5, 0.15), (0.8, 0.8)] {
            let tr = TrowbridgeReitz::new(ax, ay);
            let n = 400_000;
            let (mut s, mut s2) = (0.0f64, 0.0f64);
            for _ in 0..n {
                let w = uniform_sphere(rng.vec2());
                let v = if w.z > 0.0 {
                    f64::from(tr.d(w) * w.z * 4.0 * PI)
                } else {
                    0.0
                };
                s += v;
                s2 += v * v;
            }
            let mean = s / f64::from(n);
            let se = ((s2 / f64::from(n) - mean * mean) / f64::from(n)).sqrt();
            assert!(
                (mean - 1.0).abs() < 6.0 * se + 1e-3,
                "{ax} {ay}: {mean} ± {se}"
            );
        }
    }

    /// Visible normals: ∫ D_ω(ωm) dωm = 1, and the histogram of `sample_wm` follows
    /// `pdf`: the fraction of samples in a cone equals ∫_cone pdf. Bounds: 5 combined
    /// standard errors (binomial for the histogram, sample variance for the integrals).
    #[test]
    fn visible_normal_sampling_matches_pdf() {
        let mut rng = TestRng::new(11);
        let tr = TrowbridgeReitz::new(0.4, 0.2);
        for w in [
            Vec3::new(0.5, 0.3, 0.81).normalize(),
            Vec3::new(-0.9, 0.1, 0.2).normalize(),
            Vec3::new(0.2, -0.6, -0.5).normalize(),
        ] {
            let axis = Vec3::new(0.3, 0.2, 0.9).normalize();
            let cone_cos = 0.95f32;
            let n = 300_000;
            let mut hits = Stat::default();
            for _ in 0..n {
                let wm = tr.sample_wm(w, rng.vec2());
                assert!(wm.z > 0.0 && (wm.length() - 1.0).abs() < 1e-4);
                hits.add(Vec3::splat(if wm.dot(axis) > cone_cos { 1.0 } else { 0.0 }));
            }
            let (mut total, mut cone) = (Stat::default(), Stat::default());
            for _ in 0..n {
                let wm = uniform_sphere(rng.vec2());
                // Only normals facing w are visible (pbrt's pdf uses |w·ωm| and relies
                // on callers never passing back-facing normals).
                let visible = wm.z > 0.0 && wm.dot(w) * w.z > 0.0;
                let p = if visible {
                    tr.pdf(w, wm) * 4.0 * PI
                } else {
                    0.0
                };
                total.add(Vec3::splat(p));
                cone.add(Vec3::splat(if wm.dot(axis) > cone_cos { p } else { 0.0 }));
            }
            let (m, s) = (total.mean()[0], total.se()[0]);
            assert!((m - 1.0).abs() < 5.0 * s + 1e-3, "{w}: total {m} ± {s}");
            assert_agree(&format!("{w} cone"), &hits, &cone, 5.0, 1e-3);
        }
    }

    #[test]
    fn smith_and_regularize_behave_like_pbrt() {
        let tr = TrowbridgeReitz::isotropic(0.5);
        assert_eq!(tr.lambda(Vec3::Z), 0.0);
        assert_eq!(tr.g1(Vec3::Z), 1.0);
        // Λ for isotropic alpha: (sqrt(1 + α² tan²θ) − 1)/2.
        let w = Vec3::new(0.6, 0.0, 0.8);
        let expect = ((1.0f32 + 0.25 * (0.36 / 0.64)).sqrt() - 1.0) / 2.0;
        assert!((tr.lambda(w) - expect).abs() < 1e-6);
        assert!((tr.g(w, w) - 1.0 / (1.0 + 2.0 * expect)).abs() < 1e-6);
        // Anisotropy: along x only alpha_x matters.
        let an = TrowbridgeReitz::new(0.5, 0.01);
        assert!((an.lambda(w) - expect).abs() < 1e-6);
        assert!(TrowbridgeReitz::new(9e-4, 5e-4).effectively_smooth());
        assert!(!TrowbridgeReitz::new(9e-4, 2e-3).effectively_smooth());
        let mut r = TrowbridgeReitz::new(0.01, 0.2);
        r.regularize();
        assert_eq!((r.alpha_x, r.alpha_y), (0.1, 0.3));
        let mut r = TrowbridgeReitz::new(0.12, 0.5);
        r.regularize();
        assert_eq!((r.alpha_x, r.alpha_y), (0.24, 0.5));
        assert_eq!(TrowbridgeReitz::roughness_to_alpha(0.25), 0.5);
        assert_eq!(
            TrowbridgeReitz::new(f32::NAN, -1.0),
            TrowbridgeReitz::new(0.0, 0.0)
        );
    }
}
