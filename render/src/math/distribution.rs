//! Tabulated sampling distributions: light selection by power and environment-map
//! importance sampling. Semantics follow pbrt-v4's `PiecewiseConstant1D`,
//! `PiecewiseConstant2D` and `AliasTable`, with extra robustness:
//!
//! * sums are accumulated in `f64`, the CDF ends exactly at 1;
//! * negative entries count by their absolute value (as pbrt); NaN/inf entries count as 0;
//! * `u` outside `[0,1)` (including NaN and exactly 1) is clamped into `[0, 1 - 2^-24]`,
//!   so no sample ever returns an index `>= n`, a NaN, or an `x` outside the domain;
//! * a function whose integral is 0 is sampled uniformly but reports pdf/pmf 0, like
//!   pbrt-v4 (callers treat pdf 0 as "no sample"; pbrt's 2D `PDF` would return NaN here,
//!   we return 0).
//!
//! Everything is deterministic: the same table and `u` always give bit-identical results.

use glam::Vec2;

/// Largest `f32` below 1; sample values are clamped to `[0, ONE_MINUS_EPSILON]`.
pub const ONE_MINUS_EPSILON: f32 = 1.0 - f32::EPSILON / 2.0;

fn clamp_u(u: f32) -> f32 {
    if u >= 0.0 {
        u.min(ONE_MINUS_EPSILON)
    } else {
        0.0 // negative or NaN
    }
}

fn sanitize(v: f32) -> f64 {
    if v.is_finite() { v.abs() as f64 } else { 0.0 }
}

/// Piecewise-constant 1D density over `[min, max]` with `n` equal bins; used for the rows
/// and marginal of [`PiecewiseConstant2D`] and for 1D importance sampling.
#[derive(Clone, Debug)]
pub struct PiecewiseConstant1D {
    func: Vec<f32>,
    /// `n + 1` entries, `cdf[0] = 0`, `cdf[n] = 1`, non-decreasing.
    cdf: Vec<f32>,
    min: f32,
    max: f32,
    func_int: f32,
}

impl PiecewiseConstant1D {
    /// Builds the table for `func` on `[min, max]`. `None` if `func` is empty or the domain
    /// is empty / not finite. An all-zero function is accepted (uniform sampling, pdf 0).
    pub fn new(func: &[f32], min: f32, max: f32) -> Option<Self> {
        if func.is_empty() || !(min.is_finite() && max.is_finite() && max > min) {
            return None;
        }
        let n = func.len();
        let width = (max as f64 - min as f64) / n as f64;
        let vals: Vec<f64> = func.iter().map(|&v| sanitize(v)).collect();
        let mut acc = Vec::with_capacity(n + 1);
        let mut sum = 0.0f64;
        acc.push(0.0f64);
        for &v in &vals {
            sum += v * width;
            acc.push(sum);
        }
        let cdf: Vec<f32> = if sum > 0.0 && sum.is_finite() {
            acc.iter().map(|&c| (c / sum) as f32).collect()
        } else {
            (0..=n).map(|i| (i as f64 / n as f64) as f32).collect()
        };
        let mut cdf = cdf;
        cdf[n] = 1.0;
        let func_int = if sum.is_finite() { sum as f32 } else { 0.0 };
        Some(Self {
            func: vals.iter().map(|&v| v as f32).collect(),
            cdf,
            min,
            max,
            func_int,
        })
    }

    /// Integral of |f| over the domain (0 for a zero function).
    pub fn integral(&self) -> f32 {
        self.func_int
    }

    /// Number of bins.
    pub fn len(&self) -> usize {
        self.func.len()
    }

    /// Always false (construction rejects empty input); present for API symmetry.
    pub fn is_empty(&self) -> bool {
        self.func.is_empty()
    }

    /// The (absolute, sanitised) bin values.
    pub fn func(&self) -> &[f32] {
        &self.func
    }

    /// The normalised CDF (`len() + 1` entries).
    pub fn cdf(&self) -> &[f32] {
        &self.cdf
    }

