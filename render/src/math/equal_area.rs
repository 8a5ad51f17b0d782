//! Equal-area octahedral square <-> sphere mapping (Clarberg 2008), with exactly the
//! conventions pbrt-v4 uses for `LightSource "infinite" "string filename"` environment
//! maps, so that env maps authored for pbrt-v4 line up.
//!
//! Conventions (derived from pbrt-v4 `EqualAreaSquareToSphere` / `EqualAreaSphereToSquare`):
//! * The square `[0,1]^2` is mapped to `[-1,1]^2` by `u = 2x - 1`, `v = 2y - 1`.
//! * The centre `(0.5, 0.5)` maps to `+z`; all four corners map to `-z`.
//! * The inscribed diamond `|u| + |v| = 1` is the equator `z = 0`; inside it is `z > 0`.
//! * `+x` of the direction follows `+u` and `+y` follows `+v`: `(1, 0.5) -> +x`,
//!   `(0, 0.5) -> -x`, `(0.5, 1) -> +y`, `(0.5, 0) -> -y`.
//! * In image terms (rows top first, `y = row / height`), the top row is the `-y` side.
//!
//! Accuracy: `equal_area_sphere_to_square` uses the exact `atan` (pbrt uses a 6th-degree
//! polynomial approximation, max error ~1e-6 of the square) and a cancellation-free
//! radius near the poles, so the two functions are inverse to ~1e-6.

use glam::{IVec2, Vec2, Vec3};

/// Maps a point of the unit square to a unit direction, preserving area (uniform points in
/// the square give uniform directions). Used to turn an env-map texel / sampled `uv` into a
/// light-space direction. Inputs outside `[0,1]^2` are clamped into it.
pub fn equal_area_square_to_sphere(p: Vec2) -> Vec3 {
    let p = p.clamp(Vec2::ZERO, Vec2::ONE);
    let u = 2.0 * p.x - 1.0;
    let v = 2.0 * p.y - 1.0;
    let up = u.abs();
    let vp = v.abs();
    let sum = up + vp;
    // Signed distance from the diagonal (positive inside the diamond = northern hemisphere).
    let signed_distance = 1.0 - sum;
    // r = 1 - |signed_distance|, computed without cancellation near the poles.
    let r = if signed_distance >= 0.0 {
        sum
    } else {
        2.0 - sum
    };
    let phi = if r == 0.0 { 1.0 } else { (vp - up) / r + 1.0 } * std::f32::consts::FRAC_PI_4;
    let z = (1.0 - r * r).copysign(signed_distance);
    let cos_phi = phi.cos().copysign(u);
    let sin_phi = phi.sin().copysign(v);
    let s = r * (2.0 - r * r).max(0.0).sqrt();
    Vec3::new(cos_phi * s, sin_phi * s, z)
}

/// Maps a unit direction to its point in the unit square (inverse of
/// [`equal_area_square_to_sphere`]). Used to look up an env map for a ray direction and to
/// evaluate the env-map sampling pdf. `d` should be normalised; the result is in `[0,1]^2`
/// for any finite non-zero input (NaN in gives NaN out).
pub fn equal_area_sphere_to_square(d: Vec3) -> Vec2 {
    let x = d.x.abs();
    let y = d.y.abs();
    let z = d.z.abs();
    // r = sqrt(1 - |z|); near the poles use (x^2 + y^2) / (1 + |z|), which equals 1 - |z|
    // for unit vectors but does not suffer from cancellation.
    let one_minus_z = if z > 0.5 {
        (x * x + y * y) / (1.0 + z)
    } else {
        1.0 - z
    };
    let r = one_minus_z.clamp(0.0, 1.0).sqrt();
    let a = x.max(y);
    let b = if a == 0.0 { 0.0 } else { x.min(y) / a };
    // phi in units of pi/2, in [0, 1] for the first octant half, extended below.
    let mut phi = b.atan() * std::f32::consts::FRAC_2_PI;
    if x < y {
        phi = 1.0 - phi;
    }
    let mut v = phi * r;
    let mut u = r - v;
    if d.z < 0.0 {
        // Southern hemisphere: mirror (u, v) across the diagonal of the quadrant.
        std::mem::swap(&mut u, &mut v);
        u = 1.0 - u;
        v = 1.0 - v;
    }
    let u = u.copysign(d.x);
    let v = v.copysign(d.y);
    Vec2::new(
        (0.5 * (u + 1.0)).clamp(0.0, 1.0),
        (0.5 * (v + 1.0)).clamp(0.0, 1.0),
    )
}

