//! The sample generator. Every random number in a render is a pure function of
//! (pixel, sample index, dimension, seed): this is what makes images independent of the
//! thread count, and what lets a distributed render (which moves a path between
//! machines mid-flight) reproduce the single-process image.
//!
//! Samples are a scrambled Sobol' (0,2)-sequence per pixel, padded across dimensions by
//! hashing, with hash-based nested uniform (Owen) scrambling of each coordinate and a
//! per-dimension shuffle of the sample index (Burley, "Practical Hash-based Owen
//! Scrambling", JCGT 2020). Each pixel's first 2^k samples are therefore stratified in
//! every 2D projection used by the path tracer.

use crate::math::hash::{hash_words, mix64};
use glam::{UVec2, Vec2};

/// One path's stream of sample values.
#[derive(Clone, Debug)]
pub struct Sampler {
    pixel_seed: u64,
    /// The sample index, bit-reversed (the form the scrambling of every dimension
    /// starts from).
    index_rev: u32,
    dim: u32,
}

const ONE_MINUS_EPSILON: f32 = 1.0 - f32::EPSILON / 2.0;

#[inline]
fn laine_karras(mut x: u32, seed: u32) -> u32 {
    x = x.wrapping_add(seed);
    x ^= x.wrapping_mul(0x6c50_b47c);
    x ^= x.wrapping_mul(0xb82f_1e52);
    x ^= x.wrapping_mul(0xc7af_e638);
    x ^= x.wrapping_mul(0x8d22_f6e6);
    x
}

/// Column `j` of the generator matrix of the second Sobol' dimension: `v_0 = 2^31`,
/// `v_{j+1} = v_j ^ (v_j >> 1)`.
const fn sobol_dim1_column(j: u32) -> u32 {
    let mut v = 1u32 << 31;
    let mut k = 0;
    while k < j {
        v ^= v >> 1;
        k += 1;
    }
    v
}

/// The second dimension's value, bit-reversed (the form its scramble starts from), of
/// every byte at each of the index's four byte positions: the dimension is linear over
/// GF(2) (the XOR of the columns of the index's set bits), so the value of an index is
/// the XOR of its four bytes' entries.
const SOBOL_DIM1_BYTES: [[u32; 256]; 4] = {
    let mut t = [[0u32; 256]; 4];
    let mut pos = 0;
    while pos < 4 {
        let mut b = 0;
        while b < 256 {
            let mut r = 0u32;
            let mut j = 0;
            while j < 8 {
                if b & (1 << j) != 0 {
                    r ^= sobol_dim1_column(pos as u32 * 8 + j).reverse_bits();
                }
                j += 1;
            }
            t[pos][b] = r;
            b += 1;
        }
        pos += 1;
    }
    t
};

/// The second Sobol' dimension (the first is the bit-reversed index), bit-reversed:
/// four table lookups. (A loop over the index's bits took about 32 data-dependent
/// branches a call, a scrambled index having about half its bits set.)
#[inline]
fn sobol_dim1_reversed(i: u32) -> u32 {
    let t = &SOBOL_DIM1_BYTES;
    t[0][(i & 0xff) as usize]
        ^ t[1][((i >> 8) & 0xff) as usize]
        ^ t[2][((i >> 16) & 0xff) as usize]
        ^ t[3][(i >> 24) as usize]
}

#[inline]
fn to_unit(x: u32) -> f32 {
    ((x >> 8) as f32 * (1.0 / (1u32 << 24) as f32)).min(ONE_MINUS_EPSILON)
}

impl Sampler {
    /// The sampler for sample `index` of `pixel`, starting at dimension `dim`.
    pub fn new(pixel: UVec2, index: u32, seed: u64, dim: u32) -> Sampler {
        Sampler {
            pixel_seed: hash_words(&[pixel.x as u64, pixel.y as u64, seed]),
            index_rev: index.reverse_bits(),
            dim,
        }
    }

    /// The next dimension to be drawn (part of a path's state when it is suspended).
    pub fn dimension(&self) -> u32 {
        self.dim
    }

    fn dim_seed(&mut self) -> u64 {
        let s = mix64(self.pixel_seed ^ (self.dim as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15));
        self.dim += 1;
        s
    }

    /// The sample index shuffled for the dimension of seed `s` (a nested uniform
    /// scramble of the index, starting from its reversed bits).
    #[inline(always)]
    fn shuffled_index(&self, s: u64) -> u32 {
        laine_karras(self.index_rev, s as u32).reverse_bits()
    }

    /// One value in [0, 1).
    #[inline]
    pub fn get_1d(&mut self) -> f32 {
        let s = self.dim_seed();
        let idx = self.shuffled_index(s);
        // The first Sobol' dimension is the reversed index; its nested uniform scramble
        // reverses it back, scrambles and reverses again.
        to_unit(laine_karras(idx, (s >> 32) as u32).reverse_bits())
    }

