//! Storage and construction of the triangle BVH.
//!
//! The tree is an 8-wide compressed BVH in the CwBvh node layout (Ylitie et al. 2017, as
//! built by `obvhs`), copied into our own `Pod` node type so that the storage does not
//! depend on obvhs and can be cut into byte blobs. The leaf triangles of each node are
//! re-packed into 64-byte-aligned SoA blocks of 8 ([`TriBlock`]) so that one SIMD test
//! covers all leaf triangles of a node that the ray's box test selected.

use bytemuck::{Pod, Zeroable};
use glam::{Vec3, Vec3A};
use obvhs::BvhBuildParams;
use obvhs::cwbvh::builder::build_cwbvh_from_tris;
use obvhs::triangle::Triangle;
use std::time::Duration;

use super::BvhError;

/// Lanes per triangle block: one AVX2 register.
pub const BLOCK_LANES: usize = 8;

/// Prim id stored in unused block lanes (their triangle is all zeros and never hit).
pub const EMPTY_PRIM: u32 = u32::MAX;

/// One 8-wide compressed BVH node (80 bytes), layout-compatible with obvhs's `CwBvhNode`
/// except that `tri_block_base` indexes [`TriBlock`]s instead of primitive indices.
///
/// Kept as a plain `Pod` so node arrays can be stored and shipped as bytes.
#[derive(Clone, Copy, Default, Debug, PartialEq, Pod, Zeroable)]
#[repr(C)]
pub struct BvhNode {
    /// Origin of the quantisation grid (minimum corner of the node box).
    pub p: [f32; 3],
    /// Biased float exponents of the grid step per axis: step = `f32::from_bits(e << 23)`.
    pub e: [u8; 3],
    /// Bit `i` set: child slot `i` is an internal node.
    pub imask: u8,
    /// Index of the first internal child in the node array; internal children are stored
    /// contiguously in slot order.
    pub child_base: u32,
    /// Index of the first triangle block holding this node's leaf triangles.
    pub tri_block_base: u32,
    /// Per child slot: 0 = empty. Leaf: low 5 bits = first triangle offset (0..24) from
    /// `tri_block_base * 8`, high 3 bits = triangle count in unary (1, 3 or 7 after `>> 5`).
    /// Internal: `0b001` high bits and `24 + slot` low bits (obvhs convention).
    pub child_meta: [u8; 8],
    /// Quantised child planes: `[min_x, max_x, min_y, max_y, min_z, max_z]`, each per slot.
    /// World plane = `p + step * q`.
    pub q: [[u8; 8]; 6],
}

/// Eight triangles in SoA form, 64-byte aligned (320 bytes).
///
/// Stored as `v0`, `e1 = v0 - v1`, `e2 = v2 - v0` so the intersection test needs no
/// subtraction of vertices; `prim` maps each lane back to the caller's triangle index.
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
#[repr(C, align(64))]
pub struct TriBlock {
    /// First vertex, `[axis][lane]`.
    pub v0: [[f32; 8]; 3],
    /// `v0 - v1`, `[axis][lane]`.
    pub e1: [[f32; 8]; 3],
    /// `v2 - v0`, `[axis][lane]`.
    pub e2: [[f32; 8]; 3],
    /// Input triangle index per lane, [`EMPTY_PRIM`] for unused lanes.
    pub prim: [u32; 8],
}

impl Default for TriBlock {
    fn default() -> Self {
        let mut b = Self::zeroed();
        b.prim = [EMPTY_PRIM; 8];
        b
    }
}

/// Precomputed triangle in the form the intersection test consumes.
#[derive(Clone, Copy, Debug)]
pub(super) struct PreTri {
    pub v0: Vec3,
    pub e1: Vec3,
    pub e2: Vec3,
}

impl PreTri {
    /// Edges are computed exactly like the reference test expects them.
    pub fn new(t: &[Vec3; 3]) -> PreTri {
        PreTri {
            v0: t[0],
            e1: t[0] - t[1],
            e2: t[2] - t[0],
        }
    }

    /// False for triangles that can never be hit: non-finite coordinates or a zero
    /// (or overflowing) geometric normal.
    pub fn is_valid(&self, t: &[Vec3; 3]) -> bool {
        if !(t[0].is_finite() && t[1].is_finite() && t[2].is_finite()) {
            return false;
        }
        if !(self.e1.is_finite() && self.e2.is_finite()) {
            return false;
        }
        let n = cross(self.e1, self.e2);
        n.is_finite() && n != Vec3::ZERO
    }
}

