//! Bottom-level BVHs: triangles (in our own traversal of obvhs's compressed wide BVH)
//! plus analytic shapes, with the primitive attributes shading needs.

use super::analytic::AnalyticSet;
use super::{BlasDesc, Bound, MeshPrim, PrimAttrs, PrimHit, ShapePrim};
use crate::accel::{BvhNode, PartedBvh, Ray as TriRay, TriBlock, TriBvh};
use crate::geometry::bilinear::BilinearPatch;
use crate::geometry::quadric::Quadric;
use crate::geometry::{Bounds, SurfaceGeom};
use crate::math::hash::{hash_floats, hash_to_unit};
use crate::texture::{FloatTex, TexCtx};
use glam::{Vec2, Vec3};
use std::borrow::Cow;

/// Where each triangle of the BVH (its input index, the "prim") is stored.
#[derive(Clone, Debug)]
pub enum PrimMap {
    /// Mesh `i` holds prims `offsets[i]..offsets[i + 1]` in order: a BLAS built from whole
    /// meshes.
    Ranges(Vec<u32>),
    /// Sorted `(prim, mesh, local triangle)`: a BLAS assembled from treelets, whose mesh
    /// fragments hold arbitrary subsets of the triangles.
    Table(Vec<(u32, u32, u32)>),
    /// The sorted table with a bucket index: prims `base + (b << shift)` onward start at
    /// `table[starts[b]]`, so a lookup reads one index entry and searches a few
    /// neighbouring entries (one or two cache lines) where a binary search over a
    /// scattered table would miss the cache at every step. At most one index entry per
    /// four prims: 13 bytes a prim in all.
    Indexed {
        /// Smallest prim.
        base: u32,
        /// log2 of the prims a bucket spans.
        shift: u32,
        /// Per bucket, its first entry in `table` (one more at the end).
        starts: Vec<u32>,
        /// Sorted `(prim, mesh, local triangle)`.
        table: Vec<(u32, u32, u32)>,
    },
    /// `map[prim - base]` is (mesh, local triangle), `u32::MAX` mesh if absent: the
    /// table's fast form when its prims span a compact range.
    Dense {
        /// Smallest prim.
        base: u32,
        /// Entries from `base` on.
        map: Vec<(u32, u32)>,
    },
}

impl PrimMap {
    /// The (mesh, local triangle) of a prim, if it is stored here.
    #[inline]
    pub fn locate(&self, prim: u32) -> Option<(u32, u32)> {
        match self {
            PrimMap::Ranges(o) => {
                let m = o.partition_point(|&x| x <= prim).checked_sub(1)?;
                if m + 1 >= o.len() {
                    return None;
                }
                Some((m as u32, prim - o[m]))
            }
            PrimMap::Table(t) => {
                let i = t.binary_search_by_key(&prim, |e| e.0).ok()?;
                Some((t[i].1, t[i].2))
            }
            PrimMap::Indexed {
                base,
                shift,
                starts,
                table,
            } => {
                let b = (prim.checked_sub(*base)? >> shift) as usize;
                let (lo, hi) = (*starts.get(b)? as usize, *starts.get(b + 1)? as usize);
                let run = table.get(lo..hi)?;
                let i = run.binary_search_by_key(&prim, |e| e.0).ok()?;
                Some((run[i].1, run[i].2))
            }
            PrimMap::Dense { base, map } => {
                let &(m, t) = map.get(prim.checked_sub(*base)? as usize)?;
                (m != u32::MAX).then_some((m, t))
            }
        }
    }

