//! Ray–triangle acceleration structure: the hot path of the path tracer.
//!
//! Build: `obvhs` builds an 8-wide compressed BVH (CwBvh, 80-byte nodes with 8-bit
//! quantised child boxes); we copy its nodes ([`BvhNode`], same layout) and re-pack each
//! node's leaf triangles into 64-byte aligned SoA blocks of 8 ([`TriBlock`], 320 bytes)
//! starting at `BvhNode::tri_block_base`, so one SIMD test covers the triangles of all
//! leaves of a node that the ray hit. Both arrays are flat `Pod` (see
//! [`TriBvh::parts`], [`TriBvh::from_parts`]); large arrays are placed on transparent huge
//! pages on Linux (traversal of big scenes is otherwise TLB-bound).
//!
//! Traversal is our own: an AVX2+FMA(+BMI/POPCNT) kernel selected at run time (8-wide
//! box test with the near/far planes chosen by ray octant, children compacted with
//! lookup tables, nearest-first order via a sorting network, 8-wide Möller–Trumbore,
//! prefetch of children and triangle blocks), and a portable scalar kernel doing the
//! same arithmetic (FMA via `mul_add`) in the same order.
//!
//! Determinism: both kernels compute bit-identical box distances and triangle results
//! and share the traversal loop, so every query returns exactly the same answer on any
//! CPU and thread. Box tests are padded by 64 ulp of the coordinate scale (covering the
//! rounding of the slab distances, the box quantisation and of the triangle test), and
//! equal `t` resolves to the smaller input index, so the closest hit does not depend on
//! traversal order; tests find no difference from brute force.
//!
//! Triangle test: Möller–Trumbore in f32 with edges `v0 - v1`, `v2 - v0`, barycentric
//! signs tested before the division (edges inclusive), one division for `t`. It is not
//! watertight: a ray through a shared edge can, rarely, miss both triangles.

mod traverse;
#[cfg(target_arch = "x86_64")]
mod traverse_avx2;
mod traverse_scalar;
mod tri_bvh;

#[cfg(test)]
mod tests;

pub use tri_bvh::{BLOCK_LANES, BuildQuality, BvhNode, EMPTY_PRIM, TriBlock};

use crate::shared::Shared;
use glam::Vec3;
use std::borrow::Cow;
use traverse::{Filtered, Plain, Query, RawHit, tri_test, tri_uv};
use tri_bvh::Storage;

/// Errors when reassembling a BVH from stored parts (e.g. deserialised treelets).
#[derive(Debug, thiserror::Error)]
pub enum BvhError {
    /// The node/block arrays are inconsistent; the message names the node and slot.
    #[error("invalid BVH data: {0}")]
    Invalid(String),
    /// A byte buffer has the wrong length or alignment for the requested element type.
    #[error("BVH {what}: {len} bytes is not a whole number of {size}-byte elements")]
    BadBytes {
        /// Which array (`nodes` or `blocks`).
        what: &'static str,
        /// Length of the buffer.
        len: usize,
        /// Element size.
        size: usize,
    },
}

/// A ray segment to intersect; `t` is measured in units of `dir` (which need not be
/// normalised). Hits are only reported for `tmin < t < tmax`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ray {
    /// Start point.
    pub origin: Vec3,
    /// Direction (any non-zero length).
    pub dir: Vec3,
    /// Exclusive lower bound of the hit distance.
    pub tmin: f32,
    /// Exclusive upper bound of the hit distance (may be `f32::INFINITY`).
    pub tmax: f32,
}

/// The closest intersection found by a query.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TriHit {
    /// Hit distance in units of `Ray::dir`.
    pub t: f32,
    /// Index of the triangle in the slice given to [`TriBvh::build`].
    pub prim: u32,
    /// Barycentric weight of the triangle's second vertex.
    pub u: f32,
    /// Barycentric weight of the triangle's third vertex.
    pub v: f32,
}

/// Triangle BVH owning its nodes and triangle blocks (flat `Pod` arrays).
#[derive(Clone, Debug, Default)]
pub struct TriBvh {
    s: Storage,
    simd: bool,
}

