//! Triangle meshes: storage, the surface geometry at a hit (pbrt-v4's conventions for
//! normals, uv and tangents) and uniform area sampling for area lights.

use super::{Bounds, SurfaceGeom};
use crate::math::warp::{coordinate_system, uniform_triangle};
use crate::shared::Shared;
use glam::{Vec2, Vec3};

/// One triangle's corners and per-vertex attributes, gathered from a mesh: all that area
/// sampling and the orientation of its normal need (area lights keep one per emissive
/// triangle, so they do not depend on where the mesh is stored).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Tri {
    /// Corner positions.
    pub p: [Vec3; 3],
    /// Corner shading normals, if the mesh has them.
    pub n: Option<[Vec3; 3]>,
    /// Corner texture coordinates, if the mesh has them.
    pub uv: Option<[Vec2; 3]>,
    /// Flip the winding normal (meshes without shading normals).
    pub flip: bool,
}

impl Tri {
    /// Area.
    pub fn area(&self) -> f32 {
        0.5 * (self.p[1] - self.p[0])
            .cross(self.p[2] - self.p[0])
            .length()
    }

    fn uv_or_default(&self) -> [Vec2; 3] {
        self.uv.unwrap_or([
            Vec2::new(0.0, 0.0),
            Vec2::new(1.0, 0.0),
            Vec2::new(1.0, 1.0),
        ])
    }

    /// The geometric normal, as oriented at hits: from the winding (flipped by `flip`),
    /// then turned to the side of the interpolated shading normal.
    pub fn oriented_normal(&self, b: [f32; 3]) -> Vec3 {
        let [p0, p1, p2] = self.p;
        let mut n = (p0 - p2).cross(p1 - p2).normalize_or_zero();
        if let Some(ns) = &self.n {
            let s = ns[0] * b[0] + ns[1] * b[1] + ns[2] * b[2];
            if s.dot(n) < 0.0 {
                n = -n;
            }
        } else if self.flip {
            n = -n;
        }
        n
    }

    /// A uniformly distributed point: position, oriented geometric normal (as at hits)
    /// and uv. The density with respect to area is 1 / area.
    pub fn sample(&self, u: Vec2) -> (Vec3, Vec3, Vec2) {
        let b = uniform_triangle(u);
        let [p0, p1, p2] = self.p;
        let p = p0 * b[0] + p1 * b[1] + p2 * b[2];
        let uv = self.uv_or_default();
        (
            p,
            self.oriented_normal(b),
            uv[0] * b[0] + uv[1] * b[1] + uv[2] * b[2],
        )
    }
}

/// A triangle mesh in the space of the BVH that holds it (world space, or object space
/// for instanced objects).
#[derive(Clone, Debug, Default)]
pub struct TriangleMesh {
    /// Vertex positions.
    pub positions: Shared<Vec3>,
    /// Per-vertex shading normals (already flipped for `ReverseOrientation`; need not be
    /// unit length: they are normalised after interpolation, as pbrt does).
    pub normals: Option<Shared<Vec3>>,
    /// Per-vertex texture coordinates.
    pub uvs: Option<Shared<Vec2>>,
    /// Three vertex indices per triangle.
    pub indices: Shared<u32>,
    /// Optional per-triangle face index.
    pub face_indices: Option<Shared<i32>>,
    /// `ReverseOrientation` XOR the transform swapping handedness: flips the geometric
    /// normal of meshes without shading normals.
    pub flip_normal: bool,
}

impl TriangleMesh {
    /// Bytes this mesh owns (for memory accounting; arrays that point into a loaded blob
    /// are counted with the blob).
    pub fn memory_bytes(&self) -> usize {
        self.positions.owned_bytes()
            + self.normals.as_ref().map_or(0, |n| n.owned_bytes())
            + self.uvs.as_ref().map_or(0, |u| u.owned_bytes())
            + self.indices.owned_bytes()
            + self.face_indices.as_ref().map_or(0, |f| f.owned_bytes())
    }

