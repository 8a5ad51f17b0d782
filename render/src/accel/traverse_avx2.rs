//! AVX2 + FMA (+ BMI1/2, POPCNT, LZCNT: all present on every AVX2 CPU) kernel: one
//! 8-wide box test per node, child compaction with lookup tables, and one 8-wide
//! Möller–Trumbore test per triangle block. Selected at run time
//! (`is_x86_feature_detected!`), never by compile-time target flags.
//!
//! AVX-512 is deliberately not used: nodes are 8 wide, so 16 lanes would need two rays
//! or two nodes per instruction. AVX-512VL on 8 lanes could drop the per-node
//! broadcasts (embedded broadcast) and the compaction tables (`vcompress`, mask
//! registers), maybe 10 % of the compute, but nothing of the memory latency that
//! dominates incoherent rays, at the cost of a third kernel.

use std::arch::x86_64::*;

use super::Ray;
use super::traverse::{
    COMPRESS_LUT, Kernel, NODE_UNITS, NodeHits, PREFIX_LUT, Query, RawHit, RayPre, Region, Remote,
    Start, traverse, traverse_region,
};
use super::tri_bvh::{BvhNode, Storage, TriBlock};

/// AVX2 implementation of [`Kernel`].
pub(super) struct Avx2;

/// Per-ray registers of the AVX2 kernel.
pub(super) struct Avx2Ray {
    o4: __m128,
    inv4: __m128,
    pad4: __m128,
    o: [__m256; 3],
    d: [__m256; 3],
    tmin: __m256,
    /// Byte offsets in a node of the near / far quantised planes per axis.
    near: [usize; 3],
    far: [usize; 3],
}

/// Byte offset of `BvhNode::q` within the node.
const Q_OFFSET: usize = 32;

#[target_feature(enable = "avx2,fma,bmi1,bmi2,popcnt,lzcnt")]
#[inline]
unsafe fn setup_avx2(r: &RayPre) -> Avx2Ray {
    let near = [r.neg[0], 2 + r.neg[1], 4 + r.neg[2]];
    let b = |v: f32| _mm256_set1_ps(v);
    Avx2Ray {
        o4: _mm_setr_ps(r.o.x, r.o.y, r.o.z, 0.0),
        inv4: _mm_setr_ps(r.inv_d.x, r.inv_d.y, r.inv_d.z, 0.0),
        pad4: _mm_setr_ps(r.pad_t.x, r.pad_t.y, r.pad_t.z, 0.0),
        o: [b(r.o.x), b(r.o.y), b(r.o.z)],
        d: [b(r.d.x), b(r.d.y), b(r.d.z)],
        tmin: b(r.tmin),
        near: near.map(|k| Q_OFFSET + 8 * k),
        far: near.map(|k| Q_OFFSET + 8 * (k ^ 1)),
    }
}

/// 8 quantised planes at byte offset `off` of the node, as floats.
macro_rules! planes {
    ($pn:expr, $off:expr) => {
        _mm256_cvtepi32_ps(_mm256_cvtepu8_epi32(_mm_loadl_epi64(
            $pn.add($off) as *const __m128i
        )))
    };
}