/// Borrowed storage of a [`TriBvh`], for serialisation.
#[derive(Clone, Copy, Debug)]
pub struct TriBvhParts<'a> {
    /// Node array; node 0 is the root.
    pub nodes: &'a [BvhNode],
    /// Triangle blocks referenced by `BvhNode::tri_block_base`.
    pub blocks: &'a [TriBlock],
}

fn simd_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        traverse_avx2::available()
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

impl TriBvh {
    /// Build with the default quality ([`BuildQuality::Medium`]).
    ///
    /// Degenerate triangles (zero area, non-finite coordinates) are dropped; empty input
    /// gives a BVH that never hits. Triangles beyond index `u32::MAX - 1` are ignored.
    pub fn build(tris: &[[Vec3; 3]]) -> TriBvh {
        Self::build_with(tris, BuildQuality::default())
    }

    /// Build choosing the obvhs builder preset.
    pub fn build_with(tris: &[[Vec3; 3]], quality: BuildQuality) -> TriBvh {
        TriBvh {
            s: tri_bvh::build_storage(tris, quality),
            simd: simd_available(),
        }
    }

    /// Reassemble from stored arrays (as returned by [`TriBvh::parts`]), validating every
    /// index so that corrupt data gives an error instead of undefined behaviour.
    pub fn from_parts(nodes: Vec<BvhNode>, blocks: Vec<TriBlock>) -> Result<TriBvh, BvhError> {
        Ok(TriBvh {
            s: tri_bvh::finish_storage(nodes, blocks)?,
            simd: simd_available(),
        })
    }

    /// Reassemble from byte buffers as produced by [`TriBvh::node_bytes`] and
    /// [`TriBvh::block_bytes`] (copied, so any alignment of the input is accepted).
    pub fn from_bytes(nodes: &[u8], blocks: &[u8]) -> Result<TriBvh, BvhError> {
        fn cast<T: bytemuck::Pod>(what: &'static str, b: &[u8]) -> Result<Vec<T>, BvhError> {
            let size = std::mem::size_of::<T>();
            if !b.len().is_multiple_of(size) {
                return Err(BvhError::BadBytes {
                    what,
                    len: b.len(),
                    size,
                });
            }
            let mut v = vec![T::zeroed(); b.len() / size];
            bytemuck::cast_slice_mut::<T, u8>(&mut v).copy_from_slice(b);
            Ok(v)
        }
        Self::from_parts(cast("nodes", nodes)?, cast("blocks", blocks)?)
    }