/// Wraps an out-of-range texel coordinate of an equal-area octahedral image back into the
/// image, so that bilinear filtering across the square's border reads the texel that is
/// adjacent on the sphere. This is the `OctahedralSphere` wrap mode.
///
/// For coordinates at most one image size outside, this reproduces pbrt-v4's
/// `RemapPixelCoords` exactly, including its asymmetry: a negative index `-k` maps to `k`
/// (so `-1 -> 1`, not `0`), while `res - 1 + k` maps to `res - k`. Coordinates further out
/// (which pbrt never produces and would index out of bounds) are first reduced with the
/// mapping's period `2 * res`. The result is always inside `[0, res)` when `res > 0`.
pub fn wrap_equal_area_square(p: IVec2, res: IVec2) -> IVec2 {
    let (rx, ry) = (res.x.max(1) as i64, res.y.max(1) as i64);
    let (mut x, mut y) = (p.x as i64, p.y as i64);
    // x axis: a mirror across u = 0 or u = 1 also mirrors v across 0.5.
    if x < 0 || x >= rx {
        if x <= -rx || x >= 2 * rx {
            x = x.rem_euclid(2 * rx);
        }
        if x < 0 {
            x = -x;
            y = ry - 1 - y;
        } else if x >= rx {
            x = 2 * rx - 1 - x;
            y = ry - 1 - y;
        }
    }
    // y axis: a mirror across v = 0 or v = 1 also mirrors u across 0.5.
    if y < 0 || y >= ry {
        if y <= -ry || y >= 2 * ry {
            y = y.rem_euclid(2 * ry);
        }
        if y < 0 {
            x = rx - 1 - x;
            y = -y;
        } else if y >= ry {
            x = rx - 1 - x;
            y = 2 * ry - 1 - y;
        }
    }
    // pbrt: "things don't go as expected for 1x1 images"; clamping also covers -rx -> rx.
    IVec2::new(x.clamp(0, rx - 1) as i32, y.clamp(0, ry - 1) as i32)
}

