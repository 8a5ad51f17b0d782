//! Spheres (full or partial) and disks (or annuli), intersected in their object space as
//! pbrt-v4 defines them, with area and solid-angle sampling for area lights.

use super::{Bounds, SurfaceGeom, normal_matrix, swaps_handedness};
use crate::math::warp::coordinate_system;
use glam::{Mat3, Mat4, Vec2, Vec3};
use std::f32::consts::PI;

/// Which quadric, with its object-space parameters.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum QuadricKind {
    /// pbrt's `sphere`: centred at the origin, clipped to [z_min, z_max] and [0, φ_max].
    Sphere {
        /// Radius.
        radius: f32,
        /// Lower z clip.
        z_min: f32,
        /// Upper z clip.
        z_max: f32,
        /// θ at z_min.
        theta_z_min: f32,
        /// θ at z_max.
        theta_z_max: f32,
        /// Sweep in radians.
        phi_max: f32,
    },
    /// pbrt's `disk`: in the plane z = height, between inner_radius and radius.
    Disk {
        /// Height of the plane.
        height: f32,
        /// Outer radius.
        radius: f32,
        /// Inner radius.
        inner_radius: f32,
        /// Sweep in radians.
        phi_max: f32,
    },
}

/// A placed quadric.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Quadric {
    /// Shape and parameters.
    pub kind: QuadricKind,
    world_from_object: Mat4,
    object_from_world: Mat4,
    normal_m: Mat3,
    /// |det| of the linear part, for area conversions.
    det: f32,
    /// `ReverseOrientation` XOR handedness swap: flips the normal.
    flip: bool,
    /// Whether the full sphere can be sampled by its cone of directions.
    similarity: bool,
    /// World-space magnitude of the shape's coordinates (centre plus extent).
    err_scale: f32,
}

impl Quadric {
    /// A sphere (angles in degrees, as in scene files).
    pub fn sphere(
        radius: f32,
        z_min: f32,
        z_max: f32,
        phi_max_deg: f32,
        world_from_object: Mat4,
        reverse: bool,
    ) -> Quadric {
        let (lo, hi) = (
            z_min.min(z_max).clamp(-radius, radius),
            z_min.max(z_max).clamp(-radius, radius),
        );
        let kind = QuadricKind::Sphere {
            radius,
            z_min: lo,
            z_max: hi,
            theta_z_min: (lo / radius).clamp(-1.0, 1.0).acos(),
            theta_z_max: (hi / radius).clamp(-1.0, 1.0).acos(),
            phi_max: phi_max_deg.clamp(0.0, 360.0).to_radians(),
        };
        Quadric::new(kind, world_from_object, reverse)
    }

    /// A disk (angle in degrees).
    pub fn disk(
        height: f32,
        radius: f32,
        inner_radius: f32,
        phi_max_deg: f32,
        world_from_object: Mat4,
        reverse: bool,
    ) -> Quadric {
        let kind = QuadricKind::Disk {
            height,
            radius,
            inner_radius: inner_radius.clamp(0.0, radius),
            phi_max: phi_max_deg.clamp(0.0, 360.0).to_radians(),
        };
        Quadric::new(kind, world_from_object, reverse)
    }

    fn new(kind: QuadricKind, world_from_object: Mat4, reverse: bool) -> Quadric {
        let m3 = Mat3::from_mat4(world_from_object);
        let (c0, c1, c2) = (m3.x_axis.length(), m3.y_axis.length(), m3.z_axis.length());
        let ortho = m3.x_axis.dot(m3.y_axis).abs() < 1e-5 * c0 * c1
            && m3.x_axis.dot(m3.z_axis).abs() < 1e-5 * c0 * c2
            && m3.y_axis.dot(m3.z_axis).abs() < 1e-5 * c1 * c2;
        let similarity = ortho && (c0 - c1).abs() < 1e-5 * c0 && (c0 - c2).abs() < 1e-5 * c0;
        let ext = match kind {
            QuadricKind::Sphere { radius, .. } => radius,
            QuadricKind::Disk { height, radius, .. } => radius + height.abs(),
        };
        let err_scale =
            world_from_object.w_axis.truncate().abs().max_element() + ext * c0.max(c1).max(c2);
        Quadric {
            kind,
            err_scale,
            world_from_object,
            object_from_world: world_from_object.inverse(),
            normal_m: normal_matrix(&world_from_object),
            det: m3.determinant().abs(),
            flip: reverse ^ swaps_handedness(&world_from_object),
            similarity,
        }
    }