    /// The node and block arrays.
    pub fn parts(&self) -> TriBvhParts<'_> {
        TriBvhParts {
            nodes: &self.s.nodes,
            blocks: &self.s.blocks,
        }
    }

    /// Node array as bytes (80 bytes per node, native endianness).
    pub fn node_bytes(&self) -> &[u8] {
        bytemuck::cast_slice(&self.s.nodes)
    }

    /// Triangle block array as bytes (320 bytes per block, native endianness).
    pub fn block_bytes(&self) -> &[u8] {
        bytemuck::cast_slice(&self.s.blocks)
    }

    /// Use (or stop using) the portable scalar kernel even where AVX2 is available;
    /// results are identical, this exists to test and benchmark the fallback.
    /// Requests for SIMD on CPUs without AVX2+FMA are ignored.
    pub fn set_force_scalar(&mut self, scalar: bool) {
        self.simd = !scalar && simd_available();
    }

    /// Whether queries run the AVX2 kernel.
    pub fn uses_simd(&self) -> bool {
        self.simd
    }

    /// Bounds of all stored triangles (`(0, 0)` when empty).
    pub fn bounds(&self) -> (Vec3, Vec3) {
        (self.s.bounds_min, self.s.bounds_max)
    }

    /// Number of BVH nodes.
    pub fn node_count(&self) -> usize {
        self.s.nodes.len()
    }

    /// Number of triangle blocks (8 lanes each, some possibly unused).
    pub fn block_count(&self) -> usize {
        self.s.blocks.len()
    }

    /// Heap memory used by nodes and triangle blocks.
    pub fn memory_bytes(&self) -> usize {
        self.s.nodes.capacity() * std::mem::size_of::<BvhNode>()
            + self.s.blocks.capacity() * std::mem::size_of::<TriBlock>()
    }

    #[inline]
    fn run<Q: Query>(&self, ray: &Ray, q: &mut Q) -> Option<RawHit> {
        if self.s.nodes.is_empty() {
            return None;
        }
        #[cfg(target_arch = "x86_64")]
        if self.simd {
            // SAFETY: `simd` is only set when the CPU features were detected; storage is
            // validated.
            return unsafe { traverse_avx2::run(&self.s, ray, q) };
        }
        // SAFETY: the scalar kernel needs no CPU features; storage is validated.
        unsafe { traverse::traverse::<traverse_scalar::Scalar, Q>(&self.s, ray, q) }
    }

    #[inline]
    fn finish(&self, h: RawHit, ray: &Ray) -> TriHit {
        let b = &self.s.blocks[h.block as usize];
        let (u, v) = tri_uv(&b.tri(h.lane as usize), ray.origin, ray.dir);
        TriHit {
            t: h.t,
            prim: b.prim[h.lane as usize],
            u,
            v,
        }
    }

    #[inline]
    fn run_from<Q: Query>(&self, ray: &Ray, q: &mut Q, best: Best) -> Option<RawHit> {
        if self.s.nodes.is_empty() {
            return None;
        }
        let start = traverse::Start {
            node: 0,
            best_t: best.t,
            best_prim: best.prim,
        };
        let g = traverse::Region::whole(&self.s);
        #[cfg(target_arch = "x86_64")]
        if self.simd {
            // SAFETY: as in `run`.
            return unsafe { traverse_avx2::run_region(g, ray, q, start, &mut traverse::NoRemote) };
        }
        // SAFETY: as in `run`.
        unsafe {
            traverse::traverse_region::<traverse_scalar::Scalar, Q, _>(
                g,
                ray,
                q,
                start,
                &mut traverse::NoRemote,
            )
        }
    }

    /// Closest hit that beats `best`: `t < best.t`, or `t == best.t` with a smaller prim
    /// (`best.prim == u32::MAX`: any prim wins ties). `ray.tmin` still applies.
    pub fn intersect_beating(&self, ray: &Ray, best: Best) -> Option<TriHit> {
        self.run_from(ray, &mut Plain::<false>, best)
            .map(|h| self.finish(h, ray))
    }

    /// As [`TriBvh::intersect_beating`], for candidates `accept` confirms.
    pub fn intersect_beating_filtered(
        &self,
        ray: &Ray,
        best: Best,
        accept: &mut dyn FnMut(u32, f32, f32) -> bool,
    ) -> Option<TriHit> {
        self.run_from(ray, &mut Filtered::<false> { f: accept }, best)
            .map(|h| self.finish(h, ray))
    }

    /// Closest hit with `tmin < t < tmax`; equal distances resolve to the smaller `prim`.
    pub fn intersect(&self, ray: &Ray) -> Option<TriHit> {
        self.run(ray, &mut Plain::<false>)
            .map(|h| self.finish(h, ray))
    }

    /// Whether anything is hit with `tmin < t < tmax`; stops at the first hit found.
    pub fn occluded(&self, ray: &Ray) -> bool {
        self.run(ray, &mut Plain::<true>).is_some()
    }

    /// Closest hit among candidates that `accept(prim, u, v)` confirms (alpha masking).
    /// `accept` may be called for candidates farther than the final hit, in any order,
    /// and (with [`BuildQuality::High`]) more than once for the same triangle.
    pub fn intersect_filtered(
        &self,
        ray: &Ray,
        accept: &mut dyn FnMut(u32, f32, f32) -> bool,
    ) -> Option<TriHit> {
        self.run(ray, &mut Filtered::<false> { f: accept })
            .map(|h| self.finish(h, ray))
    }

    /// Whether any candidate confirmed by `accept(prim, u, v)` lies in `(tmin, tmax)`.
    pub fn occluded_filtered(
        &self,
        ray: &Ray,
        accept: &mut dyn FnMut(u32, f32, f32) -> bool,
    ) -> bool {
        self.run(ray, &mut Filtered::<true> { f: accept }).is_some()
    }
}