    /// Number of triangles.
    pub fn len(&self) -> usize {
        self.indices.len() / 3
    }

    /// Whether the mesh has no triangles.
    pub fn is_empty(&self) -> bool {
        self.indices.is_empty()
    }

    #[inline]
    fn idx(&self, tri: u32) -> [usize; 3] {
        let i = tri as usize * 3;
        [
            self.indices[i] as usize,
            self.indices[i + 1] as usize,
            self.indices[i + 2] as usize,
        ]
    }

    /// The three corners of a triangle.
    #[inline]
    pub fn corners(&self, tri: u32) -> [Vec3; 3] {
        let [a, b, c] = self.idx(tri);
        [self.positions[a], self.positions[b], self.positions[c]]
    }

    /// One triangle with its attributes.
    pub fn tri(&self, tri: u32) -> Tri {
        let v = self.idx(tri);
        Tri {
            p: v.map(|i| self.positions[i]),
            n: self.normals.as_ref().map(|n| v.map(|i| n[i])),
            uv: self.uvs.as_ref().map(|uv| v.map(|i| uv[i])),
            flip: self.flip_normal,
        }
    }

    /// Area of a triangle.
    pub fn area(&self, tri: u32) -> f32 {
        let [p0, p1, p2] = self.corners(tri);
        0.5 * (p1 - p0).cross(p2 - p0).length()
    }

    /// Bounds of the whole mesh.
    pub fn bounds(&self) -> Bounds {
        let mut b = Bounds::EMPTY;
        for &i in &self.indices {
            b.include(self.positions[i as usize]);
        }
        b
    }

    /// The surface geometry at barycentrics (1 − b1 − b2, b1, b2) of triangle `tri`.
    pub fn interaction(&self, tri: u32, b1: f32, b2: f32) -> SurfaceGeom {
        let v = self.idx(tri);
        let b0 = 1.0 - b1 - b2;
        let [p0, p1, p2] = [
            self.positions[v[0]],
            self.positions[v[1]],
            self.positions[v[2]],
        ];
        let t = self.tri(tri);
        let uv = t.uv_or_default();
        let duv02 = uv[0] - uv[2];
        let duv12 = uv[1] - uv[2];
        let dp02 = p0 - p2;
        let dp12 = p1 - p2;
        let det = duv02.x * duv12.y - duv02.y * duv12.x;
        let degenerate_uv = det.abs() < 1e-9;
        let (mut dpdu, mut dpdv) = (Vec3::ZERO, Vec3::ZERO);
        if !degenerate_uv {
            let inv = 1.0 / det;
            dpdu = (duv12.y * dp02 - duv02.y * dp12) * inv;
            dpdv = (duv02.x * dp12 - duv12.x * dp02) * inv;
        }
        if degenerate_uv || dpdu.cross(dpdv).length_squared() == 0.0 {
            let ng = (p2 - p0).cross(p1 - p0);
            let (a, b) = coordinate_system(ng.normalize_or_zero());
            dpdu = a;
            dpdv = b;
        }
        let p = p0 * b0 + p1 * b1 + p2 * b2;
        let uv_hit = uv[0] * b0 + uv[1] * b1 + uv[2] * b2;
        let n = t.oriented_normal([b0, b1, b2]);
        let mut g = SurfaceGeom {
            p,
            n,
            uv: uv_hit,
            dpdu,
            dpdv,
            ns: n,
            dpdus: dpdu,
            dpdvs: dpdv,
            dndus: Vec3::ZERO,
            dndvs: Vec3::ZERO,
            face_index: self
                .face_indices
                .as_ref()
                .map(|f| f[tri as usize])
                .unwrap_or(0),
            err_scale: p0.abs().max(p1.abs()).max(p2.abs()).max_element(),
        };
        if let Some(nrm) = &self.normals {
            let [n0, n1, n2] = [nrm[v[0]], nrm[v[1]], nrm[v[2]]];
            let s = n0 * b0 + n1 * b1 + n2 * b2;
            let ns = if s.length_squared() > 0.0 {
                s.normalize()
            } else {
                n
            };
            // Shading tangents: dpdu made perpendicular to ns.
            let mut ss = dpdu;
            let mut ts = ns.cross(ss);
            if ts.length_squared() > 0.0 {
                ss = ts.cross(ns);
                // dpdv's component perpendicular to ns, on the same side as ts.
                let pv = dpdv - ns * ns.dot(dpdv);
                if pv.length_squared() > 0.0 {
                    ts = pv;
                }
            } else {
                let (a, b) = coordinate_system(ns);
                ss = a;
                ts = b;
            }
            let dn1 = n0 - n2;
            let dn2 = n1 - n2;
            let (dndu, dndv) = if degenerate_uv {
                let dn = (n2 - n0).cross(n1 - n0);
                if dn.length_squared() == 0.0 {
                    (Vec3::ZERO, Vec3::ZERO)
                } else {
                    coordinate_system(dn.normalize())
                }
            } else {
                let inv = 1.0 / det;
                (
                    (duv12.y * dn1 - duv02.y * dn2) * inv,
                    (duv02.x * dn2 - duv12.x * dn1) * inv,
                )
            };
            g.set_shading(ns, ss, ts, dndu, dndv, true);
        }
        g
    }

