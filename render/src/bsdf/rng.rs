//! Small deterministic random numbers for the stochastic layered BxDF.
//!
//! pbrt-v4's `LayeredBxDF` evaluates `f()`, `pdf()` and `sample_f()` by random walks
//! whose random numbers come from a PCG32 seeded by a hash of the call's arguments, so
//! that each call is a deterministic function of its inputs. We do the same with our own
//! PCG32 (O'Neill's published "XSH RR" output function) seeded by
//! [`crate::math::hash::hash_floats`]; the
//! streams differ from pbrt's (which hashes with MurmurHash64A and the `--seed` option),
//! so images match pbrt's in expectation, not noise pattern.

/// The largest `f32` below one; uniform samples are clamped to it so `[0, 1)` holds.
pub const ONE_MINUS_EPSILON: f32 = 1.0 - f32::EPSILON / 2.0;

const PCG_MULT: u64 = 0x5851_f42d_4c95_7f2d;

/// Permuted congruential generator (32-bit output, 64-bit state), used because it is
/// tiny, fast and statistically good, and lets a random walk be replayed exactly.
#[derive(Clone, Debug)]
pub struct Pcg32 {
    state: u64,
    inc: u64,
}

impl Pcg32 {
    /// Starts stream `seq_index` at position `offset` (the standard PCG seeding, which
    /// pbrt's `RNG(seqIndex, offset)` also uses).
    pub fn new(seq_index: u64, offset: u64) -> Self {
        let mut rng = Pcg32 {
            state: 0,
            inc: (seq_index << 1) | 1,
        };
        rng.next_u32();
        rng.state = rng.state.wrapping_add(offset);
        rng.next_u32();
        rng
    }

    /// Next 32 random bits.
    pub fn next_u32(&mut self) -> u32 {
        let old = self.state;
        self.state = old.wrapping_mul(PCG_MULT).wrapping_add(self.inc);
        let xorshifted = (((old >> 18) ^ old) >> 27) as u32;
        let rot = (old >> 59) as u32;
        xorshifted.rotate_right(rot)
    }

    /// Uniform float in `[0, 1)`.
    pub fn uniform(&mut self) -> f32 {
        (self.next_u32() as f32 * (1.0 / 4_294_967_296.0)).min(ONE_MINUS_EPSILON)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pcg32_matches_reference_stream() {
        // Reference output of O'Neill's pcg32-demo (pcg32_srandom_r(rng, 42, 54)).
        let mut rng = Pcg32::new(54, 42);
        let expect = [
            0xa15c_02b7u32,
            0x7b47_f409,
            0xba1d_3330,
            0x83d2_f293,
            0xbfa4_784b,
        ];
        for e in expect {
            assert_eq!(rng.next_u32(), e);
        }
    }

    #[test]
    fn uniform_is_in_unit_interval_and_roughly_uniform() {
        let mut rng = Pcg32::new(1, 2);
        let n = 100_000;
        let mut sum = 0.0f64;
        for _ in 0..n {
            let u = rng.uniform();
            assert!((0.0..1.0).contains(&u));
            sum += f64::from(u);
        }
        // Mean of U(0,1) has std error 1/sqrt(12 n) ~ 9e-4; 5 sigma bound.
        assert!((sum / f64::from(n) - 0.5).abs() < 5.0 * 9.2e-4);
    }
}