/// One treelet's run of a BVH's nodes (global indices `node_base..`) with their triangle
/// blocks: traversed with the other parts held beside it ([`PartSet`]), handing children
/// that lie in none of them to the caller (they live in other treelets). Used by the
/// distributed renderer; the arithmetic is the whole-BVH traversal's, so hits are
/// bit-identical.
#[derive(Clone, Copy, Debug)]
pub struct BvhPart<'a> {
    nodes: &'a [BvhNode],
    node_base: u32,
    blocks: &'a [TriBlock],
    block_base: u32,
    abs_max: f32,
    stack_need: usize,
    simd: bool,
}

/// The best hit of a ray so far, which a partial traversal must beat.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Best {
    /// Distance (exclusive upper bound when `prim` is `u32::MAX`).
    pub t: f32,
    /// Prim of the hit, or `u32::MAX` if there is none yet.
    pub prim: u32,
}

impl<'a> BvhPart<'a> {
    /// A part: `nodes` are the BVH's nodes `node_base..`, `blocks` its blocks
    /// `block_base..`. `abs_max` and `stack_need` must be the whole BVH's (they size box
    /// padding and the stack). Every in-range node's in-range children and its blocks
    /// must lie in the part: checked here.
    pub fn new(
        nodes: &'a [BvhNode],
        node_base: u32,
        blocks: &'a [TriBlock],
        block_base: u32,
        abs_max: f32,
        stack_need: usize,
    ) -> Result<BvhPart<'a>, BvhError> {
        let (blo, bhi) = (block_base as u64, block_base as u64 + blocks.len() as u64);
        for (i, n) in nodes.iter().enumerate() {
            let mut end = 0u32;
            for slot in 0..8 {
                let m = n.child_meta[slot];
                if m != 0 && n.imask & (1 << slot) == 0 {
                    end = end.max((m & 0x1f) as u32 + (m >> 5).count_ones());
                }
            }
            let nb = end.div_ceil(BLOCK_LANES as u32) as u64;
            let b0 = n.tri_block_base as u64;
            if nb > 0 && (b0 < blo || b0 + nb > bhi) {
                return Err(BvhError::Invalid(format!(
                    "node {}: triangle blocks outside the part",
                    node_base as u64 + i as u64
                )));
            }
        }
        Ok(BvhPart {
            nodes,
            node_base,
            blocks,
            block_base,
            abs_max,
            stack_need: stack_need.max(16),
            simd: simd_available(),
        })
    }

    /// Whether global node `n` is in this part.
    pub fn contains(&self, n: u32) -> bool {
        n >= self.node_base && ((n - self.node_base) as usize) < self.nodes.len()
    }

    /// One past the last global node index of this part.
    pub fn end(&self) -> u32 {
        self.node_base + self.nodes.len() as u32
    }

    fn region(&self) -> traverse::Region {
        traverse::Region {
            nodes: self.nodes.as_ptr(),
            blocks: self.blocks.as_ptr(),
            lo: self.node_base,
            hi: self.node_base + self.nodes.len() as u32,
            block_base: self.block_base,
            abs_max: self.abs_max,
            stack_need: self.stack_need,
        }
    }

    fn run<Q: Query, R: traverse::Remote>(
        &self,
        ray: &Ray,
        q: &mut Q,
        start: traverse::Start,
        remote: &mut R,
    ) -> Option<RawHit> {
        if !self.contains(start.node) {
            return None;
        }
        #[cfg(target_arch = "x86_64")]
        if self.simd {
            // SAFETY: features detected; the part was validated in `new`.
            return unsafe { traverse_avx2::run_region(self.region(), ray, q, start, remote) };
        }
        // SAFETY: no features needed; validated in `new`.
        unsafe {
            traverse::traverse_region::<traverse_scalar::Scalar, Q, _>(
                self.region(),
                ray,
                q,
                start,
                remote,
            )
        }
    }

    fn finish(&self, h: RawHit, ray: &Ray) -> TriHit {
        let b = &self.blocks[(h.block - self.block_base) as usize];
        let (u, v) = tri_uv(&b.tri(h.lane as usize), ray.origin, ray.dir);
        TriHit {
            t: h.t,
            prim: b.prim[h.lane as usize],
            u,
            v,
        }
    }

    fn start(ray: &Ray, node: u32, best: Option<Best>) -> traverse::Start {
        match best {
            Some(b) => traverse::Start {
                node,
                best_t: b.t,
                best_prim: b.prim,
            },
            None => traverse::Start {
                node,
                best_t: ray.tmax.next_down(),
                best_prim: u32::MAX,
            },
        }
    }
}

