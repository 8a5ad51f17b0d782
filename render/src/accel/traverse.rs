//! Traversal loop shared by the AVX2 and the scalar kernels.
//!
//! Only the 8-wide node test and the 8-wide triangle-block test differ between the
//! kernels ([`Kernel`]); ordering, stack handling, leaf selection and hit bookkeeping are
//! this one generic function. Both kernels compute bit-identical entry distances (the
//! scalar one uses `mul_add` where AVX2 uses FMA) and bit-identical triangle results, so
//! every query returns exactly the same answer whichever kernel runs it.

use glam::{Vec3, Vec3A};

use super::Ray;
use super::tri_bvh::{BvhNode, PreTri, Storage, TriBlock, cross, dot};

/// Relative padding of box tests, in units of f32 epsilon times the coordinate scale
/// (largest |coordinate| of the scene plus of the ray origin). Sized from an error bound
/// of the slab distances (incl. the `(p - o) * inv_d` decomposition), the box
/// quantisation and the triangle test (~30 ulp worst case), so that boxes do not cull a
/// triangle hit; the brute-force tests find no case where they do.
const PAD_ULPS: f32 = 64.0;

/// Ratio below which a direction component is treated as `±|d|max * 2^-30` in box tests
/// (keeps `inv_d` finite, so no `0 * inf = NaN`; the error is covered by the padding).
const TINY_DIR: f32 = 1.0 / (1u64 << 30) as f32;

/// A ray prepared for traversal.
#[derive(Clone, Copy, Debug)]
pub(super) struct RayPre {
    pub o: Vec3,
    pub d: Vec3,
    pub inv_d: Vec3,
    pub pad_t: Vec3,
    /// 1 where the (clamped) direction component is negative.
    pub neg: [usize; 3],
    pub tmin: f32,
}

impl RayPre {
    /// `None` for rays that cannot hit anything (non-finite, zero direction, empty range).
    #[inline(always)]
    pub fn new(o: Vec3, d: Vec3, tmin: f32, tmax: f32, abs_max: f32) -> Option<RayPre> {
        let (oa, da) = (Vec3A::from(o), Vec3A::from(d));
        let ad = da.abs();
        let dmax = ad.max_element();
        // inf * 0 and NaN * 0 are NaN: one test for all six components.
        let finite = (oa * 0.0 + da * 0.0).cmpeq(Vec3A::ZERO).all();
        if !(finite && dmax > 0.0 && tmax > tmin) {
            return None;
        }
        let tiny = Vec3A::splat(dmax * TINY_DIR);
        let dc = Vec3A::select(ad.cmplt(tiny), tiny.copysign(da), da);
        let inv_d = Vec3A::ONE / dc;
        let pad = PAD_ULPS * f32::EPSILON * (abs_max + oa.abs().max_element());
        let neg = dc.is_negative_bitmask() as usize;
        Some(RayPre {
            o,
            d,
            inv_d: inv_d.into(),
            pad_t: (inv_d.abs() * pad).into(),
            neg: [neg & 1, (neg >> 1) & 1, neg >> 2],
            tmin,
        })
    }
}

/// Result of the reference triangle test: `t` and whether the barycentric test passed.
///
/// Möller–Trumbore with the division deferred to `t` only; barycentric signs are tested
/// on the undivided values (edges inclusive). The SIMD kernel performs exactly these
/// operations in the same order (no FMA), so results are bit-identical.
#[inline(always)]
pub(super) fn tri_test(tri: &PreTri, o: Vec3, d: Vec3) -> (f32, bool) {
    let c = tri.v0 - o;
    let r = cross(d, c);
    let n = cross(tri.e1, tri.e2);
    let det = dot(n, d);
    let un = dot(r, tri.e2);
    let vn = dot(r, tri.e1);
    let tn = dot(n, c);
    let sgn = det.to_bits() & 0x8000_0000;
    let u = f32::from_bits(un.to_bits() ^ sgn);
    let v = f32::from_bits(vn.to_bits() ^ sgn);
    let ad = det.abs();
    let ok = u >= 0.0 && v >= 0.0 && u + v <= ad && det != 0.0;
    (tn / det, ok)
}

/// Barycentrics `(u, v)` of `v1`, `v2` for a ray known to hit `tri`.
#[inline(always)]
pub(super) fn tri_uv(tri: &PreTri, o: Vec3, d: Vec3) -> (f32, f32) {
    let c = tri.v0 - o;
    let r = cross(d, c);
    let n = cross(tri.e1, tri.e2);
    let det = dot(n, d);
    (dot(r, tri.e2) / det, dot(r, tri.e1) / det)
}