#[target_feature(enable = "avx2,fma,bmi1,bmi2,popcnt,lzcnt")]
#[inline]
unsafe fn node_avx2<const EXIT_KEY: bool>(
    n: &BvhNode,
    rk: &Avx2Ray,
    best_t: f32,
    out: &mut NodeHits,
) {
    let pn = n as *const BvhNode as *const u8;
    unsafe {
        // p.xyz in lanes 0..3; lane 3 (e/imask bytes) is junk and never used.
        let head = _mm_loadu_ps(pn as *const f32);
        let eb = _mm_cvtepu8_epi32(_mm_cvtsi32_si128(
            (pn.add(12) as *const i32).read_unaligned(),
        ));
        let step = _mm_castsi128_ps(_mm_slli_epi32::<23>(eb));
        let s = _mm_mul_ps(step, rk.inv4);
        let off = _mm_mul_ps(_mm_sub_ps(head, rk.o4), rk.inv4);
        let noff = _mm256_castps128_ps256(_mm_sub_ps(off, rk.pad4));
        let foff = _mm256_castps128_ps256(_mm_add_ps(off, rk.pad4));
        let s = _mm256_castps128_ps256(s);
        let i1 = _mm256_set1_epi32(1);
        let i2 = _mm256_set1_epi32(2);
        let sx = _mm256_permutevar8x32_ps(s, _mm256_setzero_si256());
        let sy = _mm256_permutevar8x32_ps(s, i1);
        let sz = _mm256_permutevar8x32_ps(s, i2);
        let nx = _mm256_permutevar8x32_ps(noff, _mm256_setzero_si256());
        let ny = _mm256_permutevar8x32_ps(noff, i1);
        let nz = _mm256_permutevar8x32_ps(noff, i2);
        let fx = _mm256_permutevar8x32_ps(foff, _mm256_setzero_si256());
        let fy = _mm256_permutevar8x32_ps(foff, i1);
        let fz = _mm256_permutevar8x32_ps(foff, i2);

        let tnx = _mm256_fmadd_ps(planes!(pn, rk.near[0]), sx, nx);
        let tny = _mm256_fmadd_ps(planes!(pn, rk.near[1]), sy, ny);
        let tnz = _mm256_fmadd_ps(planes!(pn, rk.near[2]), sz, nz);
        let tfx = _mm256_fmadd_ps(planes!(pn, rk.far[0]), sx, fx);
        let tfy = _mm256_fmadd_ps(planes!(pn, rk.far[1]), sy, fy);
        let tfz = _mm256_fmadd_ps(planes!(pn, rk.far[2]), sz, fz);
        // Same operand order as the scalar kernel's vmax/vmin chains.
        let t0 = _mm256_max_ps(_mm256_max_ps(_mm256_max_ps(tnx, tny), tnz), rk.tmin);
        let t1 = _mm256_min_ps(
            _mm256_min_ps(_mm256_min_ps(tfx, tfy), tfz),
            _mm256_set1_ps(best_t),
        );
        let hit = _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_LE_OQ>(t0, t1)) as u32;
        let meta8 = _mm_loadl_epi64(pn.add(24) as *const __m128i);
        let empty = _mm_movemask_epi8(_mm_cmpeq_epi8(meta8, _mm_setzero_si128())) as u32;
        let hit = hit & !empty & 0xff;
        let imask = n.imask as u32;
        let inner = hit & imask;
        let leaves = hit & !imask;

        // Internal children: node index = child_base + (internal slots below) (as
        // references, times NODE_UNITS), then
        // compacted to the front in slot order and packed with the sort key of t0.
        let pre = _mm256_cvtepu8_epi32(_mm_cvtsi64_si128(
            *PREFIX_LUT.get_unchecked(imask as usize) as i64,
        ));
        let idx = _mm256_add_epi32(pre, _mm256_set1_epi32((n.child_base * NODE_UNITS) as i32));
        let perm = _mm256_cvtepu8_epi32(_mm_cvtsi64_si128(
            *COMPRESS_LUT.get_unchecked(inner as usize) as i64,
        ));
        let kt = if EXIT_KEY { t1 } else { t0 };
        let kb = _mm256_castps_si256(_mm256_permutevar8x32_ps(kt, perm));
        let key = _mm256_xor_si256(
            kb,
            _mm256_or_si256(_mm256_srai_epi32::<31>(kb), _mm256_set1_epi32(i32::MIN)),
        );
        let nk = inner.count_ones();
        let valid = _mm256_cmpgt_epi32(
            _mm256_set1_epi32(nk as i32),
            _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7),
        );
        // Entries beyond nk must be 0 (see NodeHits).
        let key = _mm256_and_si256(key, valid);
        let kn = _mm256_and_si256(_mm256_permutevar8x32_epi32(idx, perm), valid);
        let lo = _mm256_unpacklo_epi32(kn, key);
        let hi = _mm256_unpackhi_epi32(kn, key);
        let kp = out.kids.as_mut_ptr() as *mut __m256i;
        _mm256_storeu_si256(kp, _mm256_permute2x128_si256::<0x20>(lo, hi));
        _mm256_storeu_si256(kp.add(1), _mm256_permute2x128_si256::<0x31>(lo, hi));
        out.nk = nk;

        // Leaf triangles: OR of (unary count << offset) over hit leaf slots.
        let meta = _mm256_cvtepu8_epi32(meta8);
        let bits = _mm256_sllv_epi32(
            _mm256_srli_epi32::<5>(meta),
            _mm256_and_si256(meta, _mm256_set1_epi32(31)),
        );
        let slot_bit = _mm256_setr_epi32(1, 2, 4, 8, 16, 32, 64, 128);
        let sel = _mm256_cmpeq_epi32(
            _mm256_and_si256(_mm256_set1_epi32(leaves as i32), slot_bit),
            slot_bit,
        );
        let x = _mm256_and_si256(bits, sel);
        let x = _mm256_or_si256(x, _mm256_permute2x128_si256::<1>(x, x));
        let x = _mm256_or_si256(x, _mm256_shuffle_epi32::<0x4e>(x));
        let x = _mm256_or_si256(x, _mm256_shuffle_epi32::<0xb1>(x));
        out.tri_mask = _mm256_cvtsi256_si32(x) as u32;
    }
}

