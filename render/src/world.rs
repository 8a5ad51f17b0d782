//! The scene's geometry as a two-level BVH: bottom-level BVHs (triangles in our own
//! traversal of obvhs's compressed wide BVH, plus analytic shapes) placed by instances,
//! and the ray queries the integrator makes (closest hit, occlusion, alpha cut-outs).

use crate::accel::{Ray as TriRay, TriBvh};
use crate::geometry::bilinear::BilinearPatch;
use crate::geometry::mesh::TriangleMesh;
use crate::geometry::quadric::Quadric;
use crate::geometry::{Bounds, SurfaceGeom, normal_matrix};
use crate::math::hash::{hash_floats, hash_to_unit};
use crate::texture::{FloatTex, TexCtx};
use glam::{Mat3, Mat4, Vec2, Vec3, Vec3A};
use obvhs::bvh2::Bvh2;
use rayon::prelude::*;
use std::sync::Arc;

/// Per-primitive attributes shared by every shape kind.
#[derive(Clone, Debug, Default)]
pub struct PrimAttrs {
    /// Material index.
    pub material: u32,
    /// First light index (one light per triangle for meshes), if emissive.
    pub light: Option<u32>,
    /// Alpha cut-out texture.
    pub alpha: Option<Arc<FloatTex>>,
}

/// A mesh with its attributes.
#[derive(Clone, Debug)]
pub struct MeshPrim {
    /// Geometry.
    pub mesh: TriangleMesh,
    /// Attributes.
    pub attrs: PrimAttrs,
}

/// An analytic shape with its attributes.
#[derive(Clone, Debug)]
pub struct ShapePrim<S> {
    /// Geometry.
    pub shape: S,
    /// Attributes.
    pub attrs: PrimAttrs,
}

/// What a BLAS is built from.
#[derive(Clone, Debug, Default)]
pub struct BlasDesc {
    /// Triangle meshes.
    pub meshes: Vec<MeshPrim>,
    /// Spheres and disks.
    pub quadrics: Vec<ShapePrim<Quadric>>,
    /// Curved bilinear patches.
    pub patches: Vec<ShapePrim<BilinearPatch>>,
}

impl BlasDesc {
    /// Whether there is nothing in it.
    pub fn is_empty(&self) -> bool {
        self.meshes.iter().all(|m| m.mesh.is_empty())
            && self.quadrics.is_empty()
            && self.patches.is_empty()
    }

    /// Triangle count.
    pub fn triangles(&self) -> usize {
        self.meshes.iter().map(|m| m.mesh.len()).sum()
    }
}

/// Which primitive a ray hit, with what it needs to reconstruct the surface.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PrimHit {
    /// A triangle, with barycentrics of its second and third vertex.
    Tri {
        /// Mesh index in the BLAS.
        mesh: u32,
        /// Triangle index in the mesh.
        tri: u32,
        /// Barycentric of vertex 1.
        b1: f32,
        /// Barycentric of vertex 2.
        b2: f32,
    },
    /// A quadric, with the object-space hit point.
    Quadric {
        /// Index in the BLAS.
        idx: u32,
        /// Object-space point.
        p: Vec3,
    },
    /// A bilinear patch at (u, v).
    Patch {
        /// Index in the BLAS.
        idx: u32,
        /// Patch u.
        u: f32,
        /// Patch v.
        v: f32,
    },
}

/// A closest hit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Ray parameter.
    pub t: f32,
    /// Instance index.
    pub inst: u32,
    /// The primitive.
    pub prim: PrimHit,
}

/// A bottom-level BVH.
pub struct Blas {
    /// Meshes (triangle ids are offsets into their concatenation).
    pub meshes: Vec<MeshPrim>,
    tri_offsets: Vec<u32>,
    tris: TriBvh,
    /// Quadrics.
    pub quadrics: Vec<ShapePrim<Quadric>>,
    /// Patches.
    pub patches: Vec<ShapePrim<BilinearPatch>>,
    analytic: AnalyticSet,
    has_alpha: bool,
    /// Bounds of everything in it.
    pub bounds: Bounds,
}

/// The analytic shapes of a BLAS: few in practice, so a flat list with box tests, or a
/// binary BVH when there are many.
struct AnalyticSet {
    bounds: Vec<Bounds>,
    bvh: Option<Bvh2>,
}

