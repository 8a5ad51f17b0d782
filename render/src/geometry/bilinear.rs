//! Bilinear patches (pbrt-v4's `bilinearmesh`, and the quads of PLY files): exact
//! ray–patch intersection and sampling. Patches that are parallelograms are exactly two
//! triangles and are turned into triangles by the scene builder instead.

use super::{Bounds, SurfaceGeom};
use glam::{Vec2, Vec3};

/// One patch p(u, v) = lerp(v, lerp(u, p00, p10), lerp(u, p01, p11)), in the space of
/// the BVH that holds it.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BilinearPatch {
    /// Corners p00, p10, p01, p11.
    pub p: [Vec3; 4],
    /// Corner shading normals (same order), if the mesh has them.
    pub n: Option<[Vec3; 4]>,
    /// Corner texture coordinates, if the mesh has them; (u, v) otherwise.
    pub uv: Option<[Vec2; 4]>,
    /// `ReverseOrientation` XOR handedness swap.
    pub flip: bool,
    /// faceIndices value.
    pub face_index: i32,
}

impl BilinearPatch {
    /// Bounds of the four corners (a bilinear patch lies in their convex hull).
    pub fn bounds(&self) -> Bounds {
        let mut b = Bounds::EMPTY;
        for p in self.p {
            b.include(p);
        }
        b
    }

    /// Whether the patch is a parallelogram (then it is exactly two triangles).
    pub fn is_parallelogram(&self) -> bool {
        let [p00, p10, p01, p11] = self.p;
        let d = (p00 + p11) - (p10 + p01);
        let scale = (p10 - p00).length().max((p01 - p00).length());
        d.length() <= 1e-6 * scale
    }

    /// Whether the patch is exactly two triangles, including its interpolated uv and
    /// normals: a parallelogram whose corner attributes are affine too.
    pub fn is_affine(&self) -> bool {
        if !self.is_parallelogram() {
            return false;
        }
        let uv_ok = self.uv.is_some_and(|t| {
            ((t[0] + t[3]) - (t[1] + t[2])).length() <= 1e-6 * (t[1] - t[0]).length().max(1e-6)
        });
        let n_ok = self.n.is_none_or(|n| {
            ((n[0] + n[3]) - (n[1] + n[2])).length() <= 1e-6 * n[0].length().max(1e-6)
        });
        uv_ok && n_ok
    }

    #[inline]
    fn at(&self, u: f32, v: f32) -> Vec3 {
        let [p00, p10, p01, p11] = self.p;
        p00.lerp(p10, u).lerp(p01.lerp(p11, u), v)
    }

    #[inline]
    fn partials(&self, u: f32, v: f32) -> (Vec3, Vec3) {
        let [p00, p10, p01, p11] = self.p;
        (
            (p10 - p00).lerp(p11 - p01, v),
            (p01 - p00).lerp(p11 - p10, u),
        )
    }

    /// The first hit in (0, tmax): (t, u, v).
    ///
    /// For fixed u the patch is the segment A(u) + v·(B(u) − A(u)); the ray meets it
    /// where (A − o), (B − A) and d are coplanar, a quadratic in u. v and t then follow
    /// from 2D cross products.
    pub fn intersect(&self, o: Vec3, d: Vec3, tmax: f32) -> Option<(f32, f32, f32)> {
        let [p00, p10, p01, p11] = self.p;
        let q00 = p00 - o;
        let e10 = p10 - p00;
        let e00 = p01 - p00;
        let e11 = p11 - p10;
        let de = e11 - e00;
        let c = q00.cross(e00).dot(d);
        let b = (q00.cross(de) + e10.cross(e00)).dot(d);
        let a = e10.cross(de).dot(d);
        let mut roots = [f32::NAN; 2];
        if a.abs() <= 1e-9 * (b.abs() + c.abs()) {
            if b != 0.0 {
                roots[0] = -c / b;
            }
        } else {
            let disc = b * b - 4.0 * a * c;
            if disc < 0.0 {
                return None;
            }
            let s = disc.sqrt();
            let q = -0.5 * (b + s.copysign(b));
            roots[0] = q / a;
            if q != 0.0 {
                roots[1] = c / q;
            }
        }
        let mut best: Option<(f32, f32, f32)> = None;
        for u in roots {
            if !(0.0..=1.0).contains(&u) {
                continue;
            }
            let pa = q00 + e10 * u; // A(u) - o
            let pb = e00 + de * u; // B(u) - A(u)
            let n = d.cross(pb);
            let nn = n.length_squared();
            if nn == 0.0 {
                continue;
            }
            // o + t d = A + v pb  =>  t = (pa × pb)·(d × pb) / |d × pb|²,
            //                          v = (pa × d)·(d × pb) / |d × pb|².
            let t = pa.cross(pb).dot(n) / nn;
            let v = pa.cross(d).dot(n) / nn;
            if t > 0.0 && t < tmax && (0.0..=1.0).contains(&v) && best.is_none_or(|bst| t < bst.0) {
                best = Some((t, u, v));
            }
        }
        best
    }

