//! Test-only helpers: a tiny fixed-seed RNG (independent of `rng::Pcg32`, so the
//! layered BxDF's generator is not checked against itself) and Monte Carlo estimators.

use super::{Bxdf, SampleFlags, TransportMode};
use glam::{Vec2, Vec3};
use std::f32::consts::PI;

/// splitmix64 stream.
pub struct TestRng(u64);

impl TestRng {
    pub fn new(seed: u64) -> TestRng {
        TestRng(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ 0x1234_5678)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1) with 24 random bits.
    pub fn f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 * (1.0 / 16_777_216.0)
    }
    pub fn vec2(&mut self) -> Vec2 {
        let x = self.f32();
        Vec2::new(x, self.f32())
    }
}

/// Uniform direction on the sphere (density 1/4π).
pub fn uniform_sphere(u: Vec2) -> Vec3 {
    let z = 1.0 - 2.0 * u.x;
    let r = (1.0 - z * z).max(0.0).sqrt();
    let phi = 2.0 * PI * u.y;
    Vec3::new(r * phi.cos(), r * phi.sin(), z)
}

/// Running mean / standard error of a per-channel quantity.
#[derive(Clone, Copy, Default, Debug)]
pub struct Stat {
    n: u64,
    s: [f64; 3],
    s2: [f64; 3],
}

impl Stat {
    pub fn add(&mut self, v: Vec3) {
        self.n += 1;
        for c in 0..3 {
            let x = f64::from(v[c]);
            self.s[c] += x;
            self.s2[c] += x * x;
        }
    }
    pub fn mean(&self) -> [f64; 3] {
        let n = self.n.max(1) as f64;
        [self.s[0] / n, self.s[1] / n, self.s[2] / n]
    }
    /// Standard error of the mean per channel.
    pub fn se(&self) -> [f64; 3] {
        let n = self.n.max(1) as f64;
        let m = self.mean();
        let mut out = [0.0; 3];
        for c in 0..3 {
            out[c] = ((self.s2[c] / n - m[c] * m[c]).max(0.0) / n).sqrt();
        }
        out
    }
}

/// What `sample_f` gives for one `wo`.
pub struct SampledEstimates {
    /// `f |cos| / pdf` over all samples (failed samples count 0): directional albedo.
    pub albedo: Stat,
    /// Same, restricted to non-specular samples.
    pub albedo_non_specular: Stat,
    /// Indicator of a successful non-specular sample (its mean is ∫ pdf).
    pub non_specular_hits: Stat,
}

pub fn estimate_by_sampling(
    b: &Bxdf,
    wo: Vec3,
    mode: TransportMode,
    allowed: SampleFlags,
    n: u32,
    rng: &mut TestRng,
) -> SampledEstimates {
    let mut e = SampledEstimates {
        albedo: Stat::default(),
        albedo_non_specular: Stat::default(),
        non_specular_hits: Stat::default(),
    };
    for _ in 0..n {
        let uc = rng.f32();
        let u = rng.vec2();
        match b
            .sample_f(wo, uc, u, mode, allowed)
            .filter(|s| s.is_valid())
        {
            Some(s) => {
                let w = s.f * s.wi.z.abs() / s.pdf;
                e.albedo.add(w);
                if s.is_specular() {
                    e.albedo_non_specular.add(Vec3::ZERO);
                    e.non_specular_hits.add(Vec3::ZERO);
                } else {
                    e.albedo_non_specular.add(w);
                    e.non_specular_hits.add(Vec3::ONE);
                }
            }
            None => {
                e.albedo.add(Vec3::ZERO);
                e.albedo_non_specular.add(Vec3::ZERO);
                e.non_specular_hits.add(Vec3::ZERO);
            }
        }
    }
    e
}

/// `(∫ f |cos| dωi, ∫ pdf dωi)` by uniform sphere sampling; `f` only over the
/// hemispheres `allowed` lets `sample_f` reach (what its estimate measures).
pub fn estimate_by_uniform(
    b: &Bxdf,
    wo: Vec3,
    mode: TransportMode,
    allowed: SampleFlags,
    n: u32,
    rng: &mut TestRng,
) -> (Stat, Stat) {
    let (mut fs, mut ps) = (Stat::default(), Stat::default());
    for _ in 0..n {
        let wi = uniform_sphere(rng.vec2());
        let reachable = if wo.z * wi.z > 0.0 {
            allowed.reflection()
        } else {
            allowed.transmission()
        };
        let f = if reachable {
            b.f(wo, wi, mode)
        } else {
            Vec3::ZERO
        };
        fs.add(f * wi.z.abs() * 4.0 * PI);
        ps.add(Vec3::splat(b.pdf(wo, wi, mode, allowed) * 4.0 * PI));
    }
    (fs, ps)
}

/// Asserts two estimates agree within `k` combined standard errors plus `abs`.
pub fn assert_agree(what: &str, a: &Stat, b: &Stat, k: f64, abs: f64) {
    let (ma, sa, mb, sb) = (a.mean(), a.se(), b.mean(), b.se());
    for c in 0..3 {
        let tol = k * (sa[c] * sa[c] + sb[c] * sb[c]).sqrt() + abs;
        assert!(
            (ma[c] - mb[c]).abs() <= tol,
            "{what}: channel {c}: {} ± {} vs {} ± {} (tol {tol})",
            ma[c],
            sa[c],
            mb[c],
            sb[c]
        );
    }
}