impl AnalyticSet {
    fn new(bounds: Vec<Bounds>) -> AnalyticSet {
        let bvh = if bounds.len() > 8 {
            let aabbs: Vec<obvhs::aabb::Aabb> = bounds
                .iter()
                .map(|b| obvhs::aabb::Aabb::new(Vec3A::from(b.min), Vec3A::from(b.max)))
                .collect();
            let mut t = std::time::Duration::ZERO;
            Some(obvhs::bvh2::builder::build_bvh2(
                &aabbs,
                obvhs::BvhBuildParams::fast_build(),
                &mut t,
            ))
        } else {
            None
        };
        AnalyticSet { bounds, bvh }
    }

    /// Visit candidate primitives along the ray; `f(prim, tmax) -> Option<t>` tests one
    /// and returns its hit distance. Returns the closest accepted (t, prim), or stops at
    /// the first hit when `any`.
    fn visit(
        &self,
        o: Vec3,
        d: Vec3,
        tmax: f32,
        any: bool,
        f: &mut dyn FnMut(usize, f32) -> Option<f32>,
    ) -> Option<(f32, usize)> {
        let mut best: Option<(f32, usize)> = None;
        let mut tmax = tmax;
        match &self.bvh {
            None => {
                let inv = d.recip();
                for (i, b) in self.bounds.iter().enumerate() {
                    if b.intersect(o, inv, tmax).is_none() {
                        continue;
                    }
                    if let Some(t) = f(i, tmax) {
                        tmax = t;
                        best = Some((t, i));
                        if any {
                            break;
                        }
                    }
                }
            }
            Some(bvh) => {
                let ray = obvhs::ray::Ray::new(Vec3A::from(o), Vec3A::from(d), 0.0, tmax);
                let mut closure = |r: &obvhs::ray::Ray, id: usize| -> f32 {
                    let prim = bvh.primitive_indices[id] as usize;
                    match f(prim, r.tmax) {
                        Some(t) => {
                            best = Some((t, prim));
                            t
                        }
                        None => f32::INFINITY,
                    }
                };
                if any {
                    bvh.ray_traverse_miss(ray, &mut closure);
                } else {
                    let mut h = obvhs::ray::RayHit::none();
                    bvh.ray_traverse(ray, &mut h, &mut closure);
                }
            }
        }
        best
    }
}

/// pbrt-v4's stochastic alpha test: keep the hit with probability alpha, decided by a
/// hash of the ray so that the same ray always makes the same decision.
fn alpha_keeps(alpha: &FloatTex, p: Vec3, uv: Vec2, o: Vec3, d: Vec3) -> bool {
    let a = alpha.eval(&TexCtx {
        p,
        uv,
        n: Vec3::ZERO,
    });
    if a >= 1.0 {
        return true;
    }
    if a <= 0.0 {
        return false;
    }
    hash_to_unit(hash_floats(&[o.x, o.y, o.z, d.x, d.y, d.z])) <= a
}

impl Blas {
    /// Build the BVHs of `desc`.
    pub fn build(desc: BlasDesc) -> Blas {
        let mut tri_offsets = Vec::with_capacity(desc.meshes.len() + 1);
        let mut tris: Vec<[Vec3; 3]> = Vec::with_capacity(desc.triangles());
        let mut bounds = Bounds::EMPTY;
        tri_offsets.push(0);
        for m in &desc.meshes {
            for t in 0..m.mesh.len() as u32 {
                let c = m.mesh.corners(t);
                for p in c {
                    bounds.include(p);
                }
                tris.push(c);
            }
            tri_offsets.push(tris.len() as u32);
        }
        let mut abounds = Vec::with_capacity(desc.quadrics.len() + desc.patches.len());
        for q in &desc.quadrics {
            abounds.push(q.shape.bounds());
        }
        for p in &desc.patches {
            abounds.push(p.shape.bounds());
        }
        for b in &abounds {
            bounds = bounds.union(b);
        }
        let has_alpha = desc.meshes.iter().any(|m| m.attrs.alpha.is_some())
            || desc.quadrics.iter().any(|m| m.attrs.alpha.is_some())
            || desc.patches.iter().any(|m| m.attrs.alpha.is_some());
        Blas {
            tris: TriBvh::build(&tris),
            meshes: desc.meshes,
            tri_offsets,
            quadrics: desc.quadrics,
            patches: desc.patches,
            analytic: AnalyticSet::new(abounds),
            has_alpha,
            bounds,
        }
    }

    /// The triangle BVH (for benchmarks and statistics).
    pub fn tri_bvh(&self) -> &TriBvh {
        &self.tris
    }

    #[inline]
    fn locate(&self, prim: u32) -> (u32, u32) {
        let m = self.tri_offsets.partition_point(|&o| o <= prim) - 1;
        (m as u32, prim - self.tri_offsets[m])
    }

