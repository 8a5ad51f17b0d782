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

/// Hash floats by their bit patterns (used for decisions tied to a point or direction,
/// like stochastic alpha and the choice in a mix material).
#[inline]
pub fn hash_floats(v: &[f32]) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for &f in v {
        h = mix64(h ^ f.to_bits() as u64);
    }
    h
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