/// The parts of one BVH held together (a worker's resident treelets): a traversal
/// started in one continues into the others as the whole-BVH traversal would, handing
/// back only children that no part here holds. (Part by part, each child in another
/// part became a new traversal from a deferred entry, losing the front-to-back pruning
/// of one: 21 % more traversal work on a terrain cut into 36 treelets.)
pub trait PartSet {
    /// The part holding global node `node`, if it is here.
    fn part(&self, node: u32) -> Option<BvhPart<'_>>;
}

/// A [`PartSet`] traversal's link to the kernel: children in other parts of the set are
/// entered, the rest handed to `remote`.
struct Across<'a, S: ?Sized> {
    set: &'a S,
    remote: &'a mut Vec<(u32, f32)>,
}

impl<S: PartSet + ?Sized> traverse::Remote for Across<'_, S> {
    const PARTIAL: bool = true;
    const MULTI: bool = true;
    #[inline(always)]
    fn push(&mut self, node: u32, t: f32) {
        self.remote.push((node, t));
    }
    #[inline(always)]
    fn region(&mut self, node: u32) -> Option<traverse::Region> {
        self.set.part(node).map(|p| p.region())
    }
}

/// A hit found in a [`PartSet`]: the triangle and the first node of the part holding
/// it (which says whose primitive it is).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SetHit {
    /// The hit.
    pub hit: TriHit,
    /// First node (global index) of the part that holds the hit triangle.
    pub part: u32,
}

/// Traversals over every part of a [`PartSet`], from the subtree of one node.
pub fn set_closest<S: PartSet + ?Sized>(
    set: &S,
    ray: &Ray,
    node: u32,
    best: Option<Best>,
    remote: &mut Vec<(u32, f32)>,
) -> Option<SetHit> {
    set_run(set, ray, node, best, remote, &mut Plain::<false>)
}

/// As [`set_closest`], for candidates `accept(prim, u, v)` confirms.
pub fn set_closest_filtered<S: PartSet + ?Sized>(
    set: &S,
    ray: &Ray,
    node: u32,
    best: Option<Best>,
    remote: &mut Vec<(u32, f32)>,
    accept: &mut dyn FnMut(u32, f32, f32) -> bool,
) -> Option<SetHit> {
    set_run(
        set,
        ray,
        node,
        best,
        remote,
        &mut Filtered::<false> { f: accept },
    )
}

/// Whether anything below `node` in the set blocks the ray; children outside it are
/// appended to `remote` (only meaningful when this returns false).
pub fn set_occluded<S: PartSet + ?Sized>(
    set: &S,
    ray: &Ray,
    node: u32,
    remote: &mut Vec<(u32, f32)>,
) -> bool {
    set_run(set, ray, node, None, remote, &mut Plain::<true>).is_some()
}

/// As [`set_occluded`], for candidates `accept` confirms.
pub fn set_occluded_filtered<S: PartSet + ?Sized>(
    set: &S,
    ray: &Ray,
    node: u32,
    remote: &mut Vec<(u32, f32)>,
    accept: &mut dyn FnMut(u32, f32, f32) -> bool,
) -> bool {
    set_run(
        set,
        ray,
        node,
        None,
        remote,
        &mut Filtered::<true> { f: accept },
    )
    .is_some()
}

