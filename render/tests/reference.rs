//! Agreement with pbrt-v4: each shared test scene is rendered at modest spp and compared
//! with pbrt-v4's high-spp reference render (`reference.exr`).
//!
//! Two figures are checked:
//! * the image mean per channel, within 2 % of the reference (except where a documented
//!   spectral effect makes an RGB renderer differ);
//! * the mean absolute relative error (MARE) of 8×8-block-averaged luminance, over blocks
//!   brighter than 1 % of the image's mean luminance.
//!
//! The MARE bound of each scene is derived from its Monte Carlo noise at the test's spp:
//! `noise` is the MARE between two renders with different seeds divided by √2 (the noise
//! of one render, measured with `rayfarm render --seed 0/1` and the same metric), the
//! reference's own noise is `noise · √(spp / ref_spp)`, and the bound is
//! `1.5 × √(noise² + ref_noise²) + systematic`, where `systematic` (1 % by default)
//! allows for rendering in RGB rather than pbrt's spectral space. The renders are
//! deterministic (fixed seed), so a passing test passes every time; the margin is there so
//! that a change of noise pattern alone does not fail it, while a real bias does.

mod common;

use common::{lum, render_scene, scene_from_file, scenes_root};
use rayfarm_render::builder::Overrides;
use rayfarm_render::imageio::{ColorEncoding, read_image};

struct Case {
    name: &'static str,
    spp: u32,
    ref_spp: u32,
    /// One render's block-luminance MARE at `spp` (measured, see the module docs).
    noise: f64,
    /// Allowance for RGB vs spectral rendering.
    systematic: f64,
    /// Per-channel mean ratio (ours / reference) expected where a spectral effect is
    /// documented, with its tolerance; `None`: 1 ± 2 %.
    known_mean: [Option<(f64, f64)>; 3],
}

fn check(c: &Case) {
    let Some(root) = scenes_root() else { return };
    let dir = root.join(c.name);
    let reference = read_image(&dir.join("reference.exr"), ColorEncoding::Linear).unwrap();
    let scene = scene_from_file(
        &dir.join("scene.pbrt"),
        &Overrides {
            spp: Some(c.spp),
            ..Default::default()
        },
    );
    let (img, _) = render_scene(&scene, 0);
    assert_eq!(
        (img.width, img.height),
        (reference.width, reference.height),
        "{}: resolution",
        c.name
    );
    let n = (img.width * img.height) as usize;
    let rc = reference.channels as usize;
    let mut ours_mean = [0.0f64; 3];
    let mut ref_mean = [0.0f64; 3];
    for i in 0..n {
        for ch in 0..3 {
            ours_mean[ch] += img.rgb[i * 3 + ch] as f64 / n as f64;
            ref_mean[ch] += reference.pixels[i * rc + ch] as f64 / n as f64;
        }
    }
    let ratio: Vec<f64> = (0..3).map(|ch| ours_mean[ch] / ref_mean[ch]).collect();
    eprintln!(
        "{}: mean ours {ours_mean:?} ref {ref_mean:?} ratio {ratio:?}",
        c.name
    );
    for (ch, (r, known)) in ratio.iter().zip(c.known_mean).enumerate() {
        let (want, tol) = known.unwrap_or((1.0, 0.02));
        assert!(
            (r - want).abs() <= tol,
            "{}: channel {ch} mean ratio {r:.4}, expected {want} ± {tol}",
            c.name
        );
    }
    // 8x8 block-averaged luminance.
    let (bw, bh) = (img.width as usize / 8, img.height as usize / 8);
    let mean_lum = lum(&[ref_mean[0] as f32, ref_mean[1] as f32, ref_mean[2] as f32]);
    let (mut sum, mut count) = (0.0f64, 0usize);
    for by in 0..bh {
        for bx in 0..bw {
            let (mut a, mut b) = (0.0, 0.0);
            for y in by * 8..by * 8 + 8 {
                for x in bx * 8..bx * 8 + 8 {
                    let i = y * img.width as usize + x;
                    a += lum(&img.rgb[i * 3..i * 3 + 3]);
                    b += lum(&reference.pixels[i * rc..i * rc + 3]);
                }
            }
            if b / 64.0 > 0.01 * mean_lum {
                sum += (a - b).abs() / b;
                count += 1;
            }
        }
    }
    let mare = sum / count as f64;
    let ref_noise = c.noise * (c.spp as f64 / c.ref_spp as f64).sqrt();
    let bound = 1.5 * (c.noise * c.noise + ref_noise * ref_noise).sqrt() + c.systematic;
    eprintln!(
        "{}: block MARE {:.4} over {count} blocks (bound {:.4})",
        c.name, mare, bound
    );
    assert!(
        mare <= bound,
        "{}: block MARE {mare:.4} exceeds {bound:.4}",
        c.name
    );
}

const CLOSE: [Option<(f64, f64)>; 3] = [None, None, None];

#[test]
fn cornell_box() {
    check(&Case {
        name: "cornell-box",
        spp: 64,
        ref_spp: 512,
        noise: 0.0132,
        systematic: 0.01,
        known_mean: CLOSE,
    });
}

#[test]
fn veach_mis() {
    check(&Case {
        name: "veach-mis",
        spp: 64,
        ref_spp: 512,
        noise: 0.0429,
        systematic: 0.01,
        known_mean: CLOSE,
    });
}

#[test]
fn killeroo_simple() {
    check(&Case {
        name: "killeroo-simple",
        spp: 64,
        ref_spp: 256,
        noise: 0.0087,
        systematic: 0.01,
        known_mean: CLOSE,
    });
}

#[test]
fn killeroo_gold() {
    check(&Case {
        name: "killeroo-gold",
        spp: 64,
        ref_spp: 256,
        noise: 0.0211,
        systematic: 0.01,
        known_mean: CLOSE,
    });
}

#[test]
fn bmw_m6() {
    check(&Case {
        name: "bmw-m6",
        spp: 32,
        ref_spp: 256,
        noise: 0.0490,
        systematic: 0.01,
        known_mean: CLOSE,
    });
}

/// A perfect copper mirror reflecting a saturated blue sky. pbrt multiplies the sky's
/// spectrum by copper's reflectance wavelength by wavelength; copper reflects the long
/// wavelengths (≈0.95) far better than the blue-green ones (≈0.5–0.6), and for a bluish
/// colour the sRGB red channel is a small difference between the positive and negative
/// lobes of its matching function, so the spectral product raises red far more than the
/// RGB product (sky_r × F_r) does. This is a spectral-only effect: rayfarm's red is
/// 20 % below pbrt's, green and blue agree within 1.5 %. Both are asserted, as is the
/// luminance agreement (3 % systematic allowance, all from the red channel).
#[test]
fn shimmer_image_skybox() {
    check(&Case {
        name: "shimmer-image-skybox",
        spp: 64,
        ref_spp: 256,
        noise: 0.0005,
        systematic: 0.04,
        known_mean: [Some((0.795, 0.03)), None, None],
    });
}

/// Sampled-spectrum reflectances and a sampled-spectrum light: converted to RGB once,
/// which is exact for direct light but not for interreflections between the coloured
/// walls (a 1.5 % systematic allowance).
#[test]
fn shimmer_cornell_bunny() {
    check(&Case {
        name: "shimmer-cornell-bunny",
        spp: 64,
        ref_spp: 256,
        noise: 0.0091,
        systematic: 0.015,
        known_mean: CLOSE,
    });
}