impl TriBlock {
    /// Triangle in lane `lane`.
    #[inline(always)]
    pub(super) fn tri(&self, lane: usize) -> PreTri {
        let g = |a: &[[f32; 8]; 3]| Vec3::new(a[0][lane], a[1][lane], a[2][lane]);
        PreTri {
            v0: g(&self.v0),
            e1: g(&self.e1),
            e2: g(&self.e2),
        }
    }

    fn set(&mut self, lane: usize, t: &PreTri, prim: u32) {
        for a in 0..3 {
            self.v0[a][lane] = t.v0[a];
            self.e1[a][lane] = t.e1[a];
            self.e2[a][lane] = t.e2[a];
        }
        self.prim[lane] = prim;
    }
}

/// Cross product written out in the exact operation order the SIMD kernel uses
/// (products then one subtraction, no FMA), so both paths round identically.
#[inline(always)]
pub(super) fn cross(a: Vec3, b: Vec3) -> Vec3 {
    Vec3::new(
        a.y * b.z - a.z * b.y,
        a.z * b.x - a.x * b.z,
        a.x * b.y - a.y * b.x,
    )
}

/// Dot product in a fixed order `(x + y) + z`, shared by the scalar and SIMD kernels.
#[inline(always)]
pub(super) fn dot(a: Vec3, b: Vec3) -> f32 {
    (a.x * b.x + a.y * b.y) + a.z * b.z
}

/// Which BVH builder quality to use; exposed so callers can trade build time for speed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum BuildQuality {
    /// obvhs `fast_build()`: quickest build.
    Fast,
    /// obvhs `medium_build()`: slower build, usually faster traversal.
    #[default]
    Medium,
    /// obvhs `slow_build()`: spatial pre-splits of large triangles (a triangle may be
    /// referenced by several leaves); slowest build.
    High,
}

/// Node and block arrays plus the derived data traversal needs; owned by `TriBvh`.
#[derive(Clone, Debug, Default)]
pub(super) struct Storage {
    pub nodes: Vec<BvhNode>,
    pub blocks: Vec<TriBlock>,
    pub bounds_min: Vec3,
    pub bounds_max: Vec3,
    /// Largest absolute coordinate of any stored vertex; scales the box-test padding.
    pub abs_max: f32,
    /// Stack entries traversal may need (7 per level + slack).
    pub stack_need: usize,
}

/// Build the node and block arrays from input triangles.
pub(super) fn build_storage(tris: &[[Vec3; 3]], quality: BuildQuality) -> Storage {
    let mut pre: Vec<PreTri> = Vec::with_capacity(tris.len());
    let mut ob: Vec<Triangle> = Vec::with_capacity(tris.len());
    let mut map: Vec<u32> = Vec::with_capacity(tris.len());
    // Prim ids are u32 and u32::MAX marks empty lanes.
    for (i, t) in tris.iter().enumerate().take(EMPTY_PRIM as usize) {
        let p = PreTri::new(t);
        if p.is_valid(t) {
            pre.push(p);
            ob.push(Triangle {
                v0: Vec3A::from(t[0]),
                v1: Vec3A::from(t[1]),
                v2: Vec3A::from(t[2]),
            });
            map.push(i as u32);
        }
    }
    if ob.is_empty() {
        return Storage::default();
    }
    let params = match quality {
        BuildQuality::Fast => BvhBuildParams::fast_build(),
        BuildQuality::Medium => BvhBuildParams::medium_build(),
        BuildQuality::High => BvhBuildParams::slow_build(),
    };
    let cw = build_cwbvh_from_tris(&ob, params, &mut Duration::default());

    let leaf_count = |n: &obvhs::cwbvh::node::CwBvhNode| -> usize {
        (0..8)
            .filter(|&slot| n.imask & (1 << slot) == 0)
            .map(|slot| (n.child_meta[slot] >> 5).count_ones() as usize)
            .sum()
    };
    let total_blocks: usize = cw.nodes.iter().map(|n| leaf_count(n).div_ceil(8)).sum();
    let mut nodes = huge_vec(cw.nodes.len());
    let mut blocks: Vec<TriBlock> = huge_vec(total_blocks);
    for n in &cw.nodes {
        let mut count = 0usize;
        for slot in 0..8 {
            if n.imask & (1 << slot) == 0 {
                count += (n.child_meta[slot] >> 5).count_ones() as usize;
            }
        }
        let base = blocks.len();
        blocks.resize(base + count.div_ceil(BLOCK_LANES), TriBlock::default());
        for j in 0..count {
            let local = cw.primitive_indices[n.primitive_base_idx as usize + j] as usize;
            blocks[base + j / BLOCK_LANES].set(j % BLOCK_LANES, &pre[local], map[local]);
        }
        nodes.push(BvhNode {
            p: n.p.to_array(),
            e: n.e,
            imask: n.imask,
            child_base: n.child_base_idx,
            tri_block_base: base as u32,
            child_meta: n.child_meta,
            q: [
                n.child_min_x,
                n.child_max_x,
                n.child_min_y,
                n.child_max_y,
                n.child_min_z,
                n.child_max_z,
            ],
        });
    }
    // The conversion above cannot produce invalid indices; validate anyway because
    // traversal relies on it for unchecked indexing.
    finish_storage(nodes, blocks).expect("obvhs produced an inconsistent CwBvh")
}