fn set_run<S: PartSet + ?Sized, Q: Query>(
    set: &S,
    ray: &Ray,
    node: u32,
    best: Option<Best>,
    remote: &mut Vec<(u32, f32)>,
    q: &mut Q,
) -> Option<SetHit> {
    let first = set.part(node)?;
    let start = BvhPart::start(ray, node, best);
    let h = first.run(ray, q, start, &mut Across { set, remote })?;
    // The kernel found the hit in a part of the set, so the set still holds it.
    let p = set.part(h.region)?;
    Some(SetHit {
        hit: p.finish(h, ray),
        part: h.region,
    })
}

/// A validated [`BvhPart`] that holds its nodes and blocks: what a worker keeps resident
/// for one BVH's share of its treelet (copied out), and what a single-process render of
/// a prepared scene traverses in place (ranges of the loaded treelet blobs).
#[derive(Clone, Debug)]
pub struct HeldPart {
    nodes: Shared<BvhNode>,
    node_base: u32,
    blocks: Shared<TriBlock>,
    block_base: u32,
    abs_max: f32,
    stack_need: usize,
    simd: bool,
}

impl HeldPart {
    /// Validate and keep a part (arguments as [`BvhPart::new`]).
    pub fn new(
        nodes: impl Into<Shared<BvhNode>>,
        node_base: u32,
        blocks: impl Into<Shared<TriBlock>>,
        block_base: u32,
        abs_max: f32,
        stack_need: usize,
    ) -> Result<HeldPart, BvhError> {
        let (nodes, blocks) = (nodes.into(), blocks.into());
        let p = BvhPart::new(&nodes, node_base, &blocks, block_base, abs_max, stack_need)?;
        let (stack_need, simd) = (p.stack_need, p.simd);
        Ok(HeldPart {
            nodes,
            node_base,
            blocks,
            block_base,
            abs_max,
            stack_need,
            simd,
        })
    }

    /// The part, for traversal (validated once, in [`HeldPart::new`]).
    #[inline]
    pub fn part(&self) -> BvhPart<'_> {
        BvhPart {
            nodes: &self.nodes,
            node_base: self.node_base,
            blocks: &self.blocks,
            block_base: self.block_base,
            abs_max: self.abs_max,
            stack_need: self.stack_need,
            simd: self.simd,
        }
    }

    /// Bytes this part owns (none when its arrays are ranges of a loaded blob).
    pub fn memory_bytes(&self) -> usize {
        self.nodes.owned_bytes() + self.blocks.owned_bytes()
    }

    /// Global index of the first node.
    pub fn node_base(&self) -> u32 {
        self.node_base
    }

    /// Use the portable kernel (tests compare it with the SIMD one).
    pub fn set_force_scalar(&mut self, scalar: bool) {
        self.simd = !scalar && simd_available();
    }
}

/// One run of a BVH's nodes (from `node_base`) and triangle blocks (from `block_base`)
/// as a treelet stores it, to assemble a [`PartedBvh`].
pub struct BvhRun {
    /// The nodes.
    pub nodes: Shared<BvhNode>,
    /// Global index of the first node.
    pub node_base: u32,
    /// The triangle blocks the nodes' leaves use.
    pub blocks: Shared<TriBlock>,
    /// Global index of the first block.
    pub block_base: u32,
}

/// A whole BVH held as the parts its treelets store (every node in exactly one part):
/// the BVH of a BLAS loaded from a prepared scene, traversed where the blobs hold it
/// instead of copied into one array. The traversal is the whole-BVH one crossing from
/// part to part ([`PartSet`]), so every hit is bit-identical to [`TriBvh`]'s.
#[derive(Clone, Debug, Default)]
pub struct PartedBvh {
    /// Sorted by first node; together they hold nodes `0..nodes` and blocks `0..blocks`.
    parts: Vec<HeldPart>,
    nodes: u32,
    blocks: u32,
    abs_max: f32,
    stack_need: usize,
}