    /// The domain `(min, max)`.
    pub fn domain(&self) -> (f32, f32) {
        (self.min, self.max)
    }

    /// Index of the bin containing `u` in CDF space: largest `i < n` with `cdf[i] <= u`.
    fn find_interval(&self, u: f32) -> usize {
        let n = self.func.len();
        // partition_point over cdf[1..n]: count of entries <= u gives the bin index.
        self.cdf[1..n].partition_point(|&c| c <= u)
    }

    /// Samples `x` with density proportional to |f|. Returns `(x, pdf, bin)`, where `pdf`
    /// is the density w.r.t. `x` (0 for a zero function), `bin < len()` and `x` is in the
    /// closed domain (`u` close to 1 may round onto `max`).
    pub fn sample_continuous(&self, u: f32) -> (f32, f32, usize) {
        let u = clamp_u(u);
        let o = self.find_interval(u);
        let (c0, c1) = (self.cdf[o], self.cdf[o + 1]);
        let mut du = u - c0;
        if c1 - c0 > 0.0 {
            du /= c1 - c0;
        }
        let du = du.clamp(0.0, ONE_MINUS_EPSILON);
        let pdf = if self.func_int > 0.0 {
            self.func[o] / self.func_int
        } else {
            0.0
        };
        let n = self.func.len() as f32;
        let t = (o as f32 + du) / n;
        let x = (self.min + t * (self.max - self.min)).clamp(self.min, self.max);
        (x, pdf, o)
    }

    /// Samples a bin with probability proportional to its value. Returns
    /// `(index, pmf, u_remapped)`; `u_remapped` is `u`'s position within the bin, uniform in
    /// `[0,1)` and reusable as a fresh sample. `pmf` is 0 for a zero function.
    pub fn sample_discrete(&self, u: f32) -> (usize, f32, f32) {
        let u = clamp_u(u);
        let o = self.find_interval(u);
        let (c0, c1) = (self.cdf[o], self.cdf[o + 1]);
        let w = c1 - c0;
        let u_remapped = if w > 0.0 {
            ((u - c0) / w).clamp(0.0, ONE_MINUS_EPSILON)
        } else {
            0.0
        };
        (o, self.pmf(o), u_remapped)
    }

    /// Probability of bin `index` under [`Self::sample_discrete`] (0 out of range or for a
    /// zero function).
    pub fn pmf(&self, index: usize) -> f32 {
        if self.func_int > 0.0 && index < self.func.len() {
            self.cdf[index + 1] - self.cdf[index]
        } else {
            0.0
        }
    }

    /// Density at `x` w.r.t. `x` (0 outside the domain or for a zero function); equals the
    /// pdf returned by [`Self::sample_continuous`] for points it produces.
    pub fn pdf(&self, x: f32) -> f32 {
        if !(x >= self.min && x <= self.max) || self.func_int <= 0.0 {
            return 0.0;
        }
        let n = self.func.len();
        let i = (((x - self.min) / (self.max - self.min)) * n as f32) as usize;
        self.func[i.min(n - 1)] / self.func_int
    }

    /// Maps `x` back to the `u` that [`Self::sample_continuous`] would turn into it (pbrt's
    /// `Invert`); `None` outside the domain.
    pub fn invert(&self, x: f32) -> Option<f32> {
        if !(x >= self.min && x <= self.max) {
            return None;
        }
        let n = self.func.len();
        let c = (x - self.min) / (self.max - self.min) * n as f32;
        let o = (c as usize).min(n - 1);
        let t = c - o as f32;
        Some(self.cdf[o] + t * (self.cdf[o + 1] - self.cdf[o]))
    }
}

/// Piecewise-constant 2D density on a rectangle (by default `[0,1]^2`), sampled by a
/// marginal over rows (`v`) and a conditional per row (`u`). Used for environment-map
/// importance sampling: `func` is `nu * nv` texel weights, row-major, row `v` = image row.
#[derive(Clone, Debug)]
pub struct PiecewiseConstant2D {
    conditional: Vec<PiecewiseConstant1D>,
    marginal: PiecewiseConstant1D,
    min: Vec2,
    max: Vec2,
}

