//! Shapes: triangle meshes (with the PLY reader and Loop subdivision that feed them),
//! quadrics and bilinear patches, and the local surface geometry at a hit.

pub mod bilinear;
pub mod loop_subdiv;
pub mod mesh;
pub mod ply;
pub mod quadric;

use glam::{Mat3, Mat4, Vec2, Vec3};

/// The differential geometry of a surface point: what shading, texturing and light
/// sampling need to know about a hit.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SurfaceGeom {
    /// Position.
    pub p: Vec3,
    /// Geometric normal (unit), oriented as pbrt-v4 orients it: it decides which side of
    /// a one-sided area light emits.
    pub n: Vec3,
    /// Surface parameters.
    pub uv: Vec2,
    /// ∂p/∂u.
    pub dpdu: Vec3,
    /// ∂p/∂v.
    pub dpdv: Vec3,
    /// Shading normal (unit, same hemisphere as `n`).
    pub ns: Vec3,
    /// Shading ∂p/∂u (perpendicular to `ns`).
    pub dpdus: Vec3,
    /// Shading ∂p/∂v.
    pub dpdvs: Vec3,
    /// Shading ∂n/∂u.
    pub dndus: Vec3,
    /// Shading ∂n/∂v.
    pub dndvs: Vec3,
    /// `faceIndices` value of the primitive (0 if none).
    pub face_index: i32,
    /// Magnitude of the coordinates the hit was computed from (the primitive's vertices
    /// or centre and radius): the floating-point error of `p` is proportional to it, so
    /// rays leaving the surface start this far times a small factor off it.
    pub err_scale: f32,
}

impl SurfaceGeom {
    /// Apply a rigid or affine transform (an instance's), as pbrt-v4 transforms
    /// interactions: normals by the inverse transpose, the shading normal kept on the
    /// geometric normal's side.
    pub fn transformed(&self, m: &Mat4, normal_m: &Mat3) -> SurfaceGeom {
        let n = (*normal_m * self.n).normalize_or_zero();
        let ns = (*normal_m * self.ns).normalize_or_zero();
        SurfaceGeom {
            p: m.transform_point3(self.p),
            n,
            uv: self.uv,
            dpdu: m.transform_vector3(self.dpdu),
            dpdv: m.transform_vector3(self.dpdv),
            ns: if ns.dot(n) < 0.0 { -ns } else { ns },
            dpdus: m.transform_vector3(self.dpdus),
            dpdvs: m.transform_vector3(self.dpdvs),
            dndus: *normal_m * self.dndus,
            dndvs: *normal_m * self.dndvs,
            face_index: self.face_index,
            err_scale: {
                // Bound on |m·q|∞ for |q|∞ ≤ err_scale: translation plus row sums.
                let l = Mat3::from_mat4(*m);
                let rows = l.x_axis.abs() + l.y_axis.abs() + l.z_axis.abs();
                m.w_axis.truncate().abs().max_element() + rows.max_element() * self.err_scale
            },
        }
    }

    /// Set the shading frame from a shading normal the way pbrt-v4 does for meshes with
    /// per-vertex normals: the shading normal is authoritative and the geometric normal
    /// is flipped to its side.
    pub fn set_shading(
        &mut self,
        ns: Vec3,
        dpdus: Vec3,
        dpdvs: Vec3,
        dndus: Vec3,
        dndvs: Vec3,
        authoritative: bool,
    ) {
        self.ns = ns;
        if authoritative {
            if self.n.dot(ns) < 0.0 {
                self.n = -self.n;
            }
        } else if ns.dot(self.n) < 0.0 {
            self.ns = -ns;
        }
        self.dpdus = dpdus;
        self.dpdvs = dpdvs;
        self.dndus = dndus;
        self.dndvs = dndvs;
    }
}

/// The matrix that transforms normals for `m` (its inverse transpose).
pub fn normal_matrix(m: &Mat4) -> Mat3 {
    Mat3::from_mat4(*m).inverse().transpose()
}

/// Whether `m` mirrors space (negative determinant), which flips the winding of
/// transformed triangles.
pub fn swaps_handedness(m: &Mat4) -> bool {
    Mat3::from_mat4(*m).determinant() < 0.0
}

/// An axis-aligned bounding box.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bounds {
    /// Minimum corner.
    pub min: Vec3,
    /// Maximum corner.
    pub max: Vec3,
}

impl Bounds {
    /// The empty box (union identity).
    pub const EMPTY: Bounds = Bounds {
        min: Vec3::splat(f32::INFINITY),
        max: Vec3::splat(f32::NEG_INFINITY),
    };

    /// Grow to include `p`.
    pub fn include(&mut self, p: Vec3) {
        self.min = self.min.min(p);
        self.max = self.max.max(p);
    }

    /// Union of two boxes.
    pub fn union(&self, o: &Bounds) -> Bounds {
        Bounds {
            min: self.min.min(o.min),
            max: self.max.max(o.max),
        }
    }

    /// Whether the box contains nothing.
    pub fn is_empty(&self) -> bool {
        self.min.x > self.max.x || self.min.y > self.max.y || self.min.z > self.max.z
    }

    /// The box of the eight transformed corners.
    pub fn transformed(&self, m: &Mat4) -> Bounds {
        if self.is_empty() {
            return *self;
        }
        let mut b = Bounds::EMPTY;
        for i in 0..8 {
            let c = Vec3::new(
                if i & 1 == 0 { self.min.x } else { self.max.x },
                if i & 2 == 0 { self.min.y } else { self.max.y },
                if i & 4 == 0 { self.min.z } else { self.max.z },
            );
            b.include(m.transform_point3(c));
        }
        b
    }

    /// Centre and radius of the bounding sphere.
    pub fn bounding_sphere(&self) -> (Vec3, f32) {
        if self.is_empty() {
            return (Vec3::ZERO, 0.0);
        }
        let c = (self.min + self.max) * 0.5;
        (c, (self.max - c).length())
    }

    /// Ray slab test: the entry and exit parameters, if the ray meets the box in
    /// [0, tmax].
    #[inline]
    pub fn intersect(&self, o: Vec3, inv_d: Vec3, tmax: f32) -> Option<(f32, f32)> {
        let t0 = (self.min - o) * inv_d;
        let t1 = (self.max - o) * inv_d;
        let tn = t0.min(t1).max_element().max(0.0);
        let tf = t0.max(t1).min_element().min(tmax);
        // NaNs (0 * inf) make the comparison false, i.e. a conservative hit is lost
        // only for rays exactly in a slab plane, where max/min above already skip NaN.
        if tn <= tf { Some((tn, tf)) } else { None }
    }
}
