//! Warps from the unit square to the shapes the renderer samples (spheres, cones, disks,
//! triangles) and the MIS weight, written once and shared by lights and the camera.

use glam::{Vec2, Vec3};
use std::f32::consts::{FRAC_PI_2, FRAC_PI_4, PI};

/// Uniform direction on the unit sphere.
#[inline]
pub fn uniform_sphere(u: Vec2) -> Vec3 {
    let z = 1.0 - 2.0 * u.x;
    let r = (1.0 - z * z).max(0.0).sqrt();
    let phi = 2.0 * PI * u.y;
    Vec3::new(r * phi.cos(), r * phi.sin(), z)
}

/// Pdf of [`uniform_sphere`] with respect to solid angle.
pub const UNIFORM_SPHERE_PDF: f32 = 1.0 / (4.0 * PI);

/// Uniform direction in the cone around +z with the given cosine of its half-angle.
#[inline]
pub fn uniform_cone(u: Vec2, cos_max: f32) -> Vec3 {
    let cos_t = (1.0 - u.x) + u.x * cos_max;
    let sin_t = (1.0 - cos_t * cos_t).max(0.0).sqrt();
    let phi = u.y * 2.0 * PI;
    Vec3::new(phi.cos() * sin_t, phi.sin() * sin_t, cos_t)
}

/// Pdf of [`uniform_cone`] with respect to solid angle.
#[inline]
pub fn uniform_cone_pdf(cos_max: f32) -> f32 {
    1.0 / (2.0 * PI * (1.0 - cos_max))
}