impl PiecewiseConstant2D {
    /// Table over `[0,1]^2`. `None` if `nu == 0`, `nv == 0` or `func.len() != nu * nv`.
    pub fn new(func: &[f32], nu: usize, nv: usize) -> Option<Self> {
        Self::new_with_domain(func, nu, nv, Vec2::ZERO, Vec2::ONE)
    }

    /// Table over `[min, max]` (component-wise). `None` on bad sizes or an empty domain.
    pub fn new_with_domain(
        func: &[f32],
        nu: usize,
        nv: usize,
        min: Vec2,
        max: Vec2,
    ) -> Option<Self> {
        if nu == 0 || nv == 0 || nu.checked_mul(nv)? != func.len() {
            return None;
        }
        let conditional = func
            .chunks_exact(nu)
            .map(|row| PiecewiseConstant1D::new(row, min.x, max.x))
            .collect::<Option<Vec<_>>>()?;
        let marginal_func: Vec<f32> = conditional.iter().map(|c| c.integral()).collect();
        let marginal = PiecewiseConstant1D::new(&marginal_func, min.y, max.y)?;
        Some(Self {
            conditional,
            marginal,
            min,
            max,
        })
    }

    /// Integral of |f| over the domain.
    pub fn integral(&self) -> f32 {
        self.marginal.integral()
    }

    /// `(nu, nv)`.
    pub fn resolution(&self) -> (usize, usize) {
        (self.conditional[0].len(), self.marginal.len())
    }

    /// Samples a point with density proportional to |f|: `u.y` picks the row, `u.x` the
    /// position within it. Returns `(point, pdf)` with pdf w.r.t. area in the domain
    /// (0 for a zero function).
    pub fn sample_continuous(&self, u: Vec2) -> (Vec2, f32) {
        let (p, pdf, _) = self.sample_continuous_with_offset(u);
        (p, pdf)
    }

    /// Like [`Self::sample_continuous`], also returning the sampled texel `(iu, iv)`.
    pub fn sample_continuous_with_offset(&self, u: Vec2) -> (Vec2, f32, (usize, usize)) {
        let (d1, pdf1, iv) = self.marginal.sample_continuous(u.y);
        let (d0, pdf0, iu) = self.conditional[iv].sample_continuous(u.x);
        (Vec2::new(d0, d1), pdf0 * pdf1, (iu, iv))
    }

    /// Density at `p` w.r.t. area (points outside the domain are clamped to its border
    /// texels, as pbrt; 0 for a zero function).
    pub fn pdf(&self, p: Vec2) -> f32 {
        let total = self.marginal.integral();
        if total <= 0.0 {
            return 0.0;
        }
        let (nu, nv) = self.resolution();
        let o = (p - self.min) / (self.max - self.min);
        // `as usize` saturates: negatives and NaN become 0.
        let iu = ((o.x * nu as f32) as usize).min(nu - 1);
        let iv = ((o.y * nv as f32) as usize).min(nv - 1);
        self.conditional[iv].func[iu] / total
    }
}

#[derive(Clone, Copy, Debug)]
struct Bin {
    /// Probability of keeping this bin (vs. jumping to `alias`) in the second stage.
    q: f32,
    pmf: f32,
    alias: u32,
}

/// Walker/Vose alias table: O(1) discrete sampling, used to pick a light by power.
#[derive(Clone, Debug)]
pub struct AliasTable {
    bins: Vec<Bin>,
}

