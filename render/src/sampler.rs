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
    index: u32,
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

#[inline]
fn nested_uniform_scramble(x: u32, seed: u32) -> u32 {
    laine_karras(x.reverse_bits(), seed).reverse_bits()
}

/// The second Sobol' dimension (the first is the bit-reversed index).
#[inline]
fn sobol_dim1(mut i: u32) -> u32 {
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

#[inline]
fn to_unit(x: u32) -> f32 {
    ((x >> 8) as f32 * (1.0 / (1u32 << 24) as f32)).min(ONE_MINUS_EPSILON)
}

impl Sampler {
    /// The sampler for sample `index` of `pixel`, starting at dimension `dim`.
    pub fn new(pixel: UVec2, index: u32, seed: u64, dim: u32) -> Sampler {
        Sampler {
            pixel_seed: hash_words(&[pixel.x as u64, pixel.y as u64, seed]),
            index,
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

    /// One value in [0, 1).
    #[inline]
    pub fn get_1d(&mut self) -> f32 {
        let s = self.dim_seed();
        let idx = nested_uniform_scramble(self.index, s as u32);
        to_unit(nested_uniform_scramble(
            idx.reverse_bits(),
            (s >> 32) as u32,
        ))
    }

    /// Two values in [0, 1)², stratified together.
    #[inline]
    pub fn get_2d(&mut self) -> Vec2 {
        let s = self.dim_seed();
        let idx = nested_uniform_scramble(self.index, s as u32);
        let s2 = mix64(s);
        let x = nested_uniform_scramble(idx.reverse_bits(), s2 as u32);
        let y = nested_uniform_scramble(sobol_dim1(idx), (s2 >> 32) as u32);
        Vec2::new(to_unit(x), to_unit(y))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