impl PartSet for PartedBvh {
    #[inline]
    fn part(&self, node: u32) -> Option<BvhPart<'_>> {
        // Most BVHs are one part; otherwise the last part starting at or before `node`.
        let i = match self.parts.as_slice() {
            [only] => return only.part().contains(node).then(|| only.part()),
            ps => ps.partition_point(|p| p.node_base <= node).checked_sub(1)?,
        };
        let p = self.parts[i].part();
        p.contains(node).then_some(p)
    }
}

impl PartedBvh {
    /// The BVH of `nodes` nodes and `blocks` blocks from the runs its treelets store,
    /// which must cover both ranges exactly, without overlap. Checked as
    /// [`TriBvh::from_parts`] checks one array (a node no run holds would end a ray's
    /// traversal short, silently), and the box padding and stack size are derived from
    /// the data as it does, not taken from a manifest.
    pub fn new(mut runs: Vec<BvhRun>, nodes: u32, blocks: u32) -> Result<PartedBvh, BvhError> {
        runs.retain(|r| !r.nodes.is_empty() || !r.blocks.is_empty());
        runs.sort_by_key(|r| r.node_base);
        let mut next = 0u64;
        for r in &runs {
            if r.node_base as u64 != next {
                return Err(BvhError::Invalid(format!(
                    "the parts hold nodes from {} on where node {next} was expected",
                    r.node_base
                )));
            }
            next += r.nodes.len() as u64;
        }
        if next != nodes as u64 {
            return Err(BvhError::Invalid(format!(
                "the parts hold {next} of {nodes} nodes"
            )));
        }
        let mut by_block: Vec<(u32, usize)> = runs
            .iter()
            .enumerate()
            .map(|(i, r)| (r.block_base, i))
            .collect();
        by_block.sort_unstable();
        let mut next = 0u64;
        for &(b0, i) in &by_block {
            let n = runs[i].blocks.len() as u64;
            if n == 0 {
                continue;
            }
            if b0 as u64 != next {
                return Err(BvhError::Invalid(format!(
                    "the parts hold blocks from {b0} on where block {next} was expected"
                )));
            }
            next += n;
        }
        if next != blocks as u64 {
            return Err(BvhError::Invalid(format!(
                "the parts hold {next} of {blocks} triangle blocks"
            )));
        }
        if nodes > u32::MAX / traverse::NODE_UNITS {
            return Err(BvhError::Invalid(format!(
                "{nodes} nodes is more than supported"
            )));
        }
        let depth = tri_bvh::tree_depth(
            runs.iter().flat_map(|r| r.nodes.iter()),
            nodes as usize,
            blocks as usize,
        )?;
        let (_, _, abs_max) =
            tri_bvh::block_extent(by_block.iter().flat_map(|&(_, i)| runs[i].blocks.iter()));
        let stack_need = tri_bvh::stack_need(depth);
        let parts = runs
            .into_iter()
            .map(|r| {
                HeldPart::new(
                    r.nodes,
                    r.node_base,
                    r.blocks,
                    r.block_base,
                    abs_max,
                    stack_need,
                )
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(PartedBvh {
            parts,
            nodes,
            blocks,
            abs_max,
            stack_need,
        })
    }

    /// Its parts, by first node.
    pub fn parts(&self) -> &[HeldPart] {
        &self.parts
    }

    /// The node and block arrays as one BVH stores them: borrowed when the BVH is one
    /// part, else gathered (to write the BVH out again).
    pub fn arrays(&self) -> (Cow<'_, [BvhNode]>, Cow<'_, [TriBlock]>) {
        if let [only] = self.parts.as_slice()
            && only.node_base == 0
            && only.block_base == 0
        {
            return (Cow::Borrowed(&only.nodes), Cow::Borrowed(&only.blocks));
        }
        let nodes = self
            .parts
            .iter()
            .flat_map(|p| p.nodes.iter().copied())
            .collect();
        let mut by_block: Vec<&HeldPart> = self.parts.iter().collect();
        by_block.sort_by_key(|p| p.block_base);
        let blocks = by_block
            .iter()
            .flat_map(|p| p.blocks.iter().copied())
            .collect();
        (Cow::Owned(nodes), Cow::Owned(blocks))
    }

    /// Largest absolute vertex coordinate (sizes the box-test padding).
    pub fn abs_max(&self) -> f32 {
        self.abs_max
    }

    /// Stack entries a traversal may need.
    pub fn stack_need(&self) -> usize {
        self.stack_need
    }

    /// Number of nodes.
    pub fn node_count(&self) -> usize {
        self.nodes as usize
    }

    /// Number of triangle blocks.
    pub fn block_count(&self) -> usize {
        self.blocks as usize
    }

    /// Bytes its parts own (none when they are ranges of loaded blobs).
    pub fn memory_bytes(&self) -> usize {
        self.parts.iter().map(HeldPart::memory_bytes).sum()
    }

    /// Use the portable kernel (tests compare it with the SIMD one).
    pub fn set_force_scalar(&mut self, scalar: bool) {
        for p in &mut self.parts {
            p.set_force_scalar(scalar);
        }
    }

    /// As [`TriBvh::intersect_beating`].
    #[inline]
    pub fn intersect_beating(&self, ray: &Ray, best: Best) -> Option<TriHit> {
        // Every node is here, so nothing is handed back (the Vec never allocates).
        set_closest(self, ray, 0, Some(best), &mut Vec::new()).map(|h| h.hit)
    }

    /// As [`TriBvh::intersect_beating_filtered`].
    pub fn intersect_beating_filtered(
        &self,
        ray: &Ray,
        best: Best,
        accept: &mut dyn FnMut(u32, f32, f32) -> bool,
    ) -> Option<TriHit> {
        set_closest_filtered(self, ray, 0, Some(best), &mut Vec::new(), accept).map(|h| h.hit)
    }

    /// As [`TriBvh::occluded`].
    #[inline]
    pub fn occluded(&self, ray: &Ray) -> bool {
        set_occluded(self, ray, 0, &mut Vec::new())
    }

    /// As [`TriBvh::occluded_filtered`].
    pub fn occluded_filtered(
        &self,
        ray: &Ray,
        accept: &mut dyn FnMut(u32, f32, f32) -> bool,
    ) -> bool {
        set_occluded_filtered(self, ray, 0, &mut Vec::new(), accept)
    }
}

impl TriBvh {
    /// The whole BVH as one part (for tests and single-treelet scenes).
    pub fn as_part(&self) -> BvhPart<'_> {
        BvhPart {
            nodes: &self.s.nodes,
            node_base: 0,
            blocks: &self.s.blocks,
            block_base: 0,
            abs_max: self.s.abs_max,
            stack_need: self.s.stack_need,
            simd: self.simd,
        }
    }

    /// Largest absolute vertex coordinate (sizes the box-test padding of parts).
    pub fn abs_max(&self) -> f32 {
        self.s.abs_max
    }

    /// Stack entries a traversal may need.
    pub fn stack_need(&self) -> usize {
        self.s.stack_need
    }
}

/// The barycentrics (of vertices 1 and 2) at which the ray o + t·d meets the plane of
/// `tri`, computed exactly as the BVH reports them for a hit: a hit that travelled
/// without them gets them back bit for bit.
pub fn triangle_barycentrics(tri: &[Vec3; 3], o: Vec3, d: Vec3) -> (f32, f32) {
    tri_uv(&tri_bvh::PreTri::new(tri), o, d)
}

/// Reference single-triangle test used by the BVH (exposed for brute-force checks and
/// for callers that intersect a known triangle): `Some((t, u, v))` when `tmin < t < tmax`.
pub fn intersect_triangle(tri: &[Vec3; 3], ray: &Ray) -> Option<(f32, f32, f32)> {
    let p = tri_bvh::PreTri::new(tri);
    if !p.is_valid(tri) {
        return None;
    }
    let (t, ok) = tri_test(&p, ray.origin, ray.dir);
    if ok && t > ray.tmin && t < ray.tmax {
        let (u, v) = tri_uv(&p, ray.origin, ray.dir);
        Some((t, u, v))
    } else {
        None
    }
}