/// Output of a node test: hit internal children and the leaf triangles to test.
pub(super) struct NodeHits {
    /// Hit internal children in ascending slot order, packed as [`entry`] keys:
    /// `(sort_key(t) << 32) | node_index * NODE_UNITS` with `t` the clipped entry (or
    /// exit) distance; entries from `nk` on are 0.
    pub kids: [u64; 8],
    /// Number of hit internal children.
    pub nk: u32,
    /// Triangles of all hit leaf slots: bit `i` = triangle `i` (0..24) of the node,
    /// i.e. lane `i % 8` of block `tri_block_base + i / 8`.
    pub tri_mask: u32,
}

/// Monotone map of f32 to u32 (for non-NaN values): `a < b` iff `key(a) < key(b)`.
#[inline(always)]
pub(super) fn sort_key(t: f32) -> u32 {
    let b = t.to_bits();
    b ^ (((b as i32 >> 31) as u32) | 0x8000_0000)
}

/// Stack entry: sort key of the entry distance in the high half, node reference
/// (`index * NODE_UNITS`) low.
#[inline(always)]
pub(super) fn entry(t: f32, node_index: u32) -> u64 {
    ((sort_key(t) as u64) << 32) | (node_index * NODE_UNITS) as u64
}

/// Node references in stack entries are byte offsets / 8 (`index * NODE_UNITS`), so that
/// addressing needs no multiply (x86 scaled index). Limits trees to 2^32 / 10 nodes.
pub(super) const NODE_UNITS: u32 = (std::mem::size_of::<BvhNode>() / 8) as u32;

/// Prefix popcounts of `imask` below each slot times [`NODE_UNITS`], one byte per slot.
pub(super) static PREFIX_LUT: [u64; 256] = {
    let mut t = [0u64; 256];
    let mut m = 0;
    while m < 256 {
        let mut v = 0u64;
        let mut s = 0;
        while s < 8 {
            let below = ((m & ((1 << s) - 1)) as u32).count_ones() * NODE_UNITS;
            v |= (below as u64) << (8 * s);
            s += 1;
        }
        t[m] = v;
        m += 1;
    }
    t
};

/// Positions of the set bits of a mask in ascending order, one byte each.
pub(super) static COMPRESS_LUT: [u64; 256] = {
    let mut t = [0u64; 256];
    let mut m = 0;
    while m < 256 {
        let mut v = 0u64;
        let mut k = 0;
        let mut s = 0;
        while s < 8 {
            if m & (1 << s) != 0 {
                v |= (s as u64) << (8 * k);
                k += 1;
            }
            s += 1;
        }
        t[m] = v;
        m += 1;
    }
    t
};

/// The SIMD-width-specific parts of traversal.
pub(super) trait Kernel {
    /// Per-ray state precomputed once (broadcast registers etc.).
    type RayK;
    /// # Safety
    /// The CPU must support the kernel's target features.
    unsafe fn setup(r: &RayPre) -> Self::RayK;
    /// Box test of the 8 children (hit when `max(entry, tmin) <= min(exit, best_t)`;
    /// empty slots never hit), with internal children compacted and leaf triangles
    /// gathered into a mask. Children are keyed by the clipped entry distance, or with
    /// `EXIT_KEY` by the clipped exit distance (used to order any-hit queries).
    ///
    /// # Safety
    /// CPU features as for `setup`.
    unsafe fn node<const EXIT_KEY: bool>(
        n: &BvhNode,
        rk: &Self::RayK,
        best_t: f32,
        out: &mut NodeHits,
    );
    /// Triangle test of (at least) the lanes in `lanes`; returns lanes passing
    /// [`tri_test`] with `tmin < t <= best_t` and writes their `t`.
    ///
    /// # Safety
    /// CPU features as for `setup`.
    unsafe fn block(
        b: &TriBlock,
        rk: &Self::RayK,
        best_t: f32,
        lanes: u32,
        t: &mut [f32; 8],
    ) -> u32;
    /// Hint that the node at `p` will be read soon.
    fn prefetch(p: *const u8);
    /// Hint that the triangle block at `p` will be read soon.
    fn prefetch_block(p: *const u8);
}