impl AliasTable {
    /// Builds the table. `None` if `weights` is empty, longer than `u32::MAX`, contains a
    /// NaN/inf, or sums to 0. Negative weights count by absolute value.
    pub fn new(weights: &[f32]) -> Option<Self> {
        let n = weights.len();
        if n == 0 || n > u32::MAX as usize || weights.iter().any(|w| !w.is_finite()) {
            return None;
        }
        let sum: f64 = weights.iter().map(|&w| w.abs() as f64).sum();
        if sum <= 0.0 || !sum.is_finite() {
            return None;
        }
        let p: Vec<f64> = weights.iter().map(|&w| w.abs() as f64 / sum).collect();
        let mut q: Vec<f64> = p.iter().map(|&pi| pi * n as f64).collect();
        let mut bins: Vec<Bin> = (0..n)
            .map(|i| Bin {
                q: 1.0,
                pmf: p[i] as f32,
                alias: i as u32,
            })
            .collect();
        let mut under: Vec<usize> = Vec::new();
        let mut over: Vec<usize> = Vec::new();
        for (i, &qi) in q.iter().enumerate() {
            if qi < 1.0 {
                under.push(i);
            } else {
                over.push(i);
            }
        }
        while let (Some(&small), Some(&large)) = (under.last(), over.last()) {
            under.pop();
            over.pop();
            bins[small].q = q[small] as f32;
            bins[small].alias = large as u32;
            q[large] -= 1.0 - q[small];
            if q[large] < 1.0 {
                under.push(large);
            } else {
                over.push(large);
            }
        }
        // Left-overs are 1 up to rounding: they always keep themselves (q = 1 above).
        Some(Self { bins })
    }

    /// Samples an index with probability proportional to its weight. Returns
    /// `(index, pmf, u_remapped)` where `u_remapped` is uniform in `[0,1)` and independent
    /// of the choice, reusable as a fresh sample.
    pub fn sample(&self, u: f32) -> (usize, f32, f32) {
        let n = self.bins.len();
        let un = clamp_u(u) as f64 * n as f64;
        let offset = (un as usize).min(n - 1);
        let up = ((un - offset as f64) as f32).clamp(0.0, ONE_MINUS_EPSILON);
        let bin = self.bins[offset];
        if up < bin.q {
            let ur = (up / bin.q).min(ONE_MINUS_EPSILON);
            (offset, bin.pmf, ur)
        } else {
            let a = bin.alias as usize;
            let ur = ((up - bin.q) / (1.0 - bin.q)).clamp(0.0, ONE_MINUS_EPSILON);
            (a, self.bins[a].pmf, ur)
        }
    }

    /// Probability of `index` (0 if out of range).
    pub fn pmf(&self, index: usize) -> f32 {
        self.bins.get(index).map_or(0.0, |b| b.pmf)
    }

    /// Number of entries.
    pub fn len(&self) -> usize {
        self.bins.len()
    }

    /// Always false (construction rejects empty input); present for API symmetry.
    pub fn is_empty(&self) -> bool {
        self.bins.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Deterministic SplitMix64-based uniform floats in [0,1).
    struct Rng(u64);
    impl Rng {
        fn next(&mut self) -> f32 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^= z >> 31;
            (z >> 40) as f32 / (1u64 << 24) as f32
        }
    }

    /// Chi-square statistic of observed counts against expected probabilities.
    fn chi2(counts: &[u64], probs: &[f64], total: u64) -> f64 {
        counts
            .iter()
            .zip(probs)
            .filter(|(_, p)| **p > 0.0)
            .map(|(&c, &p)| {
                let e = p * total as f64;
                (c as f64 - e).powi(2) / e
            })
            .sum()
    }