/// Empty vector with room for `n` elements whose memory is advised to use transparent
/// huge pages (before it is touched): traversal is TLB-bound on large scenes without
/// them. A no-op hint elsewhere or when the kernel declines.
pub(super) fn huge_vec<T>(n: usize) -> Vec<T> {
    let v = Vec::with_capacity(n);
    #[cfg(target_os = "linux")]
    {
        const HUGE: usize = 2 << 20;
        let bytes = n * std::mem::size_of::<T>();
        let start = v.as_ptr() as usize;
        let a = start.next_multiple_of(HUGE);
        let b = (start + bytes) & !(HUGE - 1);
        if b > a {
            // SAFETY: madvise on a page-aligned range inside our own allocation only
            // changes its paging policy; failure is harmless and ignored.
            unsafe {
                libc::madvise(a as *mut libc::c_void, b - a, libc::MADV_HUGEPAGE);
            }
        }
    }
    v
}

/// Copy into [`huge_vec`] storage (used for externally supplied arrays).
fn rehome<T: Copy>(v: Vec<T>) -> Vec<T> {
    if v.len() * std::mem::size_of::<T>() < (8 << 20) {
        return v;
    }
    let mut h = huge_vec(v.len());
    h.extend_from_slice(&v);
    h
}

/// Validate node/block arrays (indices in range, acyclic tree, leaf ranges inside the
/// node's blocks) and derive bounds and stack size. Everything the unchecked traversal
/// indexes is checked here.
pub(super) fn finish_storage(
    nodes: Vec<BvhNode>,
    blocks: Vec<TriBlock>,
) -> Result<Storage, BvhError> {
    if nodes.is_empty() {
        if !blocks.is_empty() {
            return Err(BvhError::Invalid("triangle blocks without nodes".into()));
        }
        return Ok(Storage::default());
    }
    let nn = nodes.len();
    if nn > (u32::MAX / super::traverse::NODE_UNITS) as usize {
        return Err(BvhError::Invalid(format!(
            "{nn} nodes is more than supported"
        )));
    }
    let max_depth = tree_depth(nodes.iter(), nn, blocks.len())?;
    let (nodes, blocks) = (rehome(nodes), rehome(blocks));
    let (bmin, bmax, abs_max) = block_extent(blocks.iter());
    Ok(Storage {
        nodes,
        blocks,
        bounds_min: bmin,
        bounds_max: bmax,
        abs_max,
        stack_need: stack_need(max_depth),
    })
}

/// Stack entries a traversal of a tree `max_depth` levels deep may need.
pub(super) fn stack_need(max_depth: u32) -> usize {
    7 * max_depth as usize + 9
}

/// Check the tree structure of `nn` nodes given in index order (each node reachable
/// from node 0 exactly once, children after their parent, leaf metadata well formed,
/// triangle blocks below `n_blocks`) and return its depth.
pub(super) fn tree_depth<'a>(
    nodes: impl Iterator<Item = &'a BvhNode>,
    nn: usize,
    n_blocks: usize,
) -> Result<u32, BvhError> {
    let mut depth = vec![0u32; nn];
    let mut referenced = vec![false; nn];
    if nn == 0 {
        return Ok(0);
    }
    depth[0] = 1;
    referenced[0] = true;
    let mut max_depth = 1u32;
    for (i, n) in nodes.enumerate() {
        if !referenced[i] {
            return Err(BvhError::Invalid(format!("node {i} is unreachable")));
        }
        let internal = n.imask.count_ones() as usize;
        if internal > 0 {
            let cb = n.child_base as usize;
            if cb <= i || cb + internal > nn {
                return Err(BvhError::Invalid(format!(
                    "node {i}: child range {cb}..{} invalid",
                    cb + internal
                )));
            }
            for c in cb..cb + internal {
                if referenced[c] {
                    return Err(BvhError::Invalid(format!("node {c} has two parents")));
                }
                referenced[c] = true;
                depth[c] = depth[i] + 1;
                max_depth = max_depth.max(depth[c]);
            }
        }
        for slot in 0..8 {
            let m = n.child_meta[slot];
            if n.imask & (1 << slot) != 0 {
                if m == 0 {
                    return Err(BvhError::Invalid(format!(
                        "node {i} slot {slot}: internal child with empty meta"
                    )));
                }
            } else if m != 0 {
                let cnt = m >> 5;
                let off = (m & 31) as usize;
                if !matches!(cnt, 1 | 3 | 7) || off + cnt.count_ones() as usize > 24 {
                    return Err(BvhError::Invalid(format!(
                        "node {i} slot {slot}: bad leaf meta {m:#010b}"
                    )));
                }
                let last_block =
                    n.tri_block_base as usize + (off + cnt.count_ones() as usize - 1) / 8;
                if last_block >= n_blocks {
                    return Err(BvhError::Invalid(format!(
                        "node {i} slot {slot}: triangle block {last_block} out of range"
                    )));
                }
            }
        }
    }
    Ok(max_depth)
}