    /// A map for sorted `(prim, mesh, local triangle)` entries: dense when the prims span
    /// at most 1.5 times their number, else indexed; either way at most 13 bytes a prim
    /// and 8 more ([`PrimMap::memory_bytes`]), what a worker's memory budget counts on.
    pub fn from_table(t: Vec<(u32, u32, u32)>) -> PrimMap {
        let (Some(first), Some(last)) = (t.first(), t.last()) else {
            return PrimMap::Table(t);
        };
        let (base, span) = (first.0, u64::from(last.0 - first.0) + 1);
        if 2 * span <= 3 * t.len() as u64 {
            let mut map = vec![(u32::MAX, 0); span as usize];
            for &(p, m, l) in &t {
                map[(p - base) as usize] = (m, l);
            }
            return PrimMap::Dense { base, map };
        }
        // Buckets of 2^shift prims, fewer than one per four entries.
        let buckets_max = (t.len() as u64 / 4).saturating_sub(1).max(1);
        let mut shift = 0;
        while (span >> shift) + 1 > buckets_max {
            shift += 1;
        }
        let buckets = ((span - 1) >> shift) as usize + 1;
        let mut starts = Vec::with_capacity(buckets + 1);
        let mut i = 0usize;
        for b in 0..buckets as u64 {
            let lo = u64::from(base) + (b << shift);
            while i < t.len() && u64::from(t[i].0) < lo {
                i += 1;
            }
            starts.push(i as u32);
        }
        starts.push(t.len() as u32);
        PrimMap::Indexed {
            base,
            shift,
            starts,
            table: t,
        }
    }

    /// Bytes its tables hold (what a worker counts against its memory budget).
    pub fn memory_bytes(&self) -> usize {
        match self {
            PrimMap::Ranges(o) => std::mem::size_of_val(&o[..]),
            PrimMap::Table(t) => std::mem::size_of_val(&t[..]),
            PrimMap::Indexed { starts, table, .. } => {
                std::mem::size_of_val(&starts[..]) + std::mem::size_of_val(&table[..])
            }
            PrimMap::Dense { map, .. } => std::mem::size_of_val(&map[..]),
        }
    }
}

/// A BLAS's triangle BVH: built in memory (from a scene file), or held as the parts of
/// the prepared scene's treelets that store it, traversed in place.
#[derive(Clone, Debug)]
pub enum BlasBvh {
    /// One array of nodes and blocks.
    Built(TriBvh),
    /// Ranges of loaded treelet blobs.
    Parted(PartedBvh),
}

impl BlasBvh {
    /// Bytes of nodes and blocks it owns (ranges of loaded blobs are counted with them).
    pub fn memory_bytes(&self) -> usize {
        match self {
            BlasBvh::Built(t) => t.memory_bytes(),
            BlasBvh::Parted(t) => t.memory_bytes(),
        }
    }

    /// Number of BVH nodes.
    pub fn node_count(&self) -> usize {
        match self {
            BlasBvh::Built(t) => t.node_count(),
            BlasBvh::Parted(t) => t.node_count(),
        }
    }

    /// Use the portable traversal kernel (tests compare it with the SIMD one).
    pub fn set_force_scalar(&mut self, scalar: bool) {
        match self {
            BlasBvh::Built(t) => t.set_force_scalar(scalar),
            BlasBvh::Parted(t) => t.set_force_scalar(scalar),
        }
    }

    /// The node and block arrays as one (borrowed unless the BVH is in several parts).
    pub fn arrays(&self) -> (Cow<'_, [BvhNode]>, Cow<'_, [TriBlock]>) {
        match self {
            BlasBvh::Built(t) => {
                let p = t.parts();
                (Cow::Borrowed(p.nodes), Cow::Borrowed(p.blocks))
            }
            BlasBvh::Parted(t) => t.arrays(),
        }
    }

    /// Number of triangle blocks.
    pub fn block_count(&self) -> usize {
        match self {
            BlasBvh::Built(t) => t.block_count(),
            BlasBvh::Parted(t) => t.block_count(),
        }
    }

    /// Largest absolute vertex coordinate (the traversal's error bound).
    pub fn abs_max(&self) -> f32 {
        match self {
            BlasBvh::Built(t) => t.abs_max(),
            BlasBvh::Parted(t) => t.abs_max(),
        }
    }

    /// Stack entries a traversal may need.
    pub fn stack_need(&self) -> usize {
        match self {
            BlasBvh::Built(t) => t.stack_need(),
            BlasBvh::Parted(t) => t.stack_need(),
        }
    }
}