/// What a traversal looks for.
pub(super) trait Query {
    /// Stop at the first accepted hit (occlusion).
    const ANY_HIT: bool;
    /// Whether candidates must be confirmed by [`Query::accept`].
    const FILTERED: bool;
    /// Confirms a candidate hit (alpha masks); only called when `FILTERED`.
    fn accept(&mut self, prim: u32, u: f32, v: f32) -> bool;
}

/// Closest or any hit without filtering.
pub(super) struct Plain<const ANY: bool>;

impl<const ANY: bool> Query for Plain<ANY> {
    const ANY_HIT: bool = ANY;
    const FILTERED: bool = false;
    #[inline(always)]
    fn accept(&mut self, _: u32, _: f32, _: f32) -> bool {
        true
    }
}

/// Filtered query wrapping a caller closure.
pub(super) struct Filtered<'a, const ANY: bool> {
    pub f: &'a mut dyn FnMut(u32, f32, f32) -> bool,
}

impl<const ANY: bool> Query for Filtered<'_, ANY> {
    const ANY_HIT: bool = ANY;
    const FILTERED: bool = true;
    #[inline(always)]
    fn accept(&mut self, prim: u32, u: f32, v: f32) -> bool {
        (self.f)(prim, u, v)
    }
}

/// Found hit: distance and location of the triangle in the block array.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct RawHit {
    pub t: f32,
    pub block: u32,
    pub lane: u32,
    /// First node (global index) of the region holding the block.
    pub region: u32,
}

/// Fixed stack size used without heap allocation; deeper trees use a `Vec`.
pub(super) const INLINE_STACK: usize = 256;

/// The nodes and blocks a traversal may read: a whole BVH, or one contiguous run of a
/// BVH's nodes `[lo, hi)` and their blocks (a treelet's part). Pointers are biased so
/// that global indices address them directly; only indices in range are dereferenced.
#[derive(Clone, Copy)]
pub(super) struct Region {
    pub nodes: *const BvhNode,
    pub blocks: *const TriBlock,
    pub lo: u32,
    pub hi: u32,
    pub block_base: u32,
    pub abs_max: f32,
    pub stack_need: usize,
}

impl Region {
    /// The whole of a validated storage.
    pub fn whole(s: &Storage) -> Region {
        Region {
            nodes: s.nodes.as_ptr(),
            blocks: s.blocks.as_ptr(),
            lo: 0,
            hi: s.nodes.len() as u32,
            block_base: 0,
            abs_max: s.abs_max,
            stack_need: s.stack_need,
        }
    }
}

/// Where a traversal starts and the best hit it must beat.
#[derive(Clone, Copy)]
pub(super) struct Start {
    /// First node (global index, inside the region).
    pub node: u32,
    /// Candidates must have `t <= best_t` (and beat `best_prim` on ties).
    pub best_t: f32,
    /// Prim of the best hit so far (`u32::MAX`: none).
    pub best_prim: u32,
}

/// Receives children that lie outside the region (a partial traversal).
pub(super) trait Remote {
    /// Whether children are checked against the region at all.
    const PARTIAL: bool;
    /// Whether other regions of the same BVH may be traversed too (see
    /// [`Remote::region`]).
    const MULTI: bool = false;
    /// Child node `node` (global index) is to be visited elsewhere, entered at `t`.
    fn push(&mut self, node: u32, t: f32);
    /// The other region holding global node `node`, if this traversal may enter it
    /// (only asked when `MULTI`).
    #[inline(always)]
    fn region(&mut self, _node: u32) -> Option<Region> {
        None
    }
}

/// A whole BVH: every child is local.
pub(super) struct NoRemote;

impl Remote for NoRemote {
    const PARTIAL: bool = false;
    #[inline(always)]
    fn push(&mut self, _: u32, _: f32) {}
}

impl Remote for Vec<(u32, f32)> {
    const PARTIAL: bool = true;
    #[inline(always)]
    fn push(&mut self, node: u32, t: f32) {
        Vec::push(self, (node, t));
    }
}

/// Inverse of [`sort_key`].
#[inline(always)]
pub(super) fn key_t(k: u32) -> f32 {
    let b = if k & 0x8000_0000 != 0 {
        k ^ 0x8000_0000
    } else {
        !k
    };
    f32::from_bits(b)
}