    #[test]
    fn pc1d_basic_values() {
        let d = PiecewiseConstant1D::new(&[1.0, 3.0, 0.0, -4.0], 0.0, 2.0).unwrap();
        // Integral of |f|: (1 + 3 + 0 + 4) * 0.5 = 4.
        assert_eq!(d.integral(), 4.0);
        assert_eq!(d.cdf(), &[0.0, 0.125, 0.5, 0.5, 1.0]);
        let (x, pdf, o) = d.sample_continuous(0.0);
        assert_eq!((x, pdf, o), (0.0, 0.25, 0));
        // u = 0.5 lies at the start of the flat (zero) bin -> skips to bin 3.
        let (x, pdf, o) = d.sample_continuous(0.5);
        assert_eq!((x, pdf, o), (1.5, 1.0, 3));
        let (x, _, o) = d.sample_continuous(1.0);
        assert_eq!(o, 3);
        assert!(x <= 2.0 && x > 1.99); // may round onto max; the bin stays n - 1
        let (i, pmf, ur) = d.sample_discrete(0.3125);
        assert_eq!((i, pmf, ur), (1, 0.375, 0.5));
        assert_eq!(d.pdf(0.75), 0.75);
        assert_eq!(d.pdf(2.5), 0.0);
        assert_eq!(d.pmf(2), 0.0);
        assert_eq!(d.invert(0.75), Some(0.3125));
        let (x, _, _) = d.sample_continuous(0.3125);
        assert_eq!(x, 0.75);
    }

    #[test]
    fn pc1d_pdf_integrates_to_one_and_matches_histogram() {
        let f: Vec<f32> = (0..37)
            .map(|i| ((i as f32) * 0.7).sin().abs() + 0.05 * (i % 3) as f32)
            .collect();
        let d = PiecewiseConstant1D::new(&f, -1.0, 3.0).unwrap();
        // Riemann sum of pdf over a fine grid.
        let m = 37 * 50;
        let h = 4.0 / m as f64;
        let integral: f64 = (0..m)
            .map(|k| d.pdf(-1.0 + (k as f32 + 0.5) * h as f32) as f64 * h)
            .sum();
        assert!((integral - 1.0).abs() < 1e-5, "integral {integral}");
        // Histogram of samples against pmf.
        let mut rng = Rng(7);
        let total = 200_000u64;
        let mut counts = vec![0u64; f.len()];
        let mut mismatches = 0;
        for _ in 0..total {
            let (x, pdf, o) = d.sample_continuous(rng.next());
            assert!((-1.0..=3.0).contains(&x));
            assert_eq!(pdf, d.func()[o] / d.integral());
            // pdf(x) may read the neighbouring bin when x rounds onto a bin edge.
            if d.pdf(x) != pdf {
                mismatches += 1;
            }
            counts[o] += 1;
        }
        assert!(mismatches <= 3, "{mismatches} pdf mismatches");
        let probs: Vec<f64> = (0..f.len()).map(|i| d.pmf(i) as f64).collect();
        let c2 = chi2(&counts, &probs, total);
        // 36 degrees of freedom: mean 36, sd ~8.5; 100 is far beyond any plausible value.
        assert!(c2 < 100.0, "chi2 {c2}");
    }

    #[test]
    fn pc1d_zero_and_edge_cases() {
        assert!(PiecewiseConstant1D::new(&[], 0.0, 1.0).is_none());
        assert!(PiecewiseConstant1D::new(&[1.0], 1.0, 1.0).is_none());
        assert!(PiecewiseConstant1D::new(&[1.0], 0.0, f32::NAN).is_none());
        let z = PiecewiseConstant1D::new(&[0.0; 4], 0.0, 1.0).unwrap();
        assert_eq!(z.integral(), 0.0);
        let (x, pdf, o) = z.sample_continuous(0.6);
        assert_eq!((o, pdf), (2, 0.0));
        assert!((x - 0.6).abs() < 1e-6, "uniform fallback, got {x}");
        assert_eq!(z.sample_discrete(0.6).1, 0.0);
        assert_eq!(z.pdf(0.3), 0.0);
        // NaN / inf entries count as 0; u out of range is clamped.
        let d = PiecewiseConstant1D::new(&[f32::NAN, 2.0, f32::INFINITY], 0.0, 1.0).unwrap();
        for u in [f32::NAN, -1.0, 0.0, 0.999_999_9, 1.0, 7.0, f32::INFINITY] {
            let (x, pdf, o) = d.sample_continuous(u);
            assert_eq!(o, 1, "u = {u}");
            assert!(x.is_finite() && (0.0..=1.0).contains(&x) && (pdf - 3.0).abs() < 1e-6);
            let (i, pmf, ur) = d.sample_discrete(u);
            assert!(i == 1 && pmf == 1.0 && (0.0..1.0).contains(&ur));
        }
        // Single bin.
        let one = PiecewiseConstant1D::new(&[5.0], 2.0, 4.0).unwrap();
        assert_eq!(one.sample_continuous(0.5), (3.0, 0.5, 0));
    }