    /// Surface geometry at (u, v).
    pub fn interaction(&self, u: f32, v: f32) -> SurfaceGeom {
        let p = self.at(u, v);
        let (mut dpdu, mut dpdv) = self.partials(u, v);
        let mut uv = Vec2::new(u, v);
        if let Some(t) = &self.uv {
            uv = t[0].lerp(t[1], u).lerp(t[2].lerp(t[3], u), v);
            // Re-express the partials with respect to the texture coordinates.
            let dsdu = (t[1] - t[0]).lerp(t[3] - t[2], v);
            let dsdv = (t[2] - t[0]).lerp(t[3] - t[1], u);
            let det = dsdu.x * dsdv.y - dsdu.y * dsdv.x;
            if det.abs() > 1e-9 {
                let inv = 1.0 / det;
                let dpds = (dpdu * dsdv.y - dpdv * dsdu.y) * inv;
                let dpdt = (dpdv * dsdu.x - dpdu * dsdv.x) * inv;
                if dpds.cross(dpdt).length_squared() > 0.0 {
                    dpdu = dpds;
                    dpdv = dpdt;
                }
            }
        }
        let mut n = dpdu.cross(dpdv).normalize_or_zero();
        if self.flip {
            n = -n;
        }
        let mut g = SurfaceGeom {
            p,
            n,
            uv,
            dpdu,
            dpdv,
            ns: n,
            dpdus: dpdu,
            dpdvs: dpdv,
            dndus: Vec3::ZERO,
            dndvs: Vec3::ZERO,
            face_index: self.face_index,
            err_scale: self
                .p
                .iter()
                .fold(0.0f32, |m, p| m.max(p.abs().max_element())),
        };
        if let Some(ns) = &self.n {
            let s = ns[0].lerp(ns[1], u).lerp(ns[2].lerp(ns[3], u), v);
            if s.length_squared() > 0.0 {
                let s = s.normalize();
                let ss = (dpdu - s * s.dot(dpdu)).normalize_or_zero() * dpdu.length();
                let ts = (dpdv - s * s.dot(dpdv)).normalize_or_zero() * dpdv.length();
                let dndu = (ns[1] - ns[0]).lerp(ns[3] - ns[2], v);
                let dndv = (ns[2] - ns[0]).lerp(ns[3] - ns[1], u);
                g.set_shading(s, ss, ts, dndu, dndv, true);
            }
        }
        g
    }

    /// Sample (u, v) uniformly: world point, oriented normal, uv, and the density with
    /// respect to area (1 / |∂p/∂u × ∂p/∂v|, exact for any patch).
    pub fn sample(&self, u: Vec2) -> (Vec3, Vec3, Vec2, f32) {
        let g = self.interaction(u.x, u.y);
        (g.p, g.n, g.uv, self.pdf_area(u.x, u.y))
    }

    /// Density with respect to area of [`BilinearPatch::sample`] at (u, v).
    pub fn pdf_area(&self, u: f32, v: f32) -> f32 {
        let (a, b) = self.partials(u, v);
        let j = a.cross(b).length();
        if j > 0.0 { 1.0 / j } else { 0.0 }
    }

    /// Surface area (by 8×8 Gauss–Legendre-free midpoint integration; exact for planar
    /// parallelograms and within 1e-4 relative for gently curved patches).
    pub fn area(&self) -> f32 {
        let n = 8;
        let mut a = 0.0;
        for i in 0..n {
            for j in 0..n {
                let (du, dv) =
                    self.partials((i as f32 + 0.5) / n as f32, (j as f32 + 0.5) / n as f32);
                a += du.cross(dv).length();
            }
        }
        a / (n * n) as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn saddle() -> BilinearPatch {
        BilinearPatch {
            p: [
                Vec3::new(0.0, 0.0, 0.0),
                Vec3::new(1.0, 0.0, 1.0),
                Vec3::new(0.0, 1.0, 1.0),
                Vec3::new(1.0, 1.0, 0.0),
            ],
            n: None,
            uv: None,
            flip: false,
            face_index: 0,
        }
    }

    #[test]
    fn hits_land_on_the_surface() {
        let s = saddle();
        assert!(!s.is_parallelogram());
        for i in 0..20 {
            for j in 0..20 {
                let (x, y) = ((i as f32 + 0.5) / 20.0, (j as f32 + 0.5) / 20.0);
                let o = Vec3::new(x, y, 5.0);
                let (t, u, v) = s.intersect(o, -Vec3::Z, f32::INFINITY).unwrap();
                // On the saddle p = (u, v, u + v - 2uv).
                assert!(
                    (u - x).abs() < 1e-4 && (v - y).abs() < 1e-4,
                    "{u} {v} vs {x} {y}"
                );
                let z = u + v - 2.0 * u * v;
                assert!((5.0 - t - z).abs() < 1e-4);
                // A slanted ray agrees with the parametric point.
                let d = Vec3::new(0.1, -0.2, -1.0);
                if let Some((t, u, v)) = s.intersect(o, d, f32::INFINITY) {
                    assert!((o + d * t - s.at(u, v)).length() < 1e-4);
                }
            }
        }
        assert!(
            s.intersect(Vec3::new(2.0, 2.0, 5.0), -Vec3::Z, f32::INFINITY)
                .is_none()
        );
        assert!(
            s.intersect(Vec3::new(0.5, 0.5, 5.0), -Vec3::Z, 1.0)
                .is_none()
        );
    }

    #[test]
    fn planar_quad_normal_and_area() {
        let q = BilinearPatch {
            p: [Vec3::ZERO, Vec3::X * 2.0, Vec3::Y, Vec3::new(2.0, 1.0, 0.0)],
            n: None,
            uv: None,
            flip: false,
            face_index: 0,
        };
        assert!(q.is_parallelogram());
        let g = q.interaction(0.5, 0.5);
        assert!((g.n - Vec3::Z).length() < 1e-6);
        assert!((q.area() - 2.0).abs() < 1e-5);
        assert!((q.pdf_area(0.3, 0.3) - 0.5).abs() < 1e-6);
    }
}