    /// A uniformly distributed point on triangle `tri` (see [`Tri::sample`]).
    pub fn sample(&self, tri: u32, u: Vec2) -> (Vec3, Vec3, Vec2) {
        self.tri(tri).sample(u)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quad(flip: bool, normals: Option<Vec<Vec3>>) -> TriangleMesh {
        TriangleMesh {
            positions: vec![
                Vec3::new(0.0, 0.0, 0.0),
                Vec3::new(1.0, 0.0, 0.0),
                Vec3::new(1.0, 1.0, 0.0),
                Vec3::new(0.0, 1.0, 0.0),
            ]
            .into(),
            normals: normals.map(Into::into),
            uvs: Some(
                vec![
                    Vec2::new(0.0, 0.0),
                    Vec2::new(2.0, 0.0),
                    Vec2::new(2.0, 2.0),
                    Vec2::new(0.0, 2.0),
                ]
                .into(),
            ),
            indices: vec![0, 1, 2, 2, 3, 0].into(),
            face_indices: None,
            flip_normal: flip,
        }
    }

    #[test]
    fn interaction_geometry() {
        let m = quad(false, None);
        let g = m.interaction(0, 0.25, 0.25);
        // b0 = 0.5 at (0,0), b1 = 0.25 at (1,0), b2 = 0.25 at (1,1).
        assert!((g.p - Vec3::new(0.5, 0.25, 0.0)).length() < 1e-6);
        assert!((g.uv - Vec2::new(1.0, 0.5)).length() < 1e-6);
        // pbrt's normal for counter-clockwise (seen from +z) winding is +z.
        assert!((g.n - Vec3::Z).length() < 1e-6, "{}", g.n);
        assert!((g.dpdu - Vec3::new(0.5, 0.0, 0.0)).length() < 1e-6);
        assert!((g.dpdv - Vec3::new(0.0, 0.5, 0.0)).length() < 1e-6);
        let f = quad(true, None).interaction(0, 0.25, 0.25);
        assert!((f.n + Vec3::Z).length() < 1e-6);
        assert!((m.area(0) - 0.5).abs() < 1e-6);
    }

    #[test]
    fn shading_normals_are_authoritative() {
        let m = quad(false, Some(vec![Vec3::Z * -2.0; 4]));
        let g = m.interaction(1, 0.3, 0.3);
        assert!((g.ns + Vec3::Z).length() < 1e-6);
        assert!(
            (g.n + Vec3::Z).length() < 1e-6,
            "geometric normal follows shading normal"
        );
        assert!(g.dpdus.dot(g.ns).abs() < 1e-6);
        let (_, n, _) = m.sample(0, Vec2::new(0.3, 0.6));
        assert!((n + Vec3::Z).length() < 1e-6);
    }
}