    #[test]
    fn pc2d_consistency() {
        let (nu, nv) = (16, 8);
        let f: Vec<f32> = (0..nu * nv)
            .map(|i| {
                let (x, y) = ((i % nu) as f32, (i / nu) as f32);
                if y == 3.0 {
                    0.0
                } else {
                    1.0 + (x * 0.4).cos() * (y * 0.9).sin()
                }
            })
            .collect();
        let d = PiecewiseConstant2D::new(&f, nu, nv).unwrap();
        assert_eq!(d.resolution(), (nu, nv));
        let expect_int: f64 = f.iter().map(|&v| v.abs() as f64).sum::<f64>() / (nu * nv) as f64;
        assert!((d.integral() as f64 - expect_int).abs() < 1e-6);
        // pdf integrates to 1 (exact at texel centres since it is piecewise constant).
        let s: f64 = (0..nu * nv)
            .map(|i| {
                let p = Vec2::new(
                    ((i % nu) as f32 + 0.5) / nu as f32,
                    ((i / nu) as f32 + 0.5) / nv as f32,
                );
                d.pdf(p) as f64 / (nu * nv) as f64
            })
            .sum();
        assert!((s - 1.0).abs() < 1e-5, "sum {s}");
        let mut rng = Rng(99);
        let total = 300_000u64;
        let mut counts = vec![0u64; nu * nv];
        let mut mismatches = 0;
        for _ in 0..total {
            let u = Vec2::new(rng.next(), rng.next());
            let (p, pdf, (iu, iv)) = d.sample_continuous_with_offset(u);
            assert!(p.cmpge(Vec2::ZERO).all() && p.cmple(Vec2::ONE).all());
            assert!(pdf > 0.0 && iv != 3);
            if (d.pdf(p) - pdf).abs() > 1e-6 * pdf {
                mismatches += 1;
            }
            counts[iv * nu + iu] += 1;
        }
        assert!(
            mismatches <= 3,
            "pdf(sample) != sample pdf {mismatches} times"
        );
        let probs: Vec<f64> = f
            .iter()
            .map(|&v| v as f64 / (expect_int * (nu * nv) as f64))
            .collect();
        let c2 = chi2(&counts, &probs, total);
        // 111 non-zero cells: mean ~111, sd ~15.
        assert!(c2 < 200.0, "chi2 {c2}");
        // Edges.
        for u in [
            Vec2::ZERO,
            Vec2::ONE,
            Vec2::splat(f32::NAN),
            Vec2::new(1e9, -1e9),
        ] {
            let (p, pdf) = d.sample_continuous(u);
            assert!(p.is_finite() && pdf > 0.0, "{u} -> {p} {pdf}");
        }
        assert!(PiecewiseConstant2D::new(&f, nu, nv + 1).is_none());
        assert!(PiecewiseConstant2D::new(&[], 0, 0).is_none());
        let z = PiecewiseConstant2D::new(&[0.0; 6], 3, 2).unwrap();
        let (p, pdf) = z.sample_continuous(Vec2::new(0.5, 0.25));
        assert_eq!(pdf, 0.0);
        assert!((p - Vec2::new(0.5, 0.25)).abs().max_element() < 1e-6);
        assert_eq!(z.pdf(Vec2::splat(0.5)), 0.0);
    }