    /// World-space bounds.
    pub fn bounds(&self) -> Bounds {
        let b = match self.kind {
            QuadricKind::Sphere {
                radius,
                z_min,
                z_max,
                ..
            } => Bounds {
                min: Vec3::new(-radius, -radius, z_min),
                max: Vec3::new(radius, radius, z_max),
            },
            QuadricKind::Disk { height, radius, .. } => Bounds {
                min: Vec3::new(-radius, -radius, height),
                max: Vec3::new(radius, radius, height),
            },
        };
        b.transformed(&self.world_from_object)
    }

    /// Object-space surface area.
    fn object_area(&self) -> f32 {
        match self.kind {
            QuadricKind::Sphere {
                radius,
                z_min,
                z_max,
                phi_max,
                ..
            } => phi_max * radius * (z_max - z_min),
            QuadricKind::Disk {
                radius,
                inner_radius,
                phi_max,
                ..
            } => phi_max * 0.5 * (radius * radius - inner_radius * inner_radius),
        }
    }

    /// World-space area (exact for similarity transforms).
    pub fn area(&self) -> f32 {
        self.object_area() * self.det.powf(2.0 / 3.0)
    }

    /// The first hit of the world-space ray o + t·d in (0, tmax), with the object-space
    /// hit point.
    pub fn intersect(&self, o: Vec3, d: Vec3, tmax: f32) -> Option<(f32, Vec3)> {
        let oo = self.object_from_world.transform_point3(o);
        let od = self.object_from_world.transform_vector3(d);
        match self.kind {
            QuadricKind::Sphere {
                radius,
                z_min,
                z_max,
                phi_max,
                ..
            } => {
                let a = od.length_squared();
                if a == 0.0 {
                    return None;
                }
                let b = 2.0 * od.dot(oo);
                let c = oo.length_squared() - radius * radius;
                // Discriminant in the form that avoids cancellation (pbrt-v4 §6.8.1).
                let v = oo - (b / (2.0 * a)) * od;
                let len = v.length();
                let disc = 4.0 * a * (radius + len) * (radius - len);
                if disc < 0.0 {
                    return None;
                }
                let root = disc.sqrt();
                let q = if b < 0.0 {
                    -0.5 * (b - root)
                } else {
                    -0.5 * (b + root)
                };
                let (mut t0, mut t1) = (q / a, c / q);
                if t0 > t1 {
                    std::mem::swap(&mut t0, &mut t1);
                }
                let full = z_min <= -radius && z_max >= radius && phi_max >= 2.0 * PI;
                for t in [t0, t1] {
                    if !(t > 0.0 && t < tmax) {
                        continue;
                    }
                    let mut p = oo + od * t;
                    p *= radius / p.length();
                    if full {
                        return Some((t, p));
                    }
                    if p.x == 0.0 && p.y == 0.0 {
                        p.x = 1e-5 * radius;
                    }
                    let mut phi = p.y.atan2(p.x);
                    if phi < 0.0 {
                        phi += 2.0 * PI;
                    }
                    if (z_min > -radius && p.z < z_min)
                        || (z_max < radius && p.z > z_max)
                        || phi > phi_max
                    {
                        continue;
                    }
                    return Some((t, p));
                }
                None
            }
            QuadricKind::Disk {
                height,
                radius,
                inner_radius,
                phi_max,
            } => {
                if od.z == 0.0 {
                    return None;
                }
                let t = (height - oo.z) / od.z;
                if !(t > 0.0 && t < tmax) {
                    return None;
                }
                let p = oo + od * t;
                let d2 = p.x * p.x + p.y * p.y;
                if d2 > radius * radius || d2 < inner_radius * inner_radius {
                    return None;
                }
                if phi_max < 2.0 * PI {
                    let mut phi = p.y.atan2(p.x);
                    if phi < 0.0 {
                        phi += 2.0 * PI;
                    }
                    if phi > phi_max {
                        return None;
                    }
                }
                Some((t, Vec3::new(p.x, p.y, height)))
            }
        }
    }