/// Traverse `s` with kernel `K` for query `Q`.
///
/// # Safety
/// The CPU must support `K`'s features; `s` must come from `finish_storage` (validated
/// indices) and be non-empty.
#[inline(always)]
pub(super) unsafe fn traverse<K: Kernel, Q: Query>(
    s: &Storage,
    ray: &Ray,
    q: &mut Q,
) -> Option<RawHit> {
    let start = Start {
        node: 0,
        best_t: ray.tmax.next_down(),
        best_prim: u32::MAX,
    };
    unsafe { traverse_region::<K, Q, NoRemote>(Region::whole(s), ray, q, start, &mut NoRemote) }
}

/// Traverse a region from `start`, sending children outside it to `remote`.
///
/// # Safety
/// As for [`traverse`]; the region's pointers and range must describe validated nodes
/// whose in-range children and blocks are in range too.
#[inline(always)]
pub(super) unsafe fn traverse_region<K: Kernel, Q: Query, R: Remote>(
    g: Region,
    ray: &Ray,
    q: &mut Q,
    start: Start,
    remote: &mut R,
) -> Option<RawHit> {
    let r = &RayPre::new(ray.origin, ray.dir, ray.tmin, ray.tmax, g.abs_max)?;
    if g.stack_need <= INLINE_STACK {
        let mut st = [const { std::mem::MaybeUninit::<u64>::uninit() }; INLINE_STACK];
        unsafe { traverse_with::<K, Q, R>(g, r, q, st.as_mut_ptr() as *mut u64, start, remote) }
    } else {
        unsafe { traverse_deep::<K, Q, R>(g, r, q, start, remote) }
    }
}

/// Heap-stack variant for pathologically deep trees (kept out of line).
///
/// # Safety
/// As for [`traverse_region`].
#[inline(never)]
unsafe fn traverse_deep<K: Kernel, Q: Query, R: Remote>(
    g: Region,
    r: &RayPre,
    q: &mut Q,
    start: Start,
    remote: &mut R,
) -> Option<RawHit> {
    let mut st = vec![0u64; g.stack_need];
    unsafe { traverse_with::<K, Q, R>(g, r, q, st.as_mut_ptr(), start, remote) }
}

/// Compare-exchange so that `a >= b` afterwards.
#[inline(always)]
fn cx(a: &mut u64, b: &mut u64) {
    let (x, y) = (*a, *b);
    *a = x.max(y);
    *b = x.min(y);
}

/// Choose the next node among the `nk` hit children in `k` and push the others.
/// Closest hit: nearest entry next, the others pushed so the nearest is popped first.
/// Any hit: farthest exit next, the others in slot order; measured on set-B rays (from
/// surfaces), this visits ~20 % fewer nodes than nearest-entry-first (farthest exit
/// picks the child whose box the ray crosses furthest, the most likely to occlude).
/// Returns the next entry, 0 if none.
///
/// # Safety
/// `st` must have room for `sp + 8` entries.
#[inline(always)]
unsafe fn order<Q: Query>(k: &mut [u64; 8], nk: usize, st: *mut u64, sp: &mut usize) -> u64 {
    if nk == 0 {
        return 0;
    }
    if Q::ANY_HIT {
        if nk > 1 {
            let mut m = 0;
            for i in 1..nk {
                if k[i] > k[m] {
                    m = i;
                }
            }
            k.swap(m, nk - 1);
            for (i, &e) in k[..nk - 1].iter().enumerate() {
                unsafe { st.add(*sp + i).write(e) };
            }
        }
    } else {
        if nk <= 4 {
            // Sorting network, descending; the zero padding stays at the end. Written
            // straight to the stack (scalar stores: a vector reload of just-stored
            // scalars would stall on store forwarding).
            let [mut a, mut b, mut c, mut d] = [k[0], k[1], k[2], k[3]];
            cx(&mut a, &mut b);
            cx(&mut c, &mut d);
            cx(&mut a, &mut c);
            cx(&mut b, &mut d);
            cx(&mut b, &mut c);
            unsafe {
                let p = st.add(*sp);
                p.write(a);
                p.add(1).write(b);
                p.add(2).write(c);
            }
            *sp += nk - 1;
            return [a, b, c, d][nk - 1];
        } else {
            for i in 1..nk {
                let e = k[i];
                let mut j = i;
                while j > 0 && k[j - 1] < e {
                    k[j] = k[j - 1];
                    j -= 1;
                }
                k[j] = e;
            }
        }
        // Unconditional write (the stack has slack); only `sp` advances.
        unsafe { std::ptr::copy_nonoverlapping(k.as_ptr(), st.add(*sp), 8) };
    }
    *sp += nk - 1;
    k[nk - 1]
}

