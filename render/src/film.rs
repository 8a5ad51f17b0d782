//! The film: pixel reconstruction filters (importance-sampled, as in pbrt-v4, so each
//! camera sample lands in exactly one pixel and tiles never share pixels), the pixel
//! accumulator, and the pixel bounds of a crop window.

use crate::math::distribution::PiecewiseConstant1D;
use glam::{UVec2, Vec2, Vec3};

/// Which pixel filter, with its parameters.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum FilterKind {
    /// Box of half-width `radius` (per axis).
    Box {
        /// Half-width in pixels.
        radius: Vec2,
    },
    /// Gaussian minus its value at the radius (pbrt-v4's default: radius 1.5, sigma 0.5).
    Gaussian {
        /// Half-width in pixels.
        radius: Vec2,
        /// Standard deviation in pixels.
        sigma: f32,
    },
    /// Tent.
    Triangle {
        /// Half-width in pixels.
        radius: Vec2,
    },
    /// Mitchell–Netravali with parameters B and C.
    Mitchell {
        /// Half-width in pixels.
        radius: Vec2,
        /// B
        b: f32,
        /// C
        c: f32,
    },
    /// Lanczos-windowed sinc.
    Lanczos {
        /// Half-width in pixels.
        radius: Vec2,
        /// Number of sinc lobes in the window.
        tau: f32,
    },
}

/// A pixel filter ready for sampling.
#[derive(Clone, Debug)]
pub struct Filter {
    kind: FilterKind,
    tables: Option<[PiecewiseConstant1D; 2]>,
    /// A Gaussian's constants and its value at the radius per axis (what `eval`
    /// subtracts), so that a camera sample evaluates one exponential per axis.
    gauss: Option<(Gauss, [f32; 2])>,
}

/// A Gaussian's constants, computed once per filter rather than per camera sample.
#[derive(Clone, Copy, Debug)]
struct Gauss {
    two_var: f32,
    norm: f32,
}

impl Gauss {
    fn new(sigma: f32) -> Gauss {
        Gauss {
            two_var: 2.0 * sigma * sigma,
            norm: (2.0 * std::f32::consts::PI * sigma * sigma).sqrt(),
        }
    }

    #[inline]
    fn eval(self, x: f32) -> f32 {
        (-(x * x) / self.two_var).exp() / self.norm
    }
}

fn mitchell_1d(x: f32, b: f32, c: f32) -> f32 {
    let x = x.abs();
    if x <= 1.0 {
        ((12.0 - 9.0 * b - 6.0 * c) * x * x * x
            + (-18.0 + 12.0 * b + 6.0 * c) * x * x
            + (6.0 - 2.0 * b))
            / 6.0
    } else if x <= 2.0 {
        ((-b - 6.0 * c) * x * x * x
            + (6.0 * b + 30.0 * c) * x * x
            + (-12.0 * b - 48.0 * c) * x
            + (8.0 * b + 24.0 * c))
            / 6.0
    } else {
        0.0
    }
}

fn sinc(x: f32) -> f32 {
    let x = x.abs();
    if x < 1e-5 {
        1.0
    } else {
        (std::f32::consts::PI * x).sin() / (std::f32::consts::PI * x)
    }
}

impl Filter {
    /// Prepare `kind` for sampling.
    pub fn new(kind: FilterKind) -> Filter {
        let gauss = match &kind {
            FilterKind::Gaussian { radius, sigma } => {
                let g = Gauss::new(*sigma);
                Some((g, [g.eval(radius.x), g.eval(radius.y)]))
            }
            _ => None,
        };
        let mut f = Filter {
            kind,
            tables: None,
            gauss,
        };
        if !matches!(f.kind, FilterKind::Box { .. }) {
            let r = f.radius();
            let tables = [0, 1].map(|axis| {
                let n = 256;
                let ra = r[axis];
                let vals: Vec<f32> = (0..n)
                    .map(|i| {
                        let x = -ra + (i as f32 + 0.5) / n as f32 * 2.0 * ra;
                        f.eval_1d(x, axis).abs()
                    })
                    .collect();
                PiecewiseConstant1D::new(&vals, -ra, ra)
            });
            // A filter that is zero everywhere (degenerate parameters) falls back to
            // uniform offsets with unit weight.
            if let [Some(x), Some(y)] = tables {
                f.tables = Some([x, y]);
            }
        }
        f
    }

    /// The filter's kind and parameters.
    pub fn kind(&self) -> &FilterKind {
        &self.kind
    }

    /// The filter's half-width per axis.
    pub fn radius(&self) -> Vec2 {
        match &self.kind {
            FilterKind::Box { radius }
            | FilterKind::Gaussian { radius, .. }
            | FilterKind::Triangle { radius }
            | FilterKind::Mitchell { radius, .. }
            | FilterKind::Lanczos { radius, .. } => *radius,
        }
    }