/// Continuous counterpart of [`wrap_equal_area_square`] (pbrt-v4 `WrapEqualAreaSquare`):
/// folds a point slightly outside `[0,1]^2` back into the square such that the
/// sphere direction varies continuously across the border. Points further than one
/// square outside are first reduced with the period 2.
pub fn wrap_equal_area_square_uv(uv: Vec2) -> Vec2 {
    let (mut u, mut v) = (uv.x, uv.y);
    if !(-1.0..=2.0).contains(&u) {
        u = u.rem_euclid(2.0);
    }
    if u < 0.0 {
        u = -u;
        v = 1.0 - v;
    } else if u > 1.0 {
        u = 2.0 - u;
        v = 1.0 - v;
    }
    if !(-1.0..=2.0).contains(&v) {
        v = v.rem_euclid(2.0);
    }
    if v < 0.0 {
        u = 1.0 - u;
        v = -v;
    } else if v > 1.0 {
        u = 1.0 - u;
        v = 2.0 - v;
    }
    Vec2::new(u.clamp(0.0, 1.0), v.clamp(0.0, 1.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close3(a: Vec3, b: Vec3, eps: f32) -> bool {
        (a - b).abs().max_element() <= eps
    }

    #[test]
    fn reference_points() {
        let s = equal_area_square_to_sphere;
        assert!(close3(s(Vec2::new(0.5, 0.5)), Vec3::Z, 1e-7));
        for c in [
            Vec2::new(0.0, 0.0),
            Vec2::new(1.0, 0.0),
            Vec2::new(0.0, 1.0),
            Vec2::new(1.0, 1.0),
        ] {
            assert!(close3(s(c), -Vec3::Z, 1e-7), "corner {c}");
        }
        assert!(close3(s(Vec2::new(1.0, 0.5)), Vec3::X, 1e-6));
        assert!(close3(s(Vec2::new(0.0, 0.5)), -Vec3::X, 1e-6));
        assert!(close3(s(Vec2::new(0.5, 1.0)), Vec3::Y, 1e-6));
        assert!(close3(s(Vec2::new(0.5, 0.0)), -Vec3::Y, 1e-6));
        let h = std::f32::consts::FRAC_1_SQRT_2;
        assert!(close3(s(Vec2::new(0.75, 0.75)), Vec3::new(h, h, 0.0), 1e-6));
        assert!(close3(
            s(Vec2::new(0.25, 0.25)),
            Vec3::new(-h, -h, 0.0),
            1e-6
        ));
        // u = -0.5, v = 0: r = 0.5, z = 1 - r^2 = 0.75, x = -r * sqrt(2 - r^2).
        let e = Vec3::new(-0.5 * 1.75f32.sqrt(), 0.0, 0.75);
        assert!(close3(s(Vec2::new(0.25, 0.5)), e, 1e-6));
        // u = 1, v = 0.5: outside the diamond -> southern hemisphere, z = -0.75.
        let e = Vec3::new(0.5 * 1.75f32.sqrt(), 0.0, -0.75);
        assert!(close3(s(Vec2::new(1.0, 0.75)), e, 1e-6));
        // And back.
        let q = equal_area_sphere_to_square;
        assert!((q(Vec3::Z) - Vec2::splat(0.5)).abs().max_element() < 1e-7);
        assert!((q(Vec3::X) - Vec2::new(1.0, 0.5)).abs().max_element() < 1e-7);
        assert!((q(-Vec3::Y) - Vec2::new(0.5, 0.0)).abs().max_element() < 1e-7);
        let c = q(-Vec3::Z);
        assert!(
            [0.0f32, 1.0].contains(&c.x) && [0.0f32, 1.0].contains(&c.y),
            "-z must map to a corner, got {c}"
        );
    }

    #[test]
    fn round_trip_grid() {
        let n = 257;
        let mut worst = 0.0f32;
        for j in 0..n {
            for i in 0..n {
                let p = Vec2::new(i as f32 / (n - 1) as f32, j as f32 / (n - 1) as f32);
                let d = equal_area_square_to_sphere(p);
                assert!((d.length() - 1.0).abs() < 2e-6, "not unit at {p}: {d}");
                let q = equal_area_sphere_to_square(d);
                // Points on the square's border are identified pairwise (and all corners
                // are -z), so compare the directions there instead.
                let on_border = i == 0 || j == 0 || i == n - 1 || j == n - 1;
                let err = if on_border {
                    (equal_area_square_to_sphere(q) - d).abs().max_element()
                } else {
                    (q - p).abs().max_element()
                };
                worst = worst.max(err);
            }
        }
        eprintln!("equal-area round trip: worst error {worst:e}");
        assert!(worst < 1e-5, "worst round-trip error {worst}");
    }

    #[test]
    fn sphere_round_trip_near_poles() {
        for &z in &[1.0f32, 0.999_999, 0.9999, 0.5, 0.0, -0.3, -0.9999, -1.0] {
            for k in 0..16 {
                let phi = k as f32 * 0.41;
                let s = (1.0 - z * z).max(0.0).sqrt();
                let d = Vec3::new(s * phi.cos(), s * phi.sin(), z);
                let back = equal_area_sphere_to_square(d);
                let d2 = equal_area_square_to_sphere(back);
                assert!(close3(d, d2, 2e-6), "{d} -> {back} -> {d2}");
            }
        }
    }

    /// Simple deterministic generator for the Monte Carlo tests (SplitMix64).
    fn rng(state: &mut u64) -> f32 {
        *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = *state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 40) as f32 / (1u64 << 24) as f32
    }

    #[test]
    fn equal_area_monte_carlo() {
        let mut st = 12345u64;
        let n = 200_000;
        let (mut mz, mut mz2, mut mx, mut mxy) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        let mut octants = [0u32; 8];
        for _ in 0..n {
            let p = Vec2::new(rng(&mut st), rng(&mut st));
            let d = equal_area_square_to_sphere(p);
            mz += d.z as f64;
            mz2 += (d.z * d.z) as f64;
            mx += d.x as f64;
            mxy += (d.x * d.y) as f64;
            let o =
                (d.x > 0.0) as usize | ((d.y > 0.0) as usize) << 1 | ((d.z > 0.0) as usize) << 2;
            octants[o] += 1;
        }
        let nf = n as f64;
        // Uniform on the sphere: E[z] = 0, E[z^2] = 1/3, E[x] = 0, E[xy] = 0.
        // Standard errors are ~ 1/sqrt(3n) ~ 1.3e-3; allow 5 sigma.
        assert!((mz / nf).abs() < 6e-3, "mean z {}", mz / nf);
        assert!((mz2 / nf - 1.0 / 3.0).abs() < 4e-3, "mean z^2 {}", mz2 / nf);
        assert!((mx / nf).abs() < 6e-3);
        assert!((mxy / nf).abs() < 4e-3);
        for c in octants {
            let frac = c as f64 / nf;
            assert!((frac - 0.125).abs() < 4e-3, "octant fraction {frac}");
        }
    }

    #[test]
    fn wrap_matches_pbrt_semantics() {
        let res = IVec2::new(8, 8);
        let w = |x, y| wrap_equal_area_square(IVec2::new(x, y), res);
        assert_eq!(w(3, 4), IVec2::new(3, 4));
        assert_eq!(w(-1, 2), IVec2::new(1, 5)); // x -> -x, y -> res-1-y
        assert_eq!(w(8, 2), IVec2::new(7, 5)); // x -> 2res-1-x
        assert_eq!(w(2, -1), IVec2::new(5, 1)); // y -> -y, x -> res-1-x
        assert_eq!(w(2, 8), IVec2::new(5, 7));
        assert_eq!(w(-1, -1), IVec2::new(6, 7)); // x-mirror -> (1, 8), then y-mirror
        assert_eq!(
            w(1000, -777),
            wrap_equal_area_square(IVec2::new(1000 - 16 * 62, -777 + 16 * 49), res)
        );
        let one = IVec2::ONE;
        assert_eq!(wrap_equal_area_square(IVec2::new(-3, 5), one), IVec2::ZERO);
        for x in -40..40 {
            for y in -40..40 {
                let q = w(x, y);
                assert!(q.x >= 0 && q.x < 8 && q.y >= 0 && q.y < 8);
            }
        }
        // Extreme inputs must not overflow.
        let q = wrap_equal_area_square(IVec2::new(i32::MIN, i32::MAX), res);
        assert!(q.x >= 0 && q.x < 8 && q.y >= 0 && q.y < 8);
    }

    #[test]
    fn wrap_is_continuous_on_the_sphere() {
        // Directions just across the border are close to the ones just inside.
        for &(out, inside) in &[
            (Vec2::new(-0.01, 0.3), Vec2::new(0.0, 0.3)),
            (Vec2::new(1.02, 0.9), Vec2::new(1.0, 0.9)),
            (Vec2::new(0.2, -0.01), Vec2::new(0.2, 0.0)),
            (Vec2::new(0.6, 1.01), Vec2::new(0.6, 1.0)),
        ] {
            let a = equal_area_square_to_sphere(wrap_equal_area_square_uv(out));
            let b = equal_area_square_to_sphere(inside);
            assert!((a - b).length() < 0.1, "{out}: {a} vs {b}");
        }
        assert_eq!(
            wrap_equal_area_square_uv(Vec2::new(-0.25, 0.1)),
            Vec2::new(0.25, 0.9)
        );
        assert_eq!(
            wrap_equal_area_square_uv(Vec2::new(0.25, 1.5)),
            Vec2::new(0.75, 0.5)
        );
    }
}