/// Bounds of the stored triangles and their largest absolute coordinate (which scales
/// the box-test padding).
pub(super) fn block_extent<'a>(blocks: impl Iterator<Item = &'a TriBlock>) -> (Vec3, Vec3, f32) {
    let mut bmin = Vec3::splat(f32::INFINITY);
    let mut bmax = Vec3::splat(f32::NEG_INFINITY);
    let mut abs_max = 0.0f32;
    for b in blocks {
        for lane in 0..BLOCK_LANES {
            if b.prim[lane] == EMPTY_PRIM {
                continue;
            }
            let t = b.tri(lane);
            let v1 = t.v0 - t.e1;
            let v2 = t.v0 + t.e2;
            for v in [t.v0, v1, v2] {
                if v.is_finite() {
                    bmin = bmin.min(v);
                    bmax = bmax.max(v);
                    abs_max = abs_max.max(v.abs().max_element());
                }
            }
        }
    }
    if bmin.x > bmax.x {
        bmin = Vec3::ZERO;
        bmax = Vec3::ZERO;
    }
    (bmin, bmax, abs_max)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_sizes() {
        assert_eq!(std::mem::size_of::<BvhNode>(), 80);
        assert_eq!(std::mem::size_of::<obvhs::cwbvh::node::CwBvhNode>(), 80);
        assert_eq!(std::mem::size_of::<TriBlock>(), 320);
        assert_eq!(std::mem::align_of::<TriBlock>(), 64);
    }

    #[test]
    fn validity_filter() {
        let ok = [Vec3::ZERO, Vec3::X, Vec3::Y];
        assert!(PreTri::new(&ok).is_valid(&ok));
        let line = [Vec3::ZERO, Vec3::X, Vec3::X * 2.0];
        assert!(!PreTri::new(&line).is_valid(&line));
        let nan = [Vec3::ZERO, Vec3::new(f32::NAN, 0.0, 0.0), Vec3::Y];
        assert!(!PreTri::new(&nan).is_valid(&nan));
        let inf = [Vec3::ZERO, Vec3::X * f32::INFINITY, Vec3::Y];
        assert!(!PreTri::new(&inf).is_valid(&inf));
    }

    #[test]
    fn every_triangle_stored_once() {
        let mut tris = Vec::new();
        for i in 0..500 {
            let f = i as f32;
            let o = Vec3::new((f * 0.37).sin() * 5.0, (f * 0.11).cos() * 5.0, f * 0.01);
            tris.push([o, o + Vec3::X * 0.3, o + Vec3::Y * 0.2]);
        }
        tris.push([Vec3::ZERO; 3]); // degenerate: must be dropped
        let s = build_storage(&tris, BuildQuality::Fast);
        let mut seen = vec![0u32; tris.len()];
        for b in &s.blocks {
            for &p in &b.prim {
                if p != EMPTY_PRIM {
                    seen[p as usize] += 1;
                }
            }
        }
        assert!(seen[..500].iter().all(|&c| c == 1));
        assert_eq!(seen[500], 0);
        assert!(s.stack_need >= 16);
        // Round trip through validation.
        let again = finish_storage(s.nodes.clone(), s.blocks.clone()).unwrap();
        assert_eq!(again.bounds_min, s.bounds_min);
        // Corrupt a child index: must be rejected.
        let mut bad = s.nodes.clone();
        let i = bad.iter().position(|n| n.imask != 0).unwrap();
        bad[i].child_base = bad.len() as u32;
        assert!(finish_storage(bad, s.blocks.clone()).is_err());
    }
}