    /// The surface geometry at an object-space point `p` on the quadric.
    pub fn interaction(&self, p: Vec3) -> SurfaceGeom {
        let mut p = p;
        let (uv, dpdu, dpdv, dndu, dndv) = match self.kind {
            QuadricKind::Sphere {
                radius,
                theta_z_min,
                theta_z_max,
                phi_max,
                ..
            } => {
                if p.x == 0.0 && p.y == 0.0 {
                    p.x = 1e-5 * radius;
                }
                let mut phi = p.y.atan2(p.x);
                if phi < 0.0 {
                    phi += 2.0 * PI;
                }
                let cos_theta = (p.z / radius).clamp(-1.0, 1.0);
                let theta = cos_theta.acos();
                let u = phi / phi_max;
                let v = (theta - theta_z_min) / (theta_z_max - theta_z_min);
                let zr = (p.x * p.x + p.y * p.y).sqrt();
                let (cos_phi, sin_phi) = (p.x / zr, p.y / zr);
                let sin_theta = (1.0 - cos_theta * cos_theta).max(0.0).sqrt();
                let dpdu = Vec3::new(-phi_max * p.y, phi_max * p.x, 0.0);
                let dpdv = (theta_z_max - theta_z_min)
                    * Vec3::new(p.z * cos_phi, p.z * sin_phi, -radius * sin_theta);
                // On a sphere n = p / r, so its derivatives are the position's over r.
                (Vec2::new(u, v), dpdu, dpdv, dpdu / radius, dpdv / radius)
            }
            QuadricKind::Disk {
                radius,
                inner_radius,
                phi_max,
                ..
            } => {
                let r = (p.x * p.x + p.y * p.y).sqrt();
                let mut phi = p.y.atan2(p.x);
                if phi < 0.0 {
                    phi += 2.0 * PI;
                }
                let u = phi / phi_max;
                let v = (radius - r) / (radius - inner_radius);
                let dpdu = Vec3::new(-phi_max * p.y, phi_max * p.x, 0.0);
                let dpdv = if r > 0.0 {
                    Vec3::new(p.x, p.y, 0.0) * ((inner_radius - radius) / r)
                } else {
                    Vec3::new(inner_radius - radius, 0.0, 0.0)
                };
                (Vec2::new(u, v), dpdu, dpdv, Vec3::ZERO, Vec3::ZERO)
            }
        };
        let m = &self.world_from_object;
        let dpdu_w = m.transform_vector3(dpdu);
        let dpdv_w = m.transform_vector3(dpdv);
        let mut n = (self.normal_m * dpdu.cross(dpdv)).normalize_or_zero();
        if n == Vec3::ZERO {
            n = (self.normal_m * self.object_normal(p)).normalize_or_zero();
        }
        let (mut dndu_w, mut dndv_w) = (self.normal_m * dndu, self.normal_m * dndv);
        if self.flip {
            n = -n;
            dndu_w = -dndu_w;
            dndv_w = -dndv_w;
        }
        SurfaceGeom {
            p: m.transform_point3(p),
            n,
            uv,
            dpdu: dpdu_w,
            dpdv: dpdv_w,
            ns: n,
            dpdus: dpdu_w,
            dpdvs: dpdv_w,
            dndus: dndu_w,
            dndvs: dndv_w,
            face_index: 0,
            err_scale: self.err_scale,
        }
    }

    fn object_normal(&self, p: Vec3) -> Vec3 {
        match self.kind {
            QuadricKind::Sphere { .. } => p,
            QuadricKind::Disk { .. } => Vec3::Z,
        }
    }