#[target_feature(enable = "avx2,fma,bmi1,bmi2,popcnt,lzcnt")]
#[inline]
unsafe fn block_avx2(b: &TriBlock, rk: &Avx2Ray, best_t: f32, t: &mut [f32; 8]) -> u32 {
    let bp = b as *const TriBlock as *const f32;
    unsafe {
        let ld = |k: usize| _mm256_load_ps(bp.add(8 * k));
        let (v0x, v0y, v0z) = (ld(0), ld(1), ld(2));
        let (e1x, e1y, e1z) = (ld(3), ld(4), ld(5));
        let (e2x, e2y, e2z) = (ld(6), ld(7), ld(8));
        let [dx, dy, dz] = rk.d;
        let m = |a, b| _mm256_mul_ps(a, b);
        let cx = _mm256_sub_ps(v0x, rk.o[0]);
        let cy = _mm256_sub_ps(v0y, rk.o[1]);
        let cz = _mm256_sub_ps(v0z, rk.o[2]);
        // r = d x c, n = e1 x e2 (same operation order as tri_bvh::cross).
        let rx = _mm256_sub_ps(m(dy, cz), m(dz, cy));
        let ry = _mm256_sub_ps(m(dz, cx), m(dx, cz));
        let rz = _mm256_sub_ps(m(dx, cy), m(dy, cx));
        let nx = _mm256_sub_ps(m(e1y, e2z), m(e1z, e2y));
        let ny = _mm256_sub_ps(m(e1z, e2x), m(e1x, e2z));
        let nz = _mm256_sub_ps(m(e1x, e2y), m(e1y, e2x));
        let dot =
            |ax, ay, az, bx, by, bz| _mm256_add_ps(_mm256_add_ps(m(ax, bx), m(ay, by)), m(az, bz));
        let det = dot(nx, ny, nz, dx, dy, dz);
        let un = dot(rx, ry, rz, e2x, e2y, e2z);
        let vn = dot(rx, ry, rz, e1x, e1y, e1z);
        let tnum = dot(nx, ny, nz, cx, cy, cz);
        let signm = _mm256_set1_ps(-0.0);
        let sgn = _mm256_and_ps(det, signm);
        let u = _mm256_xor_ps(un, sgn);
        let v = _mm256_xor_ps(vn, sgn);
        let ad = _mm256_andnot_ps(signm, det);
        let zero = _mm256_setzero_ps();
        let tt = _mm256_div_ps(tnum, det);
        let ok = _mm256_and_ps(
            _mm256_and_ps(
                _mm256_cmp_ps::<_CMP_GE_OQ>(u, zero),
                _mm256_cmp_ps::<_CMP_GE_OQ>(v, zero),
            ),
            _mm256_and_ps(
                _mm256_cmp_ps::<_CMP_LE_OQ>(_mm256_add_ps(u, v), ad),
                _mm256_cmp_ps::<_CMP_NEQ_UQ>(det, zero),
            ),
        );
        let range = _mm256_and_ps(
            _mm256_cmp_ps::<_CMP_GT_OQ>(tt, rk.tmin),
            _mm256_cmp_ps::<_CMP_LE_OQ>(tt, _mm256_set1_ps(best_t)),
        );
        _mm256_storeu_ps(t.as_mut_ptr(), tt);
        _mm256_movemask_ps(_mm256_and_ps(ok, range)) as u32
    }
}