/// Shirley–Chiu concentric map from the square to the unit disk (low distortion, so
/// stratification survives).
#[inline]
pub fn concentric_disk(u: Vec2) -> Vec2 {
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

/// Uniform barycentrics (b0, b1, b2) over a triangle (the low-distortion warp of
/// Heitz 2019 style: folds the square along the diagonal).
#[inline]
pub fn uniform_triangle(u: Vec2) -> [f32; 3] {
    let (b0, b1);
    if u.x < u.y {
        b0 = u.x / 2.0;
        b1 = u.y - b0;
    } else {
        b1 = u.y / 2.0;
        b0 = u.x - b1;
    }
    [b0, b1, 1.0 - b0 - b1]
}

/// The power heuristic (β = 2) for multiple importance sampling with one sample from
/// each of two strategies. Returns 0 when both densities vanish (such terms have zero
/// value).
#[inline]
pub fn power_heuristic(f_pdf: f32, g_pdf: f32) -> f32 {
    let f = f_pdf * f_pdf;
    let g = g_pdf * g_pdf;
    if f.is_infinite() {
        return 1.0;
    }
    if f + g > 0.0 { f / (f + g) } else { 0.0 }
}

/// Uniform point on the unit disk by polar mapping (used by visible-normal sampling,
/// whose warp assumes this particular mapping of `u`).
#[inline]
pub fn uniform_disk_polar(u: Vec2) -> Vec2 {
    let r = u.x.sqrt();
    let theta = 2.0 * PI * u.y;
    Vec2::new(r * theta.cos(), r * theta.sin())
}

/// Cosine-weighted direction in the upper hemisphere (Malley's method).
#[inline]
pub fn cosine_hemisphere(u: Vec2) -> Vec3 {
    let d = concentric_disk(u);
    let z = (1.0 - d.x * d.x - d.y * d.y).max(0.0).sqrt();
    Vec3::new(d.x, d.y, z)
}

/// Density of [`cosine_hemisphere`] for a direction with `cos θ`.
#[inline]
pub fn cosine_hemisphere_pdf(cos_theta: f32) -> f32 {
    cos_theta * std::f32::consts::FRAC_1_PI
}

/// Exponentially distributed distance with rate `a`.
#[inline]
pub fn exponential(u: f32, a: f32) -> f32 {
    -(1.0 - u).ln() / a
}

/// Direction from spherical coordinates about `+z`.
#[inline]
pub fn spherical_direction(sin_theta: f32, cos_theta: f32, phi: f32) -> Vec3 {
    let s = sin_theta.clamp(-1.0, 1.0);
    Vec3::new(s * phi.cos(), s * phi.sin(), cos_theta.clamp(-1.0, 1.0))
}

/// Two unit vectors completing `n` (unit) to an orthonormal basis (Duff et al. 2017).
#[inline]
pub fn coordinate_system(n: Vec3) -> (Vec3, Vec3) {
    let sign = 1.0f32.copysign(n.z);
    let a = -1.0 / (sign + n.z);
    let b = n.x * n.y * a;
    (
        Vec3::new(1.0 + sign * n.x * n.x * a, sign * b, -sign * n.x),
        Vec3::new(b, sign + n.y * n.y * a, -n.y),
    )
}

/// `n` flipped, if needed, to lie in the hemisphere of `v`.
#[inline]
pub fn face_forward(n: Vec3, v: Vec3) -> Vec3 {
    if n.dot(v) < 0.0 { -n } else { n }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn warps_land_on_their_domains() {
        for i in 0..64 {
            for j in 0..64 {
                let u = Vec2::new((i as f32 + 0.5) / 64.0, (j as f32 + 0.5) / 64.0);
                assert!((uniform_sphere(u).length() - 1.0).abs() < 1e-5);
                let c = uniform_cone(u, 0.9);
                assert!(c.z >= 0.9 - 1e-5 && (c.length() - 1.0).abs() < 1e-5);
                assert!(concentric_disk(u).length() <= 1.0 + 1e-5);
                let b = uniform_triangle(u);
                assert!(b.iter().all(|&x| (-1e-6..=1.0 + 1e-6).contains(&x)));
            }
        }
        let n = Vec3::new(0.3, -0.5, 0.81).normalize();
        let (s, t) = coordinate_system(n);
        assert!(s.dot(n).abs() < 1e-5 && t.dot(n).abs() < 1e-5 && s.dot(t).abs() < 1e-5);
        assert!((s.cross(t) - n).length() < 1e-4);
    }

    #[test]
    fn triangle_warp_is_uniform() {
        // The mean of uniform barycentrics is (1/3, 1/3, 1/3).
        let n = 256;
        let mut m = [0.0f64; 3];
        for i in 0..n {
            for j in 0..n {
                let b = uniform_triangle(Vec2::new(
                    (i as f32 + 0.5) / n as f32,
                    (j as f32 + 0.5) / n as f32,
                ));
                for k in 0..3 {
                    m[k] += b[k] as f64 / (n * n) as f64;
                }
            }
        }
        for v in m {
            assert!((v - 1.0 / 3.0).abs() < 1e-3, "{m:?}");
        }
    }

    #[test]
    fn disks_and_hemisphere() {
        for i in 0..=16 {
            for j in 0..=16 {
                let u = Vec2::new(i as f32 / 16.0, j as f32 / 16.0).min(Vec2::splat(0.9999));
                assert!(uniform_disk_polar(u).length() <= 1.0 + 1e-6);
                let w = cosine_hemisphere(u);
                assert!(w.z >= 0.0 && (w.length() - 1.0).abs() < 1e-5);
            }
        }
        // The concentric map sends the square's edge midpoints to the disk's boundary.
        assert!((concentric_disk(Vec2::new(1.0, 0.5)) - Vec2::X).length() < 1e-6);
    }

    #[test]
    fn exponential_has_mean_one_over_rate() {
        // Midpoint rule over u in (0,1): ∫ -ln(1-u)/a du = 1/a; 1e5 cells make the
        // quadrature error (log singularity at 1) about 1e-4.
        let n = 100_000;
        let mean: f64 = (0..n)
            .map(|i| f64::from(exponential((i as f32 + 0.5) / n as f32, 2.0)))
            .sum::<f64>()
            / f64::from(n);
        assert!((mean - 0.5).abs() < 1e-3, "{mean}");
    }

    #[test]
    fn power_heuristic_limits() {
        assert!((power_heuristic(3.0, 1.0) - 0.9).abs() < 1e-6);
        assert_eq!(power_heuristic(1.0, 0.0), 1.0);
        assert_eq!(power_heuristic(0.0, 1.0), 0.0);
        assert!((power_heuristic(1.0, 1.0) - 0.5).abs() < 1e-7);
        assert_eq!(power_heuristic(f32::INFINITY, 1.0), 1.0);
    }
}