    #[test]
    fn pc2d_domain() {
        let d = PiecewiseConstant2D::new_with_domain(
            &[1.0, 3.0],
            2,
            1,
            Vec2::new(-1.0, 0.0),
            Vec2::new(1.0, 4.0),
        )
        .unwrap();
        // Integral = (1 + 3) * area_per_cell(1 * 4) = 16; pdf in right half = 3 / 16.
        assert_eq!(d.integral(), 16.0);
        assert_eq!(d.pdf(Vec2::new(0.5, 2.0)), 3.0 / 16.0);
        let (p, pdf) = d.sample_continuous(Vec2::new(0.625, 0.5));
        assert_eq!(p, Vec2::new(0.5, 2.0));
        assert_eq!(pdf, 3.0 / 16.0);
    }

    #[test]
    fn alias_table_frequencies() {
        let w = [0.5f32, 0.0, 2.0, 1.0, 0.25, 6.25];
        let t = AliasTable::new(&w).unwrap();
        let sum: f64 = w.iter().map(|&x| x as f64).sum();
        for (i, &wi) in w.iter().enumerate() {
            assert!((t.pmf(i) as f64 - wi as f64 / sum).abs() < 1e-7);
        }
        assert_eq!(t.pmf(6), 0.0);
        let mut rng = Rng(3);
        let total = 400_000u64;
        let mut counts = [0u64; 6];
        let mut ur_sum = 0.0f64;
        for _ in 0..total {
            let (i, pmf, ur) = t.sample(rng.next());
            assert_eq!(pmf, t.pmf(i));
            assert!((0.0..1.0).contains(&ur));
            ur_sum += ur as f64;
            counts[i] += 1;
        }
        assert_eq!(counts[1], 0);
        let probs: Vec<f64> = w.iter().map(|&x| x as f64 / sum).collect();
        let c2 = chi2(&counts, &probs, total);
        assert!(c2 < 30.0, "chi2 {c2}");
        assert!((ur_sum / total as f64 - 0.5).abs() < 5e-3);
        // Exhaustive stratified check: fractions of [0,1) mapped to each index equal pmf.
        let m = 1 << 16;
        let mut strat = [0u64; 6];
        for k in 0..m {
            strat[t.sample((k as f32 + 0.5) / m as f32).0] += 1;
        }
        for i in 0..6 {
            assert!(
                (strat[i] as f64 / m as f64 - probs[i]).abs() < 1e-3,
                "index {i}"
            );
        }
    }

    #[test]
    fn alias_table_edge_cases() {
        assert!(AliasTable::new(&[]).is_none());
        assert!(AliasTable::new(&[0.0, 0.0]).is_none());
        assert!(AliasTable::new(&[1.0, f32::NAN]).is_none());
        assert!(AliasTable::new(&[1.0, f32::INFINITY]).is_none());
        let t = AliasTable::new(&[0.0, -2.0, 2.0]).unwrap();
        assert_eq!((t.pmf(0), t.pmf(1), t.pmf(2)), (0.0, 0.5, 0.5));
        for u in [
            0.0,
            1e-9,
            0.3333333,
            0.5,
            0.999_999_9,
            1.0,
            2.0,
            -1.0,
            f32::NAN,
        ] {
            let (i, pmf, ur) = t.sample(u);
            assert!(i == 1 || i == 2, "u {u} gave {i}");
            assert_eq!(pmf, 0.5);
            assert!(ur.is_finite() && (0.0..1.0).contains(&ur));
        }
        let single = AliasTable::new(&[3.0]).unwrap();
        assert_eq!(single.sample(0.7), (0, 1.0, 0.7));
        assert_eq!(single.len(), 1);
        // Deterministic.
        let big: Vec<f32> = (0..1000).map(|i| (i % 7) as f32).collect();
        let a = AliasTable::new(&big).unwrap();
        let b = AliasTable::new(&big).unwrap();
        for k in 0..1000 {
            let u = k as f32 / 1000.0;
            assert_eq!(a.sample(u), b.sample(u));
            assert_ne!(a.sample(u).0 % 7, 0);
        }
    }
}