#[inline(always)]
unsafe fn traverse_with<K: Kernel, Q: Query, R: Remote>(
    g: Region,
    r: &RayPre,
    q: &mut Q,
    st: *mut u64,
    start: Start,
    remote: &mut R,
) -> Option<RawHit> {
    let rk = unsafe { K::setup(r) };
    // The current region (only ever changed when `R::MULTI`): biased pointers and the
    // node references it holds.
    let mut nodes = g.nodes.wrapping_sub(g.lo as usize);
    // Node at reference `r` (= index * NODE_UNITS); only dereferenced in range.
    #[inline(always)]
    fn at(nodes: *const BvhNode, r: u32) -> *const BvhNode {
        (nodes as *const u64).wrapping_add(r as usize) as *const BvhNode
    }
    let mut blocks = g.blocks.wrapping_sub(g.block_base as usize);
    let (mut lo_ref, mut hi_ref) = (g.lo * NODE_UNITS, g.hi * NODE_UNITS);
    let mut region = g.lo;
    let mut sp = 0usize;
    // `t <= best_t` is the candidate test, so start just below tmax (exclusive bound).
    // Ties on equal t go to the smaller prim id; real prims are < u32::MAX.
    let mut best_t = start.best_t;
    // Integer form of `best_t` for culling stack entries: `entry_key <= best_key` iff
    // `t <= best_t` (with -0 mapped to +0 so that the two zeros compare equal).
    let cull_key = |t: f32| sort_key(if t == 0.0 { 0.0 } else { t });
    let mut best_key = cull_key(best_t);
    let mut best_prim = start.best_prim;
    let mut best: Option<RawHit> = None;
    let mut cur = start.node * NODE_UNITS;
    let mut tt = [0f32; 8];
    let mut h = NodeHits {
        kids: [0; 8],
        nk: 0,
        tri_mask: 0,
    };
    loop {
        if R::MULTI && (cur < lo_ref || cur >= hi_ref) {
            // A child kept because another resident region holds it: enter that region.
            match remote.region(cur / NODE_UNITS) {
                Some(g2) => {
                    nodes = g2.nodes.wrapping_sub(g2.lo as usize);
                    blocks = g2.blocks.wrapping_sub(g2.block_base as usize);
                    (lo_ref, hi_ref) = (g2.lo * NODE_UNITS, g2.hi * NODE_UNITS);
                    region = g2.lo;
                }
                None => {
                    // Not resident after all: visited elsewhere, conservatively from 0.
                    remote.push(cur / NODE_UNITS, 0.0);
                    match unsafe { pop(st, &mut sp, best_key) } {
                        Some(n) => {
                            cur = n;
                            continue;
                        }
                        None => return best,
                    }
                }
            }
        }
        // SAFETY: node indices were validated by finish_storage (or the part's `new`),
        // and `cur` lies in the current region.
        let node = unsafe { &*at(nodes, cur) };
        if Q::ANY_HIT {
            unsafe { K::node::<true>(node, &rk, best_t, &mut h) };
        } else {
            unsafe { K::node::<false>(node, &rk, best_t, &mut h) };
        }
        let mut nk = h.nk as usize;
        if R::PARTIAL && nk != 0 {
            // Children outside the region are visited elsewhere: hand them over with
            // their entry distance (any-hit queries key by exit, so pass 0: they are
            // culled by tmax only, which they already passed).
            let mut kept = 0;
            for i in 0..nk {
                let e = h.kids[i];
                let nref = e as u32;
                if (nref < lo_ref || nref >= hi_ref)
                    && !(R::MULTI && remote.region(nref / NODE_UNITS).is_some())
                {
                    let t = if Q::ANY_HIT {
                        0.0
                    } else {
                        key_t((e >> 32) as u32)
                    };
                    remote.push(nref / NODE_UNITS, t);
                } else {
                    h.kids[kept] = e;
                    kept += 1;
                }
            }
            for k in &mut h.kids[kept..nk] {
                *k = 0;
            }
            nk = kept;
        }
        let mut tri_mask = h.tri_mask;
        if tri_mask != 0 {
            let b0 = blocks.wrapping_add(node.tri_block_base as usize) as *const u8;
            K::prefetch_block(b0);
            if tri_mask > 0xff {
                K::prefetch_block(b0.wrapping_add(320));
                if tri_mask > 0xffff {
                    K::prefetch_block(b0.wrapping_add(640));
                }
            }
        }
        // Kids beyond `nk` are 0 (the root: always cached), so prefetching a fixed
        // number of entries needs no loop. Ordering comes before the leaf tests so the
        // next node's load overlaps them.
        let mut next_e = 0;
        if nk != 0 {
            // (A child in another region gives a stray address: prefetches never fault.)
            for &k in &h.kids[..4] {
                K::prefetch(at(nodes, k as u32) as *const u8);
            }
            if nk > 4 {
                for &k in &h.kids[4..] {
                    K::prefetch(at(nodes, k as u32) as *const u8);
                }
            }
            next_e = unsafe { order::<Q>(&mut h.kids, nk, st, &mut sp) };
        }

        if tri_mask != 0 {
            let mut g = 0u32;
            while tri_mask != 0 {
                let lanes = tri_mask & 0xff;
                tri_mask >>= 8;
                if lanes != 0 {
                    let bi = node.tri_block_base + g;
                    // SAFETY: leaf ranges were validated against the block count.
                    let b = unsafe { &*blocks.wrapping_add(bi as usize) };
                    let mut ok = unsafe { K::block(b, &rk, best_t, lanes, &mut tt) } & lanes;
                    if ok != 0 {
                        if Q::ANY_HIT && !Q::FILTERED {
                            let lane = ok.trailing_zeros();
                            return Some(RawHit {
                                t: tt[lane as usize],
                                block: bi,
                                lane,
                                region,
                            });
                        }
                        if !Q::FILTERED {
                            while ok != 0 {
                                let lane = ok.trailing_zeros();
                                ok &= ok - 1;
                                let t = tt[lane as usize];
                                let p = b.prim[lane as usize];
                                if t < best_t || (t == best_t && p < best_prim) {
                                    best_t = t;
                                    best_key = cull_key(t);
                                    best_prim = p;
                                    best = Some(RawHit {
                                        t,
                                        block: bi,
                                        lane,
                                        region,
                                    });
                                }
                            }
                        } else {
                            // Candidates in ascending (t, prim) order until one is accepted.
                            loop {
                                let mut pick = u32::MAX;
                                let mut pt = f32::INFINITY;
                                let mut pp = u32::MAX;
                                let mut m = ok;
                                while m != 0 {
                                    let lane = m.trailing_zeros();
                                    m &= m - 1;
                                    let t = tt[lane as usize];
                                    let p = b.prim[lane as usize];
                                    let better_than_best =
                                        t < best_t || (t == best_t && p < best_prim);
                                    if better_than_best
                                        && (pick == u32::MAX || t < pt || (t == pt && p < pp))
                                    {
                                        pick = lane;
                                        pt = t;
                                        pp = p;
                                    }
                                }
                                if pick == u32::MAX {
                                    break;
                                }
                                ok &= !(1 << pick);
                                let (u, v) = tri_uv(&b.tri(pick as usize), r.o, r.d);
                                if q.accept(pp, u, v) {
                                    let hit = RawHit {
                                        t: pt,
                                        block: bi,
                                        lane: pick,
                                        region,
                                    };
                                    if Q::ANY_HIT {
                                        return Some(hit);
                                    }
                                    best_t = pt;
                                    best_key = cull_key(pt);
                                    best_prim = pp;
                                    best = Some(hit);
                                    break;
                                }
                            }
                        }
                    }
                }
                g += 1;
            }
        }

        let next = if next_e != 0 && (next_e >> 32) as u32 <= best_key {
            Some(next_e as u32)
        } else {
            None
        };
        cur = match next {
            Some(n) => n,
            None => match unsafe { pop(st, &mut sp, best_key) } {
                Some(n) => n,
                None => return best,
            },
        };
    }
}

/// The next stacked node whose entry key is within `best_key`, if any.
///
/// # Safety
/// `st[..sp]` must be initialised.
#[inline(always)]
unsafe fn pop(st: *mut u64, sp: &mut usize, best_key: u32) -> Option<u32> {
    while *sp != 0 {
        *sp -= 1;
        let e = unsafe { st.add(*sp).read() };
        if (e >> 32) as u32 <= best_key {
            return Some(e as u32);
        }
    }
    None
}