/// A bottom-level BVH.
pub struct Blas {
    /// What it is: "world", "world-alpha" or the instanced object's name.
    pub name: String,
    /// Meshes (or, for a BLAS loaded from treelets, mesh fragments).
    pub meshes: Vec<MeshPrim>,
    prim_map: PrimMap,
    tris: BlasBvh,
    /// Quadrics.
    pub quadrics: Vec<ShapePrim<Quadric>>,
    /// Patches.
    pub patches: Vec<ShapePrim<BilinearPatch>>,
    analytic: AnalyticSet,
    has_alpha: bool,
    /// Bounds of everything in it.
    pub bounds: Bounds,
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
            name: desc.name,
            tris: BlasBvh::Built(TriBvh::build(&tris)),
            meshes: desc.meshes,
            prim_map: PrimMap::Ranges(tri_offsets),
            quadrics: desc.quadrics,
            patches: desc.patches,
            analytic: AnalyticSet::new(abounds),
            has_alpha,
            bounds,
        }
    }

    /// Assemble a BLAS from stored parts: its BVH, the mesh fragments holding its
    /// triangles with the map from prims to them, its analytic shapes and its bounds.
    #[allow(clippy::too_many_arguments)]
    pub fn from_parts(
        name: String,
        tris: BlasBvh,
        meshes: Vec<MeshPrim>,
        prim_map: PrimMap,
        quadrics: Vec<ShapePrim<Quadric>>,
        patches: Vec<ShapePrim<BilinearPatch>>,
        bounds: Bounds,
    ) -> Blas {
        let mut abounds = Vec::with_capacity(quadrics.len() + patches.len());
        abounds.extend(quadrics.iter().map(|q| q.shape.bounds()));
        abounds.extend(patches.iter().map(|p| p.shape.bounds()));
        let has_alpha = meshes.iter().any(|m| m.attrs.alpha.is_some())
            || quadrics.iter().any(|m| m.attrs.alpha.is_some())
            || patches.iter().any(|m| m.attrs.alpha.is_some());
        Blas {
            name,
            tris,
            meshes,
            prim_map,
            quadrics,
            patches,
            analytic: AnalyticSet::new(abounds),
            has_alpha,
            bounds,
        }
    }

    /// Where each prim is stored.
    pub fn prim_map(&self) -> &PrimMap {
        &self.prim_map
    }

    /// Number of triangles stored.
    pub fn triangles(&self) -> usize {
        self.meshes.iter().map(|m| m.mesh.len()).sum()
    }

    /// The triangle BVH (for benchmarks and statistics).
    pub fn bvh(&self) -> &BlasBvh {
        &self.tris
    }

    /// The triangle BVH as built in memory (`None` for one held in loaded treelets).
    pub fn tri_bvh(&self) -> Option<&TriBvh> {
        match &self.tris {
            BlasBvh::Built(t) => Some(t),
            BlasBvh::Parted(_) => None,
        }
    }

    /// The (mesh, local triangle) of a prim. Every prim the BVH returns is stored, by
    /// construction of both kinds of map.
    #[inline]
    fn locate(&self, prim: u32) -> (u32, u32) {
        self.prim_map.locate(prim).unwrap_or((0, 0))
    }

    /// Whether the alpha mask (if any) keeps the candidate hit on triangle `prim`.
    pub fn tri_alpha_keeps(&self, prim: u32, b1: f32, b2: f32, o: Vec3, d: Vec3) -> bool {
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
    pub fn intersect(&self, o: Vec3, d: Vec3, bound: Bound) -> Option<(f32, PrimHit)> {
        let ray = TriRay {
            origin: o,
            dir: d,
            tmin: 0.0,
            tmax: bound.limit(),
        };
        let tb = bound.tri_best();
        let th = if self.has_alpha {
            let accept = &mut |p, u, v| self.tri_alpha_keeps(p, u, v, o, d);
            match &self.tris {
                BlasBvh::Built(t) => t.intersect_beating_filtered(&ray, tb, accept),
                BlasBvh::Parted(t) => t.intersect_beating_filtered(&ray, tb, accept),
            }
        } else {
            match &self.tris {
                BlasBvh::Built(t) => t.intersect_beating(&ray, tb),
                BlasBvh::Parted(t) => t.intersect_beating(&ray, tb),
            }
        };
        let best = th.map(|h| {
            (
                h.t,
                PrimHit::Tri {
                    prim: h.prim,
                    b1: h.u,
                    b2: h.v,
                },
            )
        });
        let bound = match &best {
            Some((t, p)) => Bound {
                t: *t,
                key: Some(p.key()),
            },
            None => bound,
        };
        self.intersect_analytic(o, d, bound).or(best)
    }

    /// Whether the BLAS has triangles with alpha masks (their hits need a filter).
    pub fn has_alpha(&self) -> bool {
        self.has_alpha
    }

    /// Closest analytic-shape hit that beats `bound`.
    pub fn intersect_analytic(&self, o: Vec3, d: Vec3, bound: Bound) -> Option<(f32, PrimHit)> {
        let mut bound = bound;
        let mut best = None;
        if !self.analytic.bounds.is_empty() {
            self.analytic
                .visit(o, d, bound.limit(), false, &mut |i, _| {
                    let r = self.analytic_test(i, o, d, bound.limit())?;
                    if !bound.beaten_by(r.0, r.1.key()) {
                        return None;
                    }
                    bound = Bound {
                        t: r.0,
                        key: Some(r.1.key()),
                    };
                    best = Some(r);
                    Some(r.0.next_up())
                });
        }
        best
    }

    /// Whether an analytic shape blocks (0, tmax).
    pub fn occluded_analytic(&self, o: Vec3, d: Vec3, tmax: f32) -> bool {
        !self.analytic.bounds.is_empty()
            && self
                .analytic
                .visit(o, d, tmax, true, &mut |i, tm| {
                    self.analytic_test(i, o, d, tm).map(|r| r.0)
                })
                .is_some()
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
            let accept = &mut |p, u, v| self.tri_alpha_keeps(p, u, v, o, d);
            match &self.tris {
                BlasBvh::Built(t) => t.occluded_filtered(&ray, accept),
                BlasBvh::Parted(t) => t.occluded_filtered(&ray, accept),
            }
        } else {
            match &self.tris {
                BlasBvh::Built(t) => t.occluded(&ray),
                BlasBvh::Parted(t) => t.occluded(&ray),
            }
        };
        hit || self.occluded_analytic(o, d, tmax)
    }

    /// Surface geometry and attributes of triangle `tri` of mesh `mesh` at (`b1`, `b2`),
    /// for callers that have located the prim already (a worker shading a ray record).
    pub fn triangle_surface(
        &self,
        mesh: u32,
        tri: u32,
        b1: f32,
        b2: f32,
    ) -> (SurfaceGeom, &PrimAttrs, Option<u32>) {
        let m = &self.meshes[mesh as usize];
        (
            m.mesh.interaction(tri, b1, b2),
            &m.attrs,
            m.attrs.light.map(|l| l + m.source_tri(tri)),
        )
    }

    /// Surface geometry and attributes at a hit (in this BLAS's space).
    pub fn surface(&self, prim: &PrimHit) -> (SurfaceGeom, &PrimAttrs, Option<u32>) {
        match *prim {
            PrimHit::Tri { prim, b1, b2 } => {
                let (mesh, tri) = self.locate(prim);
                self.triangle_surface(mesh, tri, b1, b2)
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

#[cfg(test)]
mod tests {
    use super::PrimMap;

    #[test]
    fn prim_maps_agree_whatever_their_form() {
        // Compact (dense) and scattered (indexed) prim sets, with misses around them.
        for (step, n) in [(1u32, 1000u32), (3, 1000), (97, 5000), (1 << 20, 40)] {
            let table: Vec<(u32, u32, u32)> = (0..n).map(|i| (7 + i * step, i % 5, i)).collect();
            let map = PrimMap::from_table(table.clone());
            let reference = PrimMap::Table(table.clone());
            for p in (0..n * step + 20)
                .step_by(step.max(1) as usize / 2 + 1)
                .chain(table.iter().map(|e| e.0))
            {
                assert_eq!(map.locate(p), reference.locate(p), "prim {p}, step {step}");
            }
            assert_eq!(map.locate(u32::MAX - 1), None);
            // What a worker's budget counts on: at most 13 bytes a prim.
            assert!(
                map.memory_bytes() <= 13 * n as usize + 8,
                "{} bytes for {n} prims, step {step}",
                map.memory_bytes()
            );
        }
    }
}