    fn eval_1d(&self, x: f32, axis: usize) -> f32 {
        let r = self.radius()[axis];
        if x.abs() > r {
            return 0.0;
        }
        match &self.kind {
            FilterKind::Box { .. } => 1.0,
            // `new` sets `gauss` for every Gaussian filter.
            FilterKind::Gaussian { .. } => match self.gauss {
                Some((g, edge)) => (g.eval(x) - edge[axis]).max(0.0),
                None => 0.0,
            },
            FilterKind::Triangle { .. } => (r - x.abs()).max(0.0),
            FilterKind::Mitchell { b, c, .. } => mitchell_1d(2.0 * x / r, *b, *c),
            FilterKind::Lanczos { tau, .. } => {
                let x = x / r;
                sinc(x) * sinc(x / tau)
            }
        }
    }

    /// The filter value at offset `p` from the pixel centre.
    pub fn eval(&self, p: Vec2) -> f32 {
        self.eval_1d(p.x, 0) * self.eval_1d(p.y, 1)
    }

    /// Sample an offset from the pixel centre proportionally to |f|, and the weight
    /// f/pdf the sample carries (constant for positive filters up to tabulation).
    pub fn sample(&self, u: Vec2) -> (Vec2, f32) {
        match &self.tables {
            None => {
                let r = self.radius();
                (
                    Vec2::new((2.0 * u.x - 1.0) * r.x, (2.0 * u.y - 1.0) * r.y),
                    1.0,
                )
            }
            Some([tx, ty]) => {
                let (x, px, _) = tx.sample_continuous(u.x);
                let (y, py, _) = ty.sample_continuous(u.y);
                let p = Vec2::new(x, y);
                let pdf = px * py;
                let w = if pdf > 0.0 { self.eval(p) / pdf } else { 0.0 };
                (p, w)
            }
        }
    }
}

/// The region of the full-resolution image being rendered (from `cropwindow` or
/// `pixelbounds`), as [min, max) pixel coordinates.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct PixelBounds {
    /// First pixel (inclusive).
    pub min: UVec2,
    /// Last pixel (exclusive).
    pub max: UVec2,
}

impl PixelBounds {
    /// Bounds of the whole image.
    pub fn full(res: UVec2) -> PixelBounds {
        PixelBounds {
            min: UVec2::ZERO,
            max: res,
        }
    }

    /// pbrt-v4's rounding of a crop window `[x0, x1, y0, y1]` (fractions of the image).
    pub fn from_crop(res: UVec2, crop: [f32; 4]) -> PixelBounds {
        let f = |v: f32, r: u32| ((r as f32 * v.clamp(0.0, 1.0)).ceil() as u32).min(r);
        PixelBounds {
            min: UVec2::new(f(crop[0], res.x), f(crop[2], res.y)),
            max: UVec2::new(f(crop[1], res.x), f(crop[3], res.y)),
        }
    }

    /// Width and height.
    pub fn size(&self) -> UVec2 {
        self.max.saturating_sub(self.min)
    }

    /// Number of pixels.
    pub fn area(&self) -> u64 {
        let s = self.size();
        s.x as u64 * s.y as u64
    }
}

/// Accumulated weighted radiance of a block of pixels, in f64 so that the order in
/// which contributions arrive (threads, workers) does not measurably change the image.
#[derive(Clone, Debug)]
pub struct PixelBuffer {
    /// Size in pixels.
    pub size: UVec2,
    /// Per pixel: Σ w·L (rgb) and Σ w.
    pub sums: Vec<[f64; 4]>,
}

impl PixelBuffer {
    /// An empty buffer.
    pub fn new(size: UVec2) -> PixelBuffer {
        PixelBuffer {
            size,
            sums: vec![[0.0; 4]; size.x as usize * size.y as usize],
        }
    }

    /// Add a sample with filter weight `w` to pixel `p` (buffer coordinates).
    #[inline]
    pub fn add(&mut self, p: UVec2, l: Vec3, w: f32) {
        let s = &mut self.sums[(p.y * self.size.x + p.x) as usize];
        s[0] += (w * l.x) as f64;
        s[1] += (w * l.y) as f64;
        s[2] += (w * l.z) as f64;
        s[3] += w as f64;
    }

    /// Add an already weighted contribution `wl` (no weight) to pixel `p`.
    #[inline]
    pub fn add_weighted(&mut self, p: UVec2, wl: Vec3) {
        let s = &mut self.sums[(p.y * self.size.x + p.x) as usize];
        s[0] += wl.x as f64;
        s[1] += wl.y as f64;
        s[2] += wl.z as f64;
    }

    /// Add a sample's filter weight to pixel `p`.
    #[inline]
    pub fn add_weight(&mut self, p: UVec2, w: f64) {
        self.sums[(p.y * self.size.x + p.x) as usize][3] += w;
    }

    /// Add another buffer of the same size.
    pub fn merge(&mut self, o: &PixelBuffer) {
        for (a, b) in self.sums.iter_mut().zip(&o.sums) {
            for k in 0..4 {
                a[k] += b[k];
            }
        }
    }