    /// World normal at an object-space point, oriented like hits.
    fn world_normal(&self, p_obj: Vec3) -> Vec3 {
        let n = (self.normal_m * self.object_normal(p_obj)).normalize_or_zero();
        if self.flip { -n } else { n }
    }

    /// Ratio of world to object area at an object-space point (Nanson's formula).
    fn area_scale(&self, p_obj: Vec3) -> f32 {
        let n = self.object_normal(p_obj).normalize_or_zero();
        self.det * (self.normal_m * n).length()
    }

    /// A point uniform over the object-space surface: world position, normal, and the
    /// density with respect to world area.
    pub fn sample_area(&self, u: Vec2) -> (Vec3, Vec3, f32) {
        let p = match self.kind {
            QuadricKind::Sphere {
                radius,
                z_min,
                z_max,
                phi_max,
                ..
            } => {
                let z = z_min + u.x * (z_max - z_min);
                let r = (radius * radius - z * z).max(0.0).sqrt();
                let phi = u.y * phi_max;
                Vec3::new(r * phi.cos(), r * phi.sin(), z)
            }
            QuadricKind::Disk {
                height,
                radius,
                inner_radius,
                phi_max,
            } => {
                let r = (inner_radius * inner_radius
                    + u.x * (radius * radius - inner_radius * inner_radius))
                    .sqrt();
                let phi = u.y * phi_max;
                Vec3::new(r * phi.cos(), r * phi.sin(), height)
            }
        };
        let area = self.object_area();
        let pdf = if area > 0.0 {
            1.0 / (area * self.area_scale(p))
        } else {
            0.0
        };
        (
            self.world_from_object.transform_point3(p),
            self.world_normal(p),
            pdf,
        )
    }

    /// The sphere's centre and radius in world space, when its visible cone can be
    /// sampled (a full sphere under a similarity transform) and `ref_p` is outside.
    fn cone(&self, ref_p: Vec3) -> Option<(Vec3, f32, f32)> {
        let QuadricKind::Sphere {
            radius,
            z_min,
            z_max,
            phi_max,
            ..
        } = self.kind
        else {
            return None;
        };
        if !self.similarity || z_min > -radius || z_max < radius || phi_max < 2.0 * PI {
            return None;
        }
        let c = self.world_from_object.transform_point3(Vec3::ZERO);
        let r = radius * self.det.cbrt();
        let d2 = (ref_p - c).length_squared();
        if d2 <= r * r * 1.0001 {
            return None;
        }
        Some((c, r, d2))
    }

    /// Sample a point on the quadric as seen from `ref_p`: position, normal and the
    /// density with respect to solid angle at `ref_p`. Full spheres seen from outside
    /// are sampled uniformly in their cone of directions (as pbrt-v4 does).
    pub fn sample_from(&self, ref_p: Vec3, u: Vec2) -> Option<(Vec3, Vec3, f32)> {
        if let Some((c, r, d2)) = self.cone(ref_p) {
            let sin2_max = r * r / d2;
            let sin_max = sin2_max.sqrt();
            let cos_max = (1.0 - sin2_max).max(0.0).sqrt();
            let mut one_minus_cos_max = 1.0 - cos_max;
            let mut cos_t = (cos_max - 1.0) * u.x + 1.0;
            let mut sin2_t = 1.0 - cos_t * cos_t;
            if sin2_max < 0.000_685_23 {
                // Small cones: work with sin² directly to keep precision.
                sin2_t = sin2_max * u.x;
                cos_t = (1.0 - sin2_t).sqrt();
                one_minus_cos_max = sin2_max / 2.0;
            }
            // Angle at the centre between the direction to ref_p and the sampled point.
            let cos_alpha = sin2_t / sin_max + cos_t * (1.0 - sin2_t / sin2_max).max(0.0).sqrt();
            let sin_alpha = (1.0 - cos_alpha * cos_alpha).max(0.0).sqrt();
            let phi = u.y * 2.0 * PI;
            let w = (c - ref_p).normalize();
            let (s, t) = coordinate_system(w);
            // The point's normal points back towards ref_p's side: -w rotated by alpha.
            let nl = Vec3::new(sin_alpha * phi.cos(), sin_alpha * phi.sin(), cos_alpha);
            let n_out = -(s * nl.x + t * nl.y + w * nl.z);
            let p = c + r * n_out;
            let n = if self.flip { -n_out } else { n_out };
            return Some((p, n, 1.0 / (2.0 * PI * one_minus_cos_max)));
        }
        let (p, n, pdf_a) = self.sample_area(u);
        let wi = p - ref_p;
        let d2 = wi.length_squared();
        if d2 == 0.0 {
            return None;
        }
        let cos = n.dot(-wi.normalize()).abs();
        if cos == 0.0 {
            return None;
        }
        Some((p, n, pdf_a * d2 / cos))
    }

