//! The scene's geometry as a two-level BVH: bottom-level BVHs (triangles in our own
//! traversal of obvhs's compressed wide BVH, plus analytic shapes) placed by instances,
//! and the ray queries the integrator makes (closest hit, occlusion, alpha cut-outs).

pub(crate) mod analytic;
mod blas;
pub mod split;

pub use blas::{Blas, BlasBvh, PrimMap};

use crate::geometry::bilinear::BilinearPatch;
use crate::geometry::mesh::TriangleMesh;
use crate::geometry::quadric::Quadric;
use crate::geometry::{Bounds, SurfaceGeom, normal_matrix};
use crate::shared::Shared;
use crate::texture::FloatTex;
use analytic::AnalyticSet;
use glam::{Mat3, Mat4, Vec3};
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

/// A mesh (or a fragment of one) with its attributes.
#[derive(Clone, Debug)]
pub struct MeshPrim {
    /// Geometry.
    pub mesh: TriangleMesh,
    /// Attributes.
    pub attrs: PrimAttrs,
    /// For a fragment: each local triangle's index in the mesh it came from (emissive
    /// triangles find their light by it). `None`: the whole mesh.
    pub source_tris: Option<Shared<u32>>,
}

impl MeshPrim {
    /// A whole mesh.
    pub fn new(mesh: TriangleMesh, attrs: PrimAttrs) -> MeshPrim {
        MeshPrim {
            mesh,
            attrs,
            source_tris: None,
        }
    }

    /// The index in the original mesh of local triangle `tri`.
    #[inline]
    pub fn source_tri(&self, tri: u32) -> u32 {
        match &self.source_tris {
            None => tri,
            Some(s) => s[tri as usize],
        }
    }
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
    /// What it is: "world", "world-alpha" or the instanced object's name.
    pub name: String,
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
    /// A triangle, with barycentrics of its second and third vertex. Its mesh and
    /// triangle in the mesh are found from `prim` when the surface is built
    /// ([`blas::Blas::surface`]), so the same value travels in ray records between
    /// workers.
    Tri {
        /// The triangle's id in the BLAS's BVH (breaks ties between equal distances).
        prim: u32,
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

impl PrimHit {
    /// Order among hits at the same distance in one BLAS: triangles (by prim) before
    /// quadrics before patches (by index). With the instance index in front, this makes
    /// the closest hit independent of the order anything is visited in.
    pub fn key(&self) -> (u8, u32) {
        match *self {
            PrimHit::Tri { prim, .. } => (0, prim),
            PrimHit::Quadric { idx, .. } => (1, idx),
            PrimHit::Patch { idx, .. } => (2, idx),
        }
    }
}

/// The hit a candidate must beat: closer, or as close with a smaller key.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bound {
    /// Distance of the best hit, or the exclusive end of the ray.
    pub t: f32,
    /// Key of the best hit; candidates at equal distance win with a smaller key. `None`:
    /// there is no hit yet and `t` is exclusive.
    pub key: Option<(u8, u32)>,
}

impl Bound {
    /// No hit yet; hits must lie before `tmax`.
    pub fn open(tmax: f32) -> Bound {
        Bound { t: tmax, key: None }
    }

    /// The bound, for candidates of instance `inst`, set by `best` (a hit in instance
    /// `best_inst`): ties go to the smaller instance, then to the smaller key.
    pub fn for_instance(best: Option<(f32, u32, (u8, u32))>, inst: u32, tmax: f32) -> Bound {
        match best {
            None => Bound::open(tmax),
            Some((t, bi, key)) => Bound {
                t,
                key: Some(match bi.cmp(&inst) {
                    std::cmp::Ordering::Less => (0, 0),
                    std::cmp::Ordering::Greater => (u8::MAX, u32::MAX),
                    std::cmp::Ordering::Equal => key,
                }),
            },
        }
    }

    /// Whether a candidate at `t` with `key` beats this bound.
    #[inline]
    pub fn beaten_by(&self, t: f32, key: (u8, u32)) -> bool {
        t < self.t || self.key.is_some_and(|k| t == self.t && key < k)
    }

    /// The same bound in the triangle kernel's terms.
    pub fn tri_best(&self) -> crate::accel::Best {
        match self.key {
            None => crate::accel::Best {
                t: self.t.next_down(),
                prim: u32::MAX,
            },
            Some((0, p)) => crate::accel::Best { t: self.t, prim: p },
            Some((_, _)) => crate::accel::Best {
                t: self.t,
                prim: u32::MAX,
            },
        }
    }

