//! Portable scalar kernel: used on non-x86 targets and on x86 CPUs without AVX2/FMA.
//!
//! It mirrors the AVX2 kernel operation for operation (`mul_add` for the FMA of the box
//! test, the same comparison forms for min/max), so it returns bit-identical results.
//! `mul_add` is a hardware instruction on aarch64; on old x86 it is a (correct but slow)
//! libm call, which is acceptable for a fallback.

use super::traverse::{Kernel, NodeHits, RayPre, entry, tri_test};
use super::tri_bvh::{BvhNode, TriBlock};

/// Scalar implementation of [`Kernel`].
pub(super) struct Scalar;

/// Per-ray constants of the scalar kernel.
pub(super) struct ScalarRay {
    r: RayPre,
    /// Index into `BvhNode::q` of the near / far plane per axis.
    near: [usize; 3],
    far: [usize; 3],
}

/// `a > b ? a : b`, the semantics of `maxps(a, b)` for non-NaN inputs.
#[inline(always)]
fn vmax(a: f32, b: f32) -> f32 {
    if a > b { a } else { b }
}

/// `a < b ? a : b`, the semantics of `minps(a, b)` for non-NaN inputs.
#[inline(always)]
fn vmin(a: f32, b: f32) -> f32 {
    if a < b { a } else { b }
}

impl Kernel for Scalar {
    type RayK = ScalarRay;

    #[inline(always)]
    unsafe fn setup(r: &RayPre) -> ScalarRay {
        let near = [r.neg[0], 2 + r.neg[1], 4 + r.neg[2]];
        ScalarRay {
            r: *r,
            near,
            far: [near[0] ^ 1, near[1] ^ 1, near[2] ^ 1],
        }
    }

    #[inline(always)]
    unsafe fn node<const EXIT_KEY: bool>(
        n: &BvhNode,
        rk: &ScalarRay,
        best_t: f32,
        out: &mut NodeHits,
    ) {
        let r = &rk.r;
        let mut s = [0f32; 3];
        let mut noff = [0f32; 3];
        let mut foff = [0f32; 3];
        for a in 0..3 {
            let step = f32::from_bits((n.e[a] as u32) << 23);
            s[a] = step * r.inv_d[a];
            let off = (n.p[a] - r.o[a]) * r.inv_d[a];
            noff[a] = off - r.pad_t[a];
            foff[a] = off + r.pad_t[a];
        }
        let mut nk = 0usize;
        let mut tri_mask = 0u32;
        out.kids = [0; 8];
        let mut below = 0u32; // internal children in slots below `slot`
        for slot in 0..8 {
            let internal = n.imask & (1 << slot) != 0;
            let m = n.child_meta[slot] as u32;
            let tx = (n.q[rk.near[0]][slot] as f32).mul_add(s[0], noff[0]);
            let ty = (n.q[rk.near[1]][slot] as f32).mul_add(s[1], noff[1]);
            let tz = (n.q[rk.near[2]][slot] as f32).mul_add(s[2], noff[2]);
            let fx = (n.q[rk.far[0]][slot] as f32).mul_add(s[0], foff[0]);
            let fy = (n.q[rk.far[1]][slot] as f32).mul_add(s[1], foff[1]);
            let fz = (n.q[rk.far[2]][slot] as f32).mul_add(s[2], foff[2]);
            let t0 = vmax(vmax(vmax(tx, ty), tz), r.tmin);
            let t1 = vmin(vmin(vmin(fx, fy), fz), best_t);
            if t0 <= t1 && m != 0 {
                if internal {
                    out.kids[nk] = entry(if EXIT_KEY { t1 } else { t0 }, n.child_base + below);
                    nk += 1;
                } else {
                    tri_mask |= (m >> 5) << (m & 31);
                }
            }
            below += internal as u32;
        }
        out.nk = nk as u32;
        out.tri_mask = tri_mask;
    }

    #[inline(always)]
    unsafe fn block(
        b: &TriBlock,
        rk: &ScalarRay,
        best_t: f32,
        lanes: u32,
        t: &mut [f32; 8],
    ) -> u32 {
        let mut mask = 0u32;
        let mut todo = lanes;
        while todo != 0 {
            let lane = todo.trailing_zeros() as usize;
            todo &= todo - 1;
            let (tl, ok) = tri_test(&b.tri(lane), rk.r.o, rk.r.d);
            t[lane] = tl;
            if ok && tl > rk.r.tmin && tl <= best_t {
                mask |= 1 << lane;
            }
        }
        mask
    }

    #[inline(always)]
    fn prefetch(_p: *const u8) {}

    #[inline(always)]
    fn prefetch_block(_p: *const u8) {}
}