    fn tri_alpha_keeps(&self, prim: u32, b1: f32, b2: f32, o: Vec3, d: Vec3) -> bool {
        let (m, t) = self.locate(prim);
        let mp = &self.meshes[m as usize];
        match &mp.attrs.alpha {
            None => true,
            Some(a) => {
                let g = mp.mesh.interaction(t, b1, b2);
                alpha_keeps(a, g.p, g.uv, o, d)
            }
        }
    }

    fn analytic_test(&self, i: usize, o: Vec3, d: Vec3, tmax: f32) -> Option<(f32, PrimHit)> {
        let nq = self.quadrics.len();
        if i < nq {
            let q = &self.quadrics[i];
            let (t, p) = q.shape.intersect(o, d, tmax)?;
            if let Some(a) = &q.attrs.alpha {
                let g = q.shape.interaction(p);
                if !alpha_keeps(a, g.p, g.uv, o, d) {
                    return None;
                }
            }
            Some((t, PrimHit::Quadric { idx: i as u32, p }))
        } else {
            let pp = &self.patches[i - nq];
            let (t, u, v) = pp.shape.intersect(o, d, tmax)?;
            if let Some(a) = &pp.attrs.alpha {
                let g = pp.shape.interaction(u, v);
                if !alpha_keeps(a, g.p, g.uv, o, d) {
                    return None;
                }
            }
            Some((
                t,
                PrimHit::Patch {
                    idx: (i - nq) as u32,
                    u,
                    v,
                },
            ))
        }
    }

    /// Closest hit in (0, tmax), in this BLAS's space.
    pub fn intersect(&self, o: Vec3, d: Vec3, tmax: f32) -> Option<(f32, PrimHit)> {
        let ray = TriRay {
            origin: o,
            dir: d,
            tmin: 0.0,
            tmax,
        };
        let th = if self.has_alpha {
            self.tris
                .intersect_filtered(&ray, &mut |p, u, v| self.tri_alpha_keeps(p, u, v, o, d))
        } else {
            self.tris.intersect(&ray)
        };
        let mut best = th.map(|h| {
            let (mesh, tri) = self.locate(h.prim);
            (
                h.t,
                PrimHit::Tri {
                    mesh,
                    tri,
                    b1: h.u,
                    b2: h.v,
                },
            )
        });
        if !self.analytic.bounds.is_empty() {
            let tmax2 = best.map(|b| b.0).unwrap_or(tmax);
            let mut found: Option<(f32, PrimHit)> = None;
            self.analytic.visit(o, d, tmax2, false, &mut |i, tm| {
                let r = self.analytic_test(i, o, d, tm)?;
                if found.is_none_or(|f| r.0 < f.0) {
                    found = Some(r);
                }
                Some(r.0)
            });
            if let Some(f) = found {
                best = Some(f);
            }
        }
        best
    }

    /// Whether anything blocks (0, tmax).
    pub fn occluded(&self, o: Vec3, d: Vec3, tmax: f32) -> bool {
        let ray = TriRay {
            origin: o,
            dir: d,
            tmin: 0.0,
            tmax,
        };
        let hit = if self.has_alpha {
            self.tris
                .occluded_filtered(&ray, &mut |p, u, v| self.tri_alpha_keeps(p, u, v, o, d))
        } else {
            self.tris.occluded(&ray)
        };
        if hit {
            return true;
        }
        !self.analytic.bounds.is_empty()
            && self
                .analytic
                .visit(o, d, tmax, true, &mut |i, tm| {
                    self.analytic_test(i, o, d, tm).map(|r| r.0)
                })
                .is_some()
    }

    /// Surface geometry and attributes at a hit (in this BLAS's space).
    pub fn surface(&self, prim: &PrimHit) -> (SurfaceGeom, &PrimAttrs, Option<u32>) {
        match *prim {
            PrimHit::Tri { mesh, tri, b1, b2 } => {
                let m = &self.meshes[mesh as usize];
                (
                    m.mesh.interaction(tri, b1, b2),
                    &m.attrs,
                    m.attrs.light.map(|l| l + tri),
                )
            }
            PrimHit::Quadric { idx, p } => {
                let q = &self.quadrics[idx as usize];
                (q.shape.interaction(p), &q.attrs, q.attrs.light)
            }
            PrimHit::Patch { idx, u, v } => {
                let q = &self.patches[idx as usize];
                (q.shape.interaction(u, v), &q.attrs, q.attrs.light)
            }
        }
    }
}

