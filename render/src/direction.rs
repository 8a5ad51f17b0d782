//! Ray directions on a 32-bit octahedral grid (two 16-bit coordinates of the unit
//! octahedron, Meyer et al. 2010 / Cigolle et al. 2014).
//!
//! The path tracer snaps every bounce direction it samples to this grid, in the single
//! process and in the distributed workers alike, so a ray in flight carries its
//! direction as 4 bytes instead of 12 and is still continued bit-exactly: the
//! distributed image stays equal to the single-process one. The grid is at most
//! 6.5e-5 radians off the sampled direction, far below the width of any sampled lobe;
//! the path's throughput is the sample's. Camera rays are not snapped (there the error
//! would be a tenth of a pixel at 1080p): they travel as pixel and sample instead.

use glam::Vec3;

const SCALE: f32 = 65535.0;

/// Sign that is +1 for +0.0 (unlike `f32::signum` for -0.0): the fold must be the same
/// function of a code wherever it runs.
fn sign(v: f32) -> f32 {
    if v >= 0.0 { 1.0 } else { -1.0 }
}

/// The grid code nearest to unit direction `d` (not necessarily normalised).
pub fn encode(d: Vec3) -> u32 {
    let l1 = d.x.abs() + d.y.abs() + d.z.abs();
    let (mut x, mut y) = (d.x / l1, d.y / l1);
    if d.z < 0.0 {
        (x, y) = ((1.0 - y.abs()) * sign(x), (1.0 - x.abs()) * sign(y));
    }
    let q = |v: f32| round_grid((v.clamp(-1.0, 1.0) * 0.5 + 0.5) * SCALE);
    q(x) | (q(y) << 16)
}

/// `v.round() as u32` for `v` in `[0, 65535]` or NaN (which gives 0, as the cast does),
/// without the call to `roundf` that the baseline x86-64 target makes for `round`:
/// below 2^23 the fraction `v - trunc(v)` is exact, so the comparison is exact.
#[inline(always)]
fn round_grid(v: f32) -> u32 {
    let i = v as u32;
    i + u32::from(v - i as f32 >= 0.5)
}

/// The unit direction of grid code `c`.
pub fn decode(c: u32) -> Vec3 {
    let x = (c & 0xffff) as f32 / SCALE * 2.0 - 1.0;
    let y = (c >> 16) as f32 / SCALE * 2.0 - 1.0;
    let z = 1.0 - x.abs() - y.abs();
    let (x, y) = if z < 0.0 {
        ((1.0 - y.abs()) * sign(x), (1.0 - x.abs()) * sign(y))
    } else {
        (x, y)
    };
    Vec3::new(x, y, z).normalize()
}

/// `d` snapped to the grid: what the path tracer spawns rays along. A zero or
/// non-finite vector is returned as it is (the tracer rejects it elsewhere).
pub fn snap(d: Vec3) -> Vec3 {
    if !d.is_finite() || d == Vec3::ZERO {
        return d;
    }
    let c = encode(d);
    let s = decode(c);
    if encode(s) == c {
        return s;
    }
    // Rare (near the fold of the octahedron): a neighbouring code whose direction
    // encodes to that code again, so that every snapped direction travels in 4 bytes
    // and [`exact_code`] needs one encode and one decode.
    neighbours(c)
        .map(|n| (n, decode(n)))
        .find(|&(n, s)| encode(s) == n)
        .map_or(s, |(_, s)| s)
}

/// The up to eight codes next to `c` on the grid.
fn neighbours(c: u32) -> impl Iterator<Item = u32> {
    let (x, y) = ((c & 0xffff) as i32, (c >> 16) as i32);
    const STEPS: [(i32, i32); 8] = [
        (-1, 0),
        (1, 0),
        (0, -1),
        (0, 1),
        (-1, -1),
        (1, 1),
        (-1, 1),
        (1, -1),
    ];
    STEPS
        .into_iter()
        .map(move |(dx, dy)| (x + dx, y + dy))
        .filter(|(nx, ny)| (0..=0xffff).contains(nx) && (0..=0xffff).contains(ny))
        .map(|(nx, ny)| nx as u32 | ((ny as u32) << 16))
}

/// The code whose direction is exactly `d`, bit for bit, if there is one (every
/// snapped direction has one): what the wire form sends instead of three floats.
pub fn exact_code(d: Vec3) -> Option<u32> {
    if !d.is_finite() || d == Vec3::ZERO {
        return None;
    }
    let c = encode(d);
    (decode(c).to_array().map(f32::to_bits) == d.to_array().map(f32::to_bits)).then_some(c)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dirs(n: usize) -> impl Iterator<Item = Vec3> {
        let mut s = 0x9e3779b97f4a7c15u64;
        let mut next = move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 40) as f32 / (1u64 << 24) as f32
        };
        (0..n).map(move |_| {
            let z = 2.0 * next() - 1.0;
            let phi = std::f32::consts::TAU * next();
            let r = (1.0 - z * z).max(0.0).sqrt();
            Vec3::new(r * phi.cos(), r * phi.sin(), z)
        })
    }

    #[test]
    fn snapped_directions_are_close_and_have_an_exact_code() {
        let mut worst = 0.0f32;
        let mut missing = 0;
        for d in dirs(1_000_000) {
            let s = snap(d);
            assert!((s.length() - 1.0).abs() < 1e-6);
            // The chord, not acos of the dot product (which f32 cannot resolve here).
            worst = worst.max((s - d).length());
            match exact_code(s) {
                Some(c) => assert_eq!(decode(c), s),
                None => missing += 1,
            }
            assert_eq!(snap(s), s, "snapping is idempotent for {d}");
        }
        assert!(worst < 6.5e-5, "grid error {worst} rad");
        assert_eq!(missing, 0);
    }

    #[test]
    fn grid_rounding_equals_round_at_every_half_and_its_neighbours() {
        let mut checked = 0;
        for k in 0..=2 * 65535u32 {
            let h = k as f32 * 0.5;
            let mut v = h;
            for _ in 0..3 {
                v = v.next_down();
            }
            for _ in 0..7 {
                if (0.0..=65535.0).contains(&v) {
                    assert_eq!(round_grid(v), v.round() as u32, "{v}");
                    checked += 1;
                }
                v = v.next_up();
            }
        }
        assert!(checked > 900_000);
        assert_eq!(round_grid(f32::NAN), f32::NAN.round() as u32);
        assert_eq!(round_grid(-0.0), 0);
    }

    #[test]
    fn axes_poles_and_degenerate_vectors() {
        for d in [
            Vec3::X,
            Vec3::NEG_X,
            Vec3::Y,
            Vec3::NEG_Y,
            Vec3::Z,
            Vec3::NEG_Z,
        ] {
            assert!(snap(d).dot(d) > 1.0 - 1e-6, "{d}");
            assert!(exact_code(snap(d)).is_some(), "{d}");
        }
        assert_eq!(snap(Vec3::ZERO), Vec3::ZERO);
        assert!(snap(Vec3::splat(f32::NAN)).is_nan());
        assert_eq!(exact_code(Vec3::ZERO), None);
        // An unsnapped direction has no exact code (almost surely) and travels as floats.
        assert_eq!(exact_code(Vec3::new(0.3, 0.4, 0.5).normalize()), None);
    }
}