impl Kernel for Avx2 {
    type RayK = Avx2Ray;

    #[inline(always)]
    unsafe fn setup(r: &RayPre) -> Avx2Ray {
        unsafe { setup_avx2(r) }
    }

    #[inline(always)]
    unsafe fn node<const EXIT_KEY: bool>(
        n: &BvhNode,
        rk: &Avx2Ray,
        best_t: f32,
        out: &mut NodeHits,
    ) {
        unsafe { node_avx2::<EXIT_KEY>(n, rk, best_t, out) }
    }

    #[inline(always)]
    unsafe fn block(b: &TriBlock, rk: &Avx2Ray, best_t: f32, _lanes: u32, t: &mut [f32; 8]) -> u32 {
        unsafe { block_avx2(b, rk, best_t, t) }
    }

    #[inline(always)]
    fn prefetch(p: *const u8) {
        // SAFETY: prefetch never faults, whatever the address.
        unsafe {
            _mm_prefetch::<_MM_HINT_T0>(p as *const i8);
            _mm_prefetch::<_MM_HINT_T0>(p.wrapping_add(64) as *const i8);
        }
    }

    #[inline(always)]
    fn prefetch_block(p: *const u8) {
        // SAFETY: as above.
        unsafe {
            for k in 0..5 {
                _mm_prefetch::<_MM_HINT_T0>(p.wrapping_add(64 * k) as *const i8);
            }
        }
    }
}

/// Whether this CPU can run the AVX2 kernel.
pub(super) fn available() -> bool {
    is_x86_feature_detected!("avx2")
        && is_x86_feature_detected!("fma")
        && is_x86_feature_detected!("bmi1")
        && is_x86_feature_detected!("bmi2")
        && is_x86_feature_detected!("popcnt")
        && is_x86_feature_detected!("lzcnt")
}

/// Traversal entry point compiled with AVX2 + FMA.
///
/// # Safety
/// [`available`] must be true; `s` must be validated and non-empty.
#[target_feature(enable = "avx2,fma,bmi1,bmi2,popcnt,lzcnt")]
pub(super) unsafe fn run<Q: Query>(s: &Storage, ray: &Ray, q: &mut Q) -> Option<RawHit> {
    unsafe { traverse::<Avx2, Q>(s, ray, q) }
}

/// Partial traversal entry point compiled with AVX2 + FMA.
///
/// # Safety
/// [`available`] must be true; the region must be validated.
#[target_feature(enable = "avx2,fma,bmi1,bmi2,popcnt,lzcnt")]
pub(super) unsafe fn run_region<Q: Query, R: Remote>(
    g: Region,
    ray: &Ray,
    q: &mut Q,
    start: Start,
    remote: &mut R,
) -> Option<RawHit> {
    unsafe { traverse_region::<Avx2, Q, R>(g, ray, q, start, remote) }
}