    /// Two values in [0, 1)², stratified together.
    #[inline]
    pub fn get_2d(&mut self) -> Vec2 {
        let s = self.dim_seed();
        let idx = self.shuffled_index(s);
        let s2 = mix64(s);
        let x = laine_karras(idx, s2 as u32).reverse_bits();
        let y = laine_karras(sobol_dim1_reversed(idx), (s2 >> 32) as u32).reverse_bits();
        Vec2::new(to_unit(x), to_unit(y))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The second dimension by its definition, bit by bit.
    fn sobol_dim1_by_bits(mut i: u32) -> u32 {
        let mut r = 0u32;
        let mut v = 1u32 << 31;
        while i != 0 {
            if i & 1 != 0 {
                r ^= v;
            }
            i >>= 1;
            v ^= v >> 1;
        }
        r
    }

    fn nested_uniform_scramble(x: u32, seed: u32) -> u32 {
        laine_karras(x.reverse_bits(), seed).reverse_bits()
    }

    /// Burley's construction as written in the paper: scramble the index, take Sobol'
    /// dimensions 0 and 1 of it, scramble each.
    fn by_definition(pixel: UVec2, index: u32, seed: u64, dim: u32) -> (f32, Vec2) {
        let mut s = Sampler::new(pixel, index, seed, dim);
        let d = s.dim_seed();
        let idx = nested_uniform_scramble(index, d as u32);
        let one = to_unit(nested_uniform_scramble(
            idx.reverse_bits(),
            (d >> 32) as u32,
        ));
        let d2 = mix64(d);
        let x = nested_uniform_scramble(idx.reverse_bits(), d2 as u32);
        let y = nested_uniform_scramble(sobol_dim1_by_bits(idx), (d2 >> 32) as u32);
        (one, Vec2::new(to_unit(x), to_unit(y)))
    }

    #[test]
    fn values_are_those_of_the_construction_bit_for_bit() {
        for i in 0..4096u32 {
            let (p, dim) = (UVec2::new(i % 37, i / 37), i % 11);
            let index = i.wrapping_mul(2_654_435_761) >> (i % 32);
            let (one, two) = by_definition(p, index, 5, dim);
            assert_eq!(
                Sampler::new(p, index, 5, dim).get_1d().to_bits(),
                one.to_bits()
            );
            let got = Sampler::new(p, index, 5, dim).get_2d();
            assert_eq!(
                (got.x.to_bits(), got.y.to_bits()),
                (two.x.to_bits(), two.y.to_bits())
            );
        }
    }

    #[test]
    fn the_table_driven_second_dimension_is_the_sobol_dimension() {
        let mut x = 0x1234_5678u32;
        for i in (0..70_000u32).chain([u32::MAX, 1 << 31, 0x8000_0001]) {
            let by_bits = sobol_dim1_by_bits(i).reverse_bits();
            assert_eq!(sobol_dim1_reversed(i), by_bits, "index {i}");
            x = x.wrapping_mul(747_796_405).wrapping_add(2_891_336_453);
            let by_bits = sobol_dim1_by_bits(x).reverse_bits();
            assert_eq!(sobol_dim1_reversed(x), by_bits, "index {x}");
        }
    }

    #[test]
    fn deterministic_and_in_range() {
        let a: Vec<f32> = {
            let mut s = Sampler::new(UVec2::new(3, 7), 5, 0, 0);
            (0..10).map(|_| s.get_1d()).collect()
        };
        let b: Vec<f32> = {
            let mut s = Sampler::new(UVec2::new(3, 7), 5, 0, 0);
            (0..10).map(|_| s.get_1d()).collect()
        };
        assert_eq!(a, b);
        assert!(a.iter().all(|v| (0.0..1.0).contains(v)));
        let mut c = Sampler::new(UVec2::new(3, 8), 5, 0, 0);
        assert_ne!(a[0], c.get_1d());
    }

    #[test]
    fn two_d_points_are_stratified() {
        // 64 samples of one pixel: every 8x8 cell of the square holds exactly one point,
        // the (0,2)-net property that makes low sample counts converge fast.
        for dim in 0..4 {
            let mut cells = [0u32; 64];
            for i in 0..64 {
                let mut s = Sampler::new(UVec2::new(11, 13), i, 0, dim);
                let p = s.get_2d();
                let cx = (p.x * 8.0) as usize;
                let cy = (p.y * 8.0) as usize;
                cells[cy * 8 + cx] += 1;
            }
            assert!(cells.iter().all(|&c| c == 1), "dim {dim}: {cells:?}");
        }
        // And 1D values are stratified too.
        let mut bins = [0u32; 64];
        for i in 0..64 {
            let mut s = Sampler::new(UVec2::new(1, 2), i, 9, 3);
            bins[(s.get_1d() * 64.0) as usize] += 1;
        }
        assert!(bins.iter().all(|&c| c == 1), "{bins:?}");
    }
}