    /// Solid-angle density of [`Quadric::sample_from`] for the direction towards world
    /// point `p` (on the quadric, object-space point `p_obj`) with normal `n`.
    pub fn pdf_from(&self, ref_p: Vec3, p: Vec3, p_obj: Vec3, n: Vec3) -> f32 {
        if let Some((_, r, d2)) = self.cone(ref_p) {
            let sin2_max = r * r / d2;
            let cos_max = (1.0 - sin2_max).max(0.0).sqrt();
            let one_minus = if sin2_max < 0.000_685_23 {
                sin2_max / 2.0
            } else {
                1.0 - cos_max
            };
            return 1.0 / (2.0 * PI * one_minus);
        }
        let area = self.object_area();
        if area <= 0.0 {
            return 0.0;
        }
        let pdf_a = 1.0 / (area * self.area_scale(p_obj));
        let wi = p - ref_p;
        let d2 = wi.length_squared();
        let cos = n.dot(wi.normalize_or_zero()).abs();
        if cos == 0.0 { 0.0 } else { pdf_a * d2 / cos }
    }

    /// The object-space point for a world point on the surface.
    pub fn to_object(&self, p: Vec3) -> Vec3 {
        self.object_from_world.transform_point3(p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sphere_hits_and_normals() {
        let s = Quadric::sphere(
            2.0,
            -2.0,
            2.0,
            360.0,
            Mat4::from_translation(Vec3::new(0.0, 0.0, 5.0)),
            false,
        );
        let (t, p) = s.intersect(Vec3::ZERO, Vec3::Z, f32::INFINITY).unwrap();
        assert!((t - 3.0).abs() < 1e-5);
        let g = s.interaction(p);
        assert!((g.p - Vec3::new(0.0, 0.0, 3.0)).length() < 1e-4);
        assert!(
            (g.n - Vec3::new(0.0, 0.0, -1.0)).length() < 1e-3,
            "outward: {}",
            g.n
        );
        // From inside, the far side.
        let (t, _) = s
            .intersect(Vec3::new(0.0, 0.0, 5.0), Vec3::X, f32::INFINITY)
            .unwrap();
        assert!((t - 2.0).abs() < 1e-5);
        assert!(s.intersect(Vec3::ZERO, Vec3::X, f32::INFINITY).is_none());
        assert!(s.intersect(Vec3::ZERO, Vec3::Z, 2.5).is_none());
        let r = Quadric::sphere(2.0, -2.0, 2.0, 360.0, Mat4::IDENTITY, true);
        let (_, p) = r
            .intersect(Vec3::new(0.0, 0.0, -5.0), Vec3::Z, f32::INFINITY)
            .unwrap();
        assert!(
            (r.interaction(p).n - Vec3::Z).length() < 1e-3,
            "reversed: inward"
        );
    }

    #[test]
    fn partial_sphere_and_disk() {
        let hemi = Quadric::sphere(1.0, 0.0, 1.0, 360.0, Mat4::IDENTITY, false);
        // A ray through the lower half passes through it and hits the upper half's inside.
        let (t, p) = hemi
            .intersect(Vec3::new(0.0, 0.0, -3.0), Vec3::Z, f32::INFINITY)
            .unwrap();
        assert!((t - 4.0).abs() < 1e-5 && p.z > 0.99);
        let d = Quadric::disk(1.0, 2.0, 0.5, 360.0, Mat4::IDENTITY, false);
        assert!(d.intersect(Vec3::ZERO, Vec3::Z, 10.0).is_none(), "hole");
        let (t, p) = d
            .intersect(Vec3::new(1.0, 0.0, 0.0), Vec3::Z, 10.0)
            .unwrap();
        assert!((t - 1.0).abs() < 1e-6);
        let g = d.interaction(p);
        assert!((g.n - Vec3::Z).length() < 1e-6);
        assert!((d.area() - PI * (4.0 - 0.25)).abs() < 1e-4);
    }

    #[test]
    fn sampling_densities_integrate_to_one() {
        // Monte Carlo over uniform directions: ∫ pdf_from dω over directions that hit
        // the shape must be 1, for the cone strategy and the area strategy.
        // (Shapes sit near the equator of the direction grid, where it is fine.)
        let shapes = [
            Quadric::sphere(
                0.5,
                -0.5,
                0.5,
                360.0,
                Mat4::from_translation(Vec3::new(3.0, 0.0, 0.0)),
                false,
            ),
            Quadric::disk(
                0.0,
                1.0,
                0.0,
                360.0,
                Mat4::from_translation(Vec3::new(3.0, 0.5, 0.0)) * Mat4::from_rotation_y(1.3),
                false,
            ),
        ];
        for s in &shapes {
            let n = 400;
            let mut sum = 0.0f64;
            for i in 0..n {
                for j in 0..n {
                    let u = Vec2::new((i as f32 + 0.5) / n as f32, (j as f32 + 0.5) / n as f32);
                    let d = crate::math::warp::uniform_sphere(u);
                    if let Some((t, po)) = s.intersect(Vec3::ZERO, d, f32::INFINITY) {
                        let g = s.interaction(po);
                        let _ = t;
                        sum += s.pdf_from(Vec3::ZERO, g.p, po, g.n) as f64 * 4.0 * PI as f64
                            / (n * n) as f64;
                    }
                }
            }
            assert!((sum - 1.0).abs() < 0.02, "{:?}: {sum}", s.kind);
            // Samples land on the surface and agree with pdf_from.
            let (p, nrm, pdf) = s.sample_from(Vec3::ZERO, Vec2::new(0.3, 0.7)).unwrap();
            let (t, po) = s
                .intersect(Vec3::ZERO, p.normalize(), f32::INFINITY)
                .unwrap();
            assert!(
                (t - p.length()).abs() < 1e-3 * p.length(),
                "{t} {}",
                p.length()
            );
            let g = s.interaction(po);
            assert!((g.n - nrm).length() < 1e-2);
            assert!((s.pdf_from(Vec3::ZERO, g.p, po, g.n) - pdf).abs() < 1e-2 * pdf);
        }
        // A partial sphere (seen twice along some directions) is checked on its area:
        // samples stay inside the clip and the density is 1 / area.
        let s = Quadric::sphere(
            0.5,
            -0.2,
            0.5,
            270.0,
            Mat4::from_translation(Vec3::new(3.0, 0.0, 0.0)),
            false,
        );
        assert!((s.area() - 1.5 * PI * 0.5 * 0.7).abs() < 1e-5);
        for i in 0..50 {
            let (p, _, pdf) = s.sample_area(Vec2::new(i as f32 / 50.0, (i * 7 % 50) as f32 / 50.0));
            let q = s.to_object(p);
            assert!(q.z >= -0.2 - 1e-5 && q.z <= 0.5 + 1e-5 && (q.length() - 0.5).abs() < 1e-5);
            let phi = q.y.atan2(q.x).rem_euclid(2.0 * PI);
            assert!(phi <= 1.5 * PI + 1e-4);
            assert!((pdf * s.area() - 1.0).abs() < 1e-4);
        }
    }
}