/// A placed BLAS.
#[derive(Clone, Debug)]
pub struct Instance {
    /// Which BLAS.
    pub blas: u32,
    /// Instance to world.
    pub world_from_object: Mat4,
    object_from_world: Mat4,
    normal_m: Mat3,
    identity: bool,
    bounds: Bounds,
}

/// All the scene's geometry.
pub struct World {
    /// Bottom-level BVHs.
    pub blases: Vec<Blas>,
    /// Instances of them (the non-instanced geometry is an identity instance).
    pub instances: Vec<Instance>,
    tlas: AnalyticSet,
    /// World bounds.
    pub bounds: Bounds,
}

/// A surface point found by a ray, with what shading needs.
#[derive(Clone, Copy, Debug)]
pub struct SurfaceHit<'a> {
    /// World-space geometry.
    pub geom: SurfaceGeom,
    /// Attributes of the primitive.
    pub attrs: &'a PrimAttrs,
    /// Light index of this very primitive, if emissive.
    pub light: Option<u32>,
}

impl World {
    /// Build BLASes (in parallel) and place them.
    pub fn build(blases: Vec<BlasDesc>, instances: Vec<(u32, Mat4)>) -> World {
        let blases: Vec<Blas> = blases.into_par_iter().map(Blas::build).collect();
        let instances: Vec<Instance> = instances
            .into_iter()
            .filter(|(b, _)| !blases[*b as usize].bounds.is_empty())
            .map(|(b, m)| Instance {
                blas: b,
                world_from_object: m,
                object_from_world: m.inverse(),
                normal_m: normal_matrix(&m),
                identity: m == Mat4::IDENTITY,
                bounds: blases[b as usize].bounds.transformed(&m),
            })
            .collect();
        let mut bounds = Bounds::EMPTY;
        for i in &instances {
            bounds = bounds.union(&i.bounds);
        }
        let tlas = AnalyticSet::new(instances.iter().map(|i| i.bounds).collect());
        World {
            blases,
            instances,
            tlas,
            bounds,
        }
    }

    #[inline]
    fn to_object(&self, inst: &Instance, o: Vec3, d: Vec3) -> (Vec3, Vec3) {
        if inst.identity {
            (o, d)
        } else {
            (
                inst.object_from_world.transform_point3(o),
                inst.object_from_world.transform_vector3(d),
            )
        }
    }

    /// Closest hit of o + t·d in (0, tmax).
    pub fn intersect(&self, o: Vec3, d: Vec3, tmax: f32) -> Option<Hit> {
        if self.instances.len() == 1 {
            let inst = &self.instances[0];
            let (oo, od) = self.to_object(inst, o, d);
            return self.blases[inst.blas as usize]
                .intersect(oo, od, tmax)
                .map(|(t, prim)| Hit { t, inst: 0, prim });
        }
        let mut best: Option<Hit> = None;
        self.tlas.visit(o, d, tmax, false, &mut |i, tm| {
            let inst = &self.instances[i];
            let (oo, od) = self.to_object(inst, o, d);
            let (t, prim) = self.blases[inst.blas as usize].intersect(oo, od, tm)?;
            best = Some(Hit {
                t,
                inst: i as u32,
                prim,
            });
            Some(t)
        });
        best
    }

    /// Whether anything blocks o + t·d for t in (0, tmax).
    pub fn occluded(&self, o: Vec3, d: Vec3, tmax: f32) -> bool {
        if self.instances.len() == 1 {
            let inst = &self.instances[0];
            let (oo, od) = self.to_object(inst, o, d);
            return self.blases[inst.blas as usize].occluded(oo, od, tmax);
        }
        self.tlas
            .visit(o, d, tmax, true, &mut |i, tm| {
                let inst = &self.instances[i];
                let (oo, od) = self.to_object(inst, o, d);
                if self.blases[inst.blas as usize].occluded(oo, od, tm) {
                    Some(0.0)
                } else {
                    None
                }
            })
            .is_some()
    }

    /// World-space surface at a hit.
    pub fn surface(&self, hit: &Hit) -> SurfaceHit<'_> {
        let inst = &self.instances[hit.inst as usize];
        let (g, attrs, light) = self.blases[inst.blas as usize].surface(&hit.prim);
        let geom = if inst.identity {
            g
        } else {
            g.transformed(&inst.world_from_object, &inst.normal_m)
        };
        SurfaceHit { geom, attrs, light }
    }

    /// Total triangle count (instanced triangles counted once).
    pub fn unique_triangles(&self) -> usize {
        self.blases
            .iter()
            .map(|b| b.tri_offsets.last().copied().unwrap_or(0) as usize)
            .sum()
    }
}