    /// An exclusive distance limit that keeps every candidate that could beat the bound.
    pub fn limit(&self) -> f32 {
        if self.key.is_some() {
            self.t.next_up()
        } else {
            self.t
        }
    }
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

impl Instance {
    /// Place BLAS `blas` (whose bounds are `blas_bounds`) with `world_from_object`.
    pub fn new(blas: u32, world_from_object: Mat4, blas_bounds: &Bounds) -> Instance {
        Instance {
            blas,
            world_from_object,
            object_from_world: world_from_object.inverse(),
            normal_m: normal_matrix(&world_from_object),
            identity: world_from_object == Mat4::IDENTITY,
            bounds: blas_bounds.transformed(&world_from_object),
        }
    }

    /// A world-space ray in the instance's object space (the parameter `t` is unchanged).
    #[inline]
    pub fn to_object(&self, o: Vec3, d: Vec3) -> (Vec3, Vec3) {
        if self.identity {
            (o, d)
        } else {
            (
                self.object_from_world.transform_point3(o),
                self.object_from_world.transform_vector3(d),
            )
        }
    }

    /// An object-space surface in world space.
    pub fn to_world(&self, g: SurfaceGeom) -> SurfaceGeom {
        if self.identity {
            g
        } else {
            g.transformed(&self.world_from_object, &self.normal_m)
        }
    }

    /// World-space bounds.
    pub fn bounds(&self) -> &Bounds {
        &self.bounds
    }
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
    ///
    /// BLASes of more than a quarter of [`split::MAX_BLAS_TRIANGLES`] are built one at a
    /// time, after the others (which build in parallel), so that the peaks of no two
    /// large builds add up.
    pub fn build(blases: Vec<BlasDesc>, instances: Vec<(u32, Mat4)>) -> World {
        let large = |b: &BlasDesc| b.triangles() > split::MAX_BLAS_TRIANGLES / 4;
        let (big, small): (Vec<_>, Vec<_>) =
            blases.into_iter().enumerate().partition(|(_, b)| large(b));
        let mut built: Vec<(usize, Blas)> = small
            .into_par_iter()
            .map(|(i, b)| (i, Blas::build(b)))
            .collect();
        for (i, b) in big {
            built.push((i, Blas::build(b)));
        }
        built.sort_by_key(|(i, _)| *i);
        World::from_blases(built.into_iter().map(|(_, b)| b).collect(), instances)
    }

    /// Place built BLASes. Instances of empty BLASes are dropped.
    pub fn from_blases(blases: Vec<Blas>, instances: Vec<(u32, Mat4)>) -> World {
        let instances: Vec<Instance> = instances
            .into_iter()
            .filter(|(b, _)| !blases[*b as usize].bounds.is_empty())
            .map(|(b, m)| Instance::new(b, m, &blases[b as usize].bounds))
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

    /// Closest hit of o + t·d in (0, tmax). Equal distances resolve by instance, then
    /// by [`PrimHit::key`], so the result does not depend on traversal order.
    pub fn intersect(&self, o: Vec3, d: Vec3, tmax: f32) -> Option<Hit> {
        if self.instances.len() == 1 {
            let inst = &self.instances[0];
            let (oo, od) = inst.to_object(o, d);
            return self.blases[inst.blas as usize]
                .intersect(oo, od, Bound::open(tmax))
                .map(|(t, prim)| Hit { t, inst: 0, prim });
        }
        let mut best: Option<Hit> = None;
        self.tlas.visit(o, d, tmax, false, &mut |i, _| {
            let inst = &self.instances[i];
            let (oo, od) = inst.to_object(o, d);
            let bound =
                Bound::for_instance(best.map(|h| (h.t, h.inst, h.prim.key())), i as u32, tmax);
            let (t, prim) = self.blases[inst.blas as usize].intersect(oo, od, bound)?;
            best = Some(Hit {
                t,
                inst: i as u32,
                prim,
            });
            Some(t.next_up())
        });
        best
    }

    /// Whether anything blocks o + t·d for t in (0, tmax).
    pub fn occluded(&self, o: Vec3, d: Vec3, tmax: f32) -> bool {
        if self.instances.len() == 1 {
            let inst = &self.instances[0];
            let (oo, od) = inst.to_object(o, d);
            return self.blases[inst.blas as usize].occluded(oo, od, tmax);
        }
        self.tlas
            .visit(o, d, tmax, true, &mut |i, tm| {
                let inst = &self.instances[i];
                let (oo, od) = inst.to_object(o, d);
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
        let geom = inst.to_world(g);
        SurfaceHit { geom, attrs, light }
    }

    /// Total triangle count (instanced triangles counted once).
    pub fn unique_triangles(&self) -> usize {
        self.blases.iter().map(|b| b.triangles()).sum()
    }
}
