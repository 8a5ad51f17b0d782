//! Sample warps and Monte Carlo helpers the BxDFs need (pbrt-v4's conventions).

use glam::{Vec2, Vec3};
use std::f32::consts::{FRAC_1_PI, FRAC_PI_2, FRAC_PI_4, PI};

/// Uniform point on the unit disk by polar mapping (used by visible-normal sampling,
/// whose warp assumes this particular mapping of `u`).
pub fn sample_uniform_disk_polar(u: Vec2) -> Vec2 {
    let r = u.x.sqrt();
    let theta = 2.0 * PI * u.y;
    Vec2::new(r * theta.cos(), r * theta.sin())
}

/// Uniform point on the unit disk by Shirley–Chiu's concentric mapping (low distortion,
/// so stratified `u` stays well stratified).
pub fn sample_uniform_disk_concentric(u: Vec2) -> Vec2 {
    let o = 2.0 * u - Vec2::ONE;
    if o.x == 0.0 && o.y == 0.0 {
        return Vec2::ZERO;
    }
    let (r, theta) = if o.x.abs() > o.y.abs() {
        (o.x, FRAC_PI_4 * (o.y / o.x))
    } else {
        (o.y, FRAC_PI_2 - FRAC_PI_4 * (o.x / o.y))
    };
    r * Vec2::new(theta.cos(), theta.sin())
}

/// Cosine-weighted direction in the upper hemisphere (Malley's method).
pub fn sample_cosine_hemisphere(u: Vec2) -> Vec3 {
    let d = sample_uniform_disk_concentric(u);
    let z = (1.0 - d.x * d.x - d.y * d.y).max(0.0).sqrt();
    Vec3::new(d.x, d.y, z)
}

/// Density of [`sample_cosine_hemisphere`] for a direction with `cos θ`.
pub fn cosine_hemisphere_pdf(cos_theta: f32) -> f32 {
    cos_theta * FRAC_1_PI
}

/// Exponentially distributed distance with rate `a`.
pub fn sample_exponential(u: f32, a: f32) -> f32 {
    -(1.0 - u).ln() / a
}

/// Veach's power heuristic (β = 2) weight for strategy `f` against `g`. Returns 0 when
/// both densities vanish (pbrt would produce NaN there; such terms have zero value).
pub fn power_heuristic(nf: f32, f_pdf: f32, ng: f32, g_pdf: f32) -> f32 {
    let f = nf * f_pdf;
    let g = ng * g_pdf;
    let f2 = f * f;
    if f2.is_infinite() {
        return 1.0;
    }
    let den = f2 + g * g;
    if den > 0.0 { f2 / den } else { 0.0 }
}

/// Direction from spherical coordinates about `+z`.
pub fn spherical_direction(sin_theta: f32, cos_theta: f32, phi: f32) -> Vec3 {
    let s = sin_theta.clamp(-1.0, 1.0);
    Vec3::new(s * phi.cos(), s * phi.sin(), cos_theta.clamp(-1.0, 1.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn disk_mappings_stay_in_disk_and_hemisphere_is_unit() {
        for i in 0..=16 {
            for j in 0..=16 {
                let u = Vec2::new(i as f32 / 16.0, j as f32 / 16.0).min(Vec2::splat(0.9999));
                assert!(sample_uniform_disk_polar(u).length() <= 1.0 + 1e-6);
                assert!(sample_uniform_disk_concentric(u).length() <= 1.0 + 1e-6);
                let w = sample_cosine_hemisphere(u);
                assert!(w.z >= 0.0 && (w.length() - 1.0).abs() < 1e-5);
            }
        }
        // Concentric map sends the square's corners to the disk's boundary.
        assert!((sample_uniform_disk_concentric(Vec2::new(1.0, 0.5)) - Vec2::X).length() < 1e-6);
    }

    #[test]
    fn power_heuristic_values() {
        assert_eq!(power_heuristic(1.0, 1.0, 1.0, 1.0), 0.5);
        assert!((power_heuristic(1.0, 3.0, 1.0, 1.0) - 0.9).abs() < 1e-6);
        assert_eq!(power_heuristic(1.0, 0.0, 1.0, 0.0), 0.0);
        assert_eq!(power_heuristic(1.0, f32::INFINITY, 1.0, 1.0), 1.0);
    }

    #[test]
    fn exponential_has_mean_one_over_rate() {
        // Midpoint rule over u in (0,1): ∫ -ln(1-u)/a du = 1/a. 1e5 cells make the
        // quadrature error (log singularity at 1) about 1e-4.
        let n = 100_000;
        let mean: f64 = (0..n)
            .map(|i| f64::from(sample_exponential((i as f32 + 0.5) / n as f32, 2.0)))
            .sum::<f64>()
            / f64::from(n);
        assert!((mean - 0.5).abs() < 1e-3, "{mean}");
    }
}
