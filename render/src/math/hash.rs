//! Integer hashing: the source of every random decision in the renderer, so that each
//! one is a pure function of its inputs (pixel, sample index, dimension, directions).

/// A 64-bit finaliser with good avalanche (the splitmix64 / murmur3 style mixer).
#[inline]
pub fn mix64(mut x: u64) -> u64 {
    x ^= x >> 31;
    x = x.wrapping_mul(0x7fb5_d329_728e_a185);
    x ^= x >> 27;
    x = x.wrapping_mul(0x81da_def4_bc2d_d44d);
    x ^= x >> 33;
    x
}

/// Hash a list of 64-bit words.
#[inline]
pub fn hash_words(words: &[u64]) -> u64 {
    let mut h = 0x9e37_79b9_7f4a_7c15u64;
    for &w in words {
        h = mix64(
            h ^ w
                .wrapping_add(0x9e37_79b9_7f4a_7c15)
                .wrapping_add(h << 6)
                .wrapping_add(h >> 2),
        );
    }
    h
}

/// Hash floats by their exact bit patterns, order-sensitively (used for decisions tied
/// to a point or direction: stochastic alpha, the choice in a mix material, the seeds of
/// the layered BSDF's random walks).
#[inline]
pub fn hash_floats(v: &[f32]) -> u64 {
    let mut h: u64 = 0x243f_6a88_85a3_08d3;
    for f in v {
        h = mix64(h ^ u64::from(f.to_bits())).wrapping_add(0x9e37_79b9_7f4a_7c15);
    }
    mix64(h)
}

/// A uniform float in [0, 1) from a hash.
#[inline]
pub fn hash_to_unit(h: u64) -> f32 {
    ((h >> 40) as f32) * (1.0 / (1u64 << 24) as f32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn float_hash_depends_on_every_value_and_order() {
        let a = hash_floats(&[0.1, 0.2, 0.3]);
        assert_eq!(a, hash_floats(&[0.1, 0.2, 0.3]));
        assert_ne!(a, hash_floats(&[0.1, 0.2, 0.30001]));
        assert_ne!(a, hash_floats(&[0.2, 0.1, 0.3]));
        assert_ne!(hash_floats(&[0.0]), hash_floats(&[-0.0]));
    }

    #[test]
    fn hashes_differ_and_units_are_in_range() {
        let a = hash_words(&[1, 2, 3]);
        let b = hash_words(&[1, 2, 4]);
        let c = hash_words(&[3, 2, 1]);
        assert_ne!(a, b);
        assert_ne!(a, c);
        let mut sum = 0.0;
        for i in 0..10000u64 {
            let u = hash_to_unit(mix64(i));
            assert!((0.0..1.0).contains(&u));
            sum += u as f64;
        }
        assert!((sum / 10000.0 - 0.5).abs() < 0.02);
    }
}