    /// The reconstructed pixel values (rgb, row-major), scaled by `imaging_ratio`.
    pub fn resolve(&self, imaging_ratio: f32) -> Vec<f32> {
        let mut out = Vec::with_capacity(self.sums.len() * 3);
        for s in &self.sums {
            out.extend_from_slice(&resolve_pixel(s, imaging_ratio));
        }
        out
    }
}

/// One pixel's value from its sums (Σ w·L, Σ w), scaled by `imaging_ratio`: what
/// [`PixelBuffer::resolve`] does per pixel, for assembling a film band by band.
#[inline]
pub fn resolve_pixel(s: &[f64; 4], imaging_ratio: f32) -> [f32; 3] {
    let k = if s[3] != 0.0 {
        imaging_ratio as f64 / s[3]
    } else {
        0.0
    };
    [(s[0] * k) as f32, (s[1] * k) as f32, (s[2] * k) as f32]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaussian_values_are_pbrts_closed_form_bit_for_bit() {
        // pbrt-v4's GaussianFilter: (g(x) - g(r)) (g(y) - g(r)), clamped at 0, with
        // g(x) = exp(-x² / 2σ²) / sqrt(2πσ²); the constants are computed once per filter.
        let g = |x: f32, s: f32| {
            (-(x * x) / (2.0 * s * s)).exp() / (2.0 * std::f32::consts::PI * s * s).sqrt()
        };
        for (r, sigma) in [(Vec2::splat(1.5), 0.5), (Vec2::new(2.0, 1.0), 0.7)] {
            let f = Filter::new(FilterKind::Gaussian { radius: r, sigma });
            for i in 0..=40 {
                for j in 0..=40 {
                    let p = Vec2::new(-r.x + i as f32 * r.x / 20.0, -r.y + j as f32 * r.y / 20.0);
                    let want = (g(p.x, sigma) - g(r.x, sigma)).max(0.0)
                        * (g(p.y, sigma) - g(r.y, sigma)).max(0.0);
                    assert_eq!(
                        f.eval(p).to_bits(),
                        want.to_bits(),
                        "{p} r {r} sigma {sigma}"
                    );
                }
            }
            assert_eq!(f.eval(Vec2::new(r.x * 1.01, 0.0)), 0.0);
        }
    }

    #[test]
    fn gaussian_samples_follow_the_filter() {
        let f = Filter::new(FilterKind::Gaussian {
            radius: Vec2::splat(1.5),
            sigma: 0.5,
        });
        // Weights are near constant (positive filter); offsets stay within the radius and
        // their spread matches the truncated Gaussian's.
        let n = 128;
        let mut var = 0.0f64;
        let mut wmin = f32::MAX;
        let mut wmax: f32 = 0.0;
        let mut wsum = 0.0f64;
        for i in 0..n {
            for j in 0..n {
                let u = Vec2::new((i as f32 + 0.5) / n as f32, (j as f32 + 0.5) / n as f32);
                let (p, w) = f.sample(u);
                assert!(p.x.abs() <= 1.5 && p.y.abs() <= 1.5);
                var += (p.x * p.x) as f64;
                wmin = wmin.min(w);
                wmax = wmax.max(w);
                wsum += w as f64;
            }
        }
        var /= (n * n) as f64;
        // Variance of N(0, 0.5²) minus its value at 1.5, truncated to ±1.5: computed by
        // numerical integration below.
        let (mut num, mut den) = (0.0f64, 0.0f64);
        for k in 0..30000 {
            let x = -1.5 + (k as f64 + 0.5) * 3.0 / 30000.0;
            let g = f.eval_1d(x as f32, 0) as f64;
            num += g * x * x;
            den += g;
        }
        assert!((var - num / den).abs() < 2e-3, "{var} vs {}", num / den);
        // E[f/pdf] is the filter's integral; the weights vary only within table bins.
        let integral = (den * 3.0 / 30000.0).powi(2);
        assert!(
            (wsum / (n * n) as f64 / integral - 1.0).abs() < 0.01,
            "{wsum} {integral}"
        );
        assert!(wmax / wmin < 1.2, "{wmin} {wmax}");
    }

    #[test]
    fn crop_window_rounding() {
        let b = PixelBounds::from_crop(UVec2::new(100, 50), [0.25, 0.755, 0.0, 0.5]);
        assert_eq!(b.min, UVec2::new(25, 0));
        assert_eq!(b.max, UVec2::new(76, 25));
        assert_eq!(b.size(), UVec2::new(51, 25));
    }

    #[test]
    fn buffer_resolves_weighted_mean() {
        let mut b = PixelBuffer::new(UVec2::new(2, 1));
        b.add(UVec2::new(1, 0), Vec3::new(1.0, 2.0, 3.0), 1.0);
        b.add(UVec2::new(1, 0), Vec3::new(3.0, 2.0, 1.0), 3.0);
        let r = b.resolve(2.0);
        assert_eq!(&r[0..3], &[0.0, 0.0, 0.0]);
        assert_eq!(&r[3..6], &[5.0, 4.0, 3.0]);
    }
}
