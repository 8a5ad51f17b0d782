//! Rendering in passes, for a render that is watched or stopped on a budget: a preview
//! of the image so far every few seconds, a time limit, or a noise target. The film is
//! kept whole (each tile's sums, not only its resolved pixels) and every pixel gets the
//! same samples in the same order as [`crate::render::render`] gives it, so a render
//! that stops after `S` samples a pixel is bit-identical to one rendered with `spp = S`
//! (the sampler is a pure function of pixel, sample index and dimension), and one that
//! runs to the end is bit-identical to the one-shot render.
//!
//! Two units: a *pass* ends where the noise is estimated and the render may stop on its
//! target; a pass's samples are sized from the estimate alone (never from time), so the
//! point where a noise target stops is the same on every run and machine. A pass runs
//! as *chunks* of samples sized to last about `chunk_seconds`; between chunks the caller
//! sees the film (to write a preview) and the time limit is checked.

use crate::film::PixelBuffer;
use crate::render::{Image, Progress, RenderStats, TILE, render_sample};
use crate::scene::Scene;
use crate::spectrum::luminance;
use glam::{UVec2, Vec3};
use rayon::prelude::*;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

/// The ε of the relative squared error `(x - r)² / (r² + ε)` (the usual 0.01 of the
/// denoising literature): dark pixels count, but do not dominate.
pub const REL_EPSILON: f64 = 0.01;

/// When to stop before the scene's samples per pixel are all taken.
#[derive(Clone, Copy, Debug, Default)]
pub struct Budget {
    /// Stop once the next sample a pixel would not finish within this time of rendering
    /// (the first is always taken).
    pub time_limit: Option<Duration>,
    /// Stop once the estimated relative RMS error of the image ([`Film::error`]) is at
    /// or below this.
    pub noise: Option<f64>,
}

/// Why a render stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Stopped {
    /// Every sample per pixel the scene asks for was taken.
    Samples,
    /// The time limit was reached.
    TimeLimit,
    /// The noise target was reached.
    Noise,
    /// [`Progress::cancel`] was set.
    Cancelled,
}

/// A progressive render's outcome.
#[derive(Clone, Debug)]
pub struct Outcome {
    /// The image.
    pub image: Image,
    /// Its statistics.
    pub stats: RenderStats,
    /// Samples every pixel got.
    pub spp: u32,
    /// Why it stopped.
    pub stopped: Stopped,
    /// The estimated relative RMS error at the end (`None` without a noise target or
    /// before two samples a pixel).
    pub error: Option<f64>,
    /// Noise passes run.
    pub passes: u32,
}

/// One tile of the film with its running sums.
struct Tile {
    lo: UVec2,
    hi: UVec2,
    buf: PixelBuffer,
    /// Per pixel: Σ x and Σ x² of the samples' weighted luminance x = w·Y(L), for the
    /// variance (kept only with a noise target).
    moments: Vec<[f64; 2]>,
    stats: RenderStats,
}

/// The film of a progressive render between chunks.
pub struct Film<'a> {
    tiles: &'a [Tile],
    size: UVec2,
    imaging_ratio: f32,
    /// Samples each pixel has.
    pub spp: u32,
    /// Seconds rendered so far.
    pub seconds: f64,
}

impl Film<'_> {
    /// The image so far.
    pub fn image(&self) -> Image {
        assemble(self.tiles, self.size, self.imaging_ratio)
    }

    /// The estimated relative RMS error of the image so far, from each pixel's sample
    /// variance: `sqrt(mean over pixels of Var[mean] / (mean² + ε))` on luminance, the
    /// expected value of [`relative_rms_error`] against the converged image. `None`
    /// without a noise target (no moments kept) or before two samples a pixel.
    pub fn error(&self) -> Option<f64> {
        estimate_error(self.tiles, self.spp, self.imaging_ratio)
    }
}

/// The relative RMS error of `image` against `reference` (same size): `sqrt(mean over
/// pixels of (Y - Y_ref)² / (Y_ref² + ε))` on luminance. What a noise target bounds.
pub fn relative_rms_error(image: &[f32], reference: &[f32]) -> f64 {
    let n = (image.len() / 3).max(1);
    let sum: f64 = image
        .chunks_exact(3)
        .zip(reference.chunks_exact(3))
        .map(|(a, r)| {
            let y = luminance(Vec3::new(a[0], a[1], a[2])) as f64;
            let yr = luminance(Vec3::new(r[0], r[1], r[2])) as f64;
            (y - yr).powi(2) / (yr * yr + REL_EPSILON)
        })
        .sum();
    (sum / n as f64).sqrt()
}

fn estimate_error(tiles: &[Tile], spp: u32, ratio: f32) -> Option<f64> {
    if spp < 2 || tiles.iter().any(|t| t.moments.is_empty()) {
        return None;
    }
    let n = spp as f64;
    let k = ratio as f64;
    // Per pixel: the mean and the variance of the mean (NaN: no weight).
    let pixels: Vec<(f64, f64)> = tiles
        .iter()
        .flat_map(|t| t.buf.sums.iter().zip(&t.moments))
        .map(|(s, m)| {
            let w = s[3] / n;
            if w <= 0.0 {
                return (f64::NAN, 0.0);
            }
            let mean_x = m[0] / n;
            let var_x = ((m[1] / n - mean_x * mean_x) * n / (n - 1.0)).max(0.0);
            // The pixel's value is Σx / Σw (scaled by the imaging ratio); its variance is
            // that of the mean of x over the mean weight squared.
            (k * mean_x / w, k * k * var_x / n / (w * w))
        })
        .collect();
    Some(relative_error(&pixels))
}

/// `sqrt(mean over pixels of Var[mean] / (mean² + ε))` for `pixels` (mean, variance of
/// the mean; a NaN mean: a pixel without weight, counted as error-free).
///
/// Where noise is heavy-tailed (rare very bright paths, as killeroo-simple's: two 64-spp
/// renders differ by a relative RMS of 6.5, two 1024-spp ones by 0.40), no estimate from
/// the samples so far sees the paths not yet taken, and a target is reached before the
/// error against a longer render is that low; a 3×3 mean or median of the means in the
/// denominator did not change that.
pub fn relative_error(pixels: &[(f64, f64)]) -> f64 {
    let sum: f64 = pixels
        .iter()
        .filter(|(m, v)| !m.is_nan() && *v > 0.0)
        .map(|(m, v)| v / (m * m + REL_EPSILON))
        .sum();
    (sum / pixels.len().max(1) as f64).sqrt()
}

fn assemble(tiles: &[Tile], size: UVec2, ratio: f32) -> Image {
    let mut rgb = vec![0.0f32; size.x as usize * size.y as usize * 3];
    for t in tiles {
        let v = t.buf.resolve(ratio);
        let w = (t.hi.x - t.lo.x) as usize;
        for y in 0..(t.hi.y - t.lo.y) as usize {
            let at = ((t.lo.y as usize + y) * size.x as usize + t.lo.x as usize) * 3;
            rgb[at..at + 3 * w].copy_from_slice(&v[3 * w * y..3 * w * (y + 1)]);
        }
    }
    Image {
        width: size.x,
        height: size.y,
        rgb,
    }
}

/// Samples `from..to` of every pixel of a tile.
fn render_chunk(scene: &Scene, t: &mut Tile, from: u32, to: u32, progress: &Progress) {
    let origin = scene.film.bounds.min;
    let keep_moments = !t.moments.is_empty();
    for y in t.lo.y..t.hi.y {
        if progress.cancel.load(Ordering::Relaxed) {
            return;
        }
        for x in t.lo.x..t.hi.x {
            let local = UVec2::new(x - t.lo.x, y - t.lo.y);
            let i = (local.y * t.buf.size.x + local.x) as usize;
            for s in from..to {
                let (l, w) = render_sample(scene, origin + UVec2::new(x, y), s, &mut t.stats);
                t.buf.add(local, l, w);
                if keep_moments {
                    let v = (w * luminance(l)) as f64;
                    t.moments[i][0] += v;
                    t.moments[i][1] += v * v;
                }
            }
        }
        progress.samples_done.fetch_add(
            (t.hi.x - t.lo.x) as u64 * (to - from) as u64,
            Ordering::Relaxed,
        );
    }
}

/// Samples of the next noise pass: what the estimate says the target needs (the error
/// falls as one over the square root of the samples), at least one sample and at most
/// as many as were taken (a first estimate is rough), within what is left.
pub fn next_pass(spp_done: u32, error: Option<f64>, target: Option<f64>, spp_total: u32) -> u32 {
    let left = spp_total - spp_done;
    let (Some(e), Some(t)) = (error, target) else {
        // Before a noise estimate (two samples): one sample at a time; without a target,
        // one pass of everything.
        return if target.is_some() { 1.min(left) } else { left };
    };
    let need = (spp_done as f64 * (e / t).powi(2)).ceil() as u64;
    let more = need
        .saturating_sub(spp_done as u64)
        .clamp(1, spp_done.max(1) as u64);
    (more as u32).min(left)
}

/// The noise estimate of a render made in passes whose samples are not seen one by one
/// (a distributed render's film is the sum of its Accum workers' sums): the batch-means
/// estimator. Each pass `b` of `n_b` samples gives a pixel mean `m_b`; with `N = Σ n_b`
/// and `m = Σ n_b m_b / N`, `Σ n_b (m_b − m)² / (B − 1)` estimates a sample's variance
/// without bias, so `Var[m]` is that over `N`. A pixel's estimate has few degrees of
/// freedom, but the image's error is their mean over every pixel, as in [`Film::error`].
pub struct BatchNoise {
    /// Per pixel: Σ n_b·m_b, Σ n_b·m_b², Σ n_b over the passes where it had weight.
    sums: Vec<[f64; 3]>,
    batches: u32,
}

impl BatchNoise {
    /// No passes yet, for a film of `size`.
    pub fn new(size: UVec2) -> BatchNoise {
        BatchNoise {
            sums: vec![[0.0; 3]; size.x as usize * size.y as usize],
            batches: 0,
        }
    }

    /// Add a pass of `n` samples a pixel whose film sums are `pass`.
    pub fn add(&mut self, pass: &PixelBuffer, n: u32, imaging_ratio: f32) {
        let means = pass.sums.iter().map(|s| {
            (s[3] > 0.0).then(|| {
                let rgb = crate::film::resolve_pixel(s, imaging_ratio);
                luminance(Vec3::new(rgb[0], rgb[1], rgb[2])) as f64
            })
        });
        self.add_means(means, n);
    }

    /// Add a pass of `n` samples a pixel given as each pixel's mean luminance (`None`: no
    /// weight in the pass), for a render that sees the image so far rather than each
    /// pass's sums (the orchestrator: [`Self::add`]'s means from two images' difference).
    pub fn add_means(&mut self, means: impl Iterator<Item = Option<f64>>, n: u32) {
        let n = n as f64;
        for (acc, m) in self.sums.iter_mut().zip(means) {
            let Some(m) = m else { continue };
            acc[0] += n * m;
            acc[1] += n * m * m;
            acc[2] += n;
        }
        self.batches += 1;
    }

    /// The estimated relative RMS error of the image of the passes so far (as
    /// [`Film::error`], [`relative_error`]); `None` before two passes.
    pub fn error(&self) -> Option<f64> {
        if self.batches < 2 {
            return None;
        }
        let b = self.batches as f64;
        let pixels: Vec<(f64, f64)> = self
            .sums
            .iter()
            .map(|s| {
                if s[2] <= 0.0 {
                    return (f64::NAN, 0.0);
                }
                let m = s[0] / s[2];
                let spread = (s[1] - s[2] * m * m).max(0.0);
                (m, spread / (b - 1.0) / s[2])
            })
            .collect();
        Some(relative_error(&pixels))
    }
}

/// What a chunk costs: `overhead + n · per_spp` seconds for `n` samples a pixel. The
/// overhead is what a chunk pays whatever its size (a distributed render's pipeline
/// filling and draining, the films committed and assembled; about nothing in one
/// process).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ChunkCost {
    /// Seconds a chunk takes besides its samples.
    pub overhead: f64,
    /// Seconds a sample per pixel takes.
    pub per_spp: f64,
}

impl ChunkCost {
    /// The cost fitted to chunks rendered, `(samples a pixel, seconds)` in order: a line
    /// through the last two of different sizes, or, before there are two, all of the
    /// last one's time taken as its samples'. `None` before any chunk.
    pub fn fit(seen: &[(u32, f64)]) -> Option<ChunkCost> {
        let &(n2, t2) = seen.last()?;
        let flat = ChunkCost {
            overhead: 0.0,
            per_spp: t2 / n2.max(1) as f64,
        };
        let Some(&(n1, t1)) = seen.iter().rev().find(|(n, _)| *n != n2) else {
            return Some(flat);
        };
        let per_spp = (t2 - t1) / (n2 as f64 - n1 as f64);
        if per_spp.is_nan() || per_spp <= 0.0 {
            return Some(flat);
        }
        Some(ChunkCost {
            overhead: (t2 - per_spp * n2 as f64).max(0.0),
            per_spp,
        })
    }
}

/// Samples a pixel of the next chunk: about `chunk_seconds` at `cost` (one sample while
/// that is not known), no more than fit in what is left of `time_limit` after `elapsed`
/// seconds; `None` once not one more fits.
pub fn next_chunk(
    cost: Option<ChunkCost>,
    chunk_seconds: f64,
    time_limit: Option<Duration>,
    elapsed: f64,
) -> Option<u32> {
    let Some(c) = cost else { return Some(1) };
    let samples = |seconds: f64| ((seconds - c.overhead) / c.per_spp).floor();
    let mut chunk = samples(chunk_seconds).max(1.0) as u32;
    if let Some(limit) = time_limit {
        let fits = samples(limit.as_secs_f64() - elapsed);
        if fits < 1.0 {
            return None;
        }
        chunk = chunk.min(fits as u32);
    }
    Some(chunk)
}

/// A render made in passes and chunks ([`run_passes`] drives it): the single process's
/// tiles, or a distributed render's jobs of samples.
pub trait Passes {
    /// Why rendering a chunk failed.
    type Error;
    /// Render samples `from..to` of every pixel (the next chunk); `false`: cancelled.
    fn chunk(&mut self, from: u32, to: u32) -> Result<bool, Self::Error>;
    /// The estimated relative RMS error with `spp` samples a pixel, after a pass.
    fn error(&self, spp: u32) -> Option<f64>;
}

/// Where a pass schedule stopped.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Schedule {
    /// Samples every pixel got.
    pub spp: u32,
    /// Why it stopped.
    pub stopped: Stopped,
    /// The last pass's error estimate.
    pub error: Option<f64>,
    /// Noise passes run.
    pub passes: u32,
}

/// The pass and chunk schedule of a render made in passes, one step at a time: which
/// samples to render next, or why to stop. [`run_passes`] drives it in a loop; the
/// orchestrator, which hears of a chunk's end from its workers, calls it then.
#[derive(Clone, Debug)]
pub struct PassSchedule {
    spp_total: u32,
    budget: Budget,
    chunk_seconds: f64,
    done: u32,
    pass_end: u32,
    passes: u32,
    error: Option<f64>,
    /// The chunks rendered: samples a pixel and seconds.
    seen: Vec<(u32, f64)>,
    stopped: Option<Stopped>,
}

impl PassSchedule {
    /// A render of `spp_total` samples a pixel within `budget`, in chunks of about
    /// `chunk_seconds`.
    pub fn new(spp_total: u32, budget: Budget, chunk_seconds: f64) -> PassSchedule {
        PassSchedule::resumed(spp_total, budget, chunk_seconds, 0)
    }

    /// [`PassSchedule::new`] with `done` samples a pixel already taken (a render
    /// continued from its journal: the noise estimate starts again).
    pub fn resumed(spp_total: u32, budget: Budget, chunk_seconds: f64, done: u32) -> PassSchedule {
        PassSchedule {
            spp_total,
            budget,
            chunk_seconds,
            done: done.min(spp_total),
            pass_end: done.min(spp_total),
            passes: 0,
            error: None,
            seen: Vec::new(),
            stopped: None,
        }
    }

    /// The samples of the next chunk, or why the render stops, `elapsed` seconds after
    /// the budget's start; at a pass's end `error(spp)` estimates the noise.
    pub fn next(
        &mut self,
        elapsed: f64,
        error: &mut dyn FnMut(u32) -> Option<f64>,
    ) -> Result<std::ops::Range<u32>, Stopped> {
        if let Some(s) = self.stopped {
            return Err(s);
        }
        if self.done >= self.pass_end {
            if self.passes > 0 || self.done > 0 {
                // A pass ended.
                self.passes += 1;
                self.error = error(self.done);
                if let (Some(e), Some(t)) = (self.error, self.budget.noise)
                    && e <= t
                {
                    return self.stop(Stopped::Noise);
                }
            }
            if self.done >= self.spp_total {
                return self.stop(Stopped::Samples);
            }
            self.pass_end =
                self.done + next_pass(self.done, self.error, self.budget.noise, self.spp_total);
        }
        let cost = ChunkCost::fit(&self.seen);
        let Some(mut chunk) = next_chunk(cost, self.chunk_seconds, self.budget.time_limit, elapsed)
        else {
            return self.stop(Stopped::TimeLimit);
        };
        // Until two chunks of different sizes tell the overhead from the samples' time,
        // the next is twice the last where the time left allows: a chunk whose time is
        // mostly overhead would otherwise look like slow samples, and stay one sample.
        let one_size = self.seen.windows(2).all(|w| w[0].0 == w[1].0);
        if let (Some(&(last, _)), true) = (self.seen.last(), one_size) {
            let fits = next_chunk(cost, f64::INFINITY, self.budget.time_limit, elapsed);
            chunk = chunk.max(last.saturating_mul(2)).min(fits.unwrap_or(chunk));
        }
        Ok(self.done..self.done.saturating_add(chunk).min(self.pass_end))
    }

    /// Whether the next step reads the noise estimate (a noise pass ended): the caller
    /// must have the image of the samples so far before it asks. Otherwise the next
    /// chunk can go out while that image is still being made.
    pub fn needs_image(&self) -> bool {
        self.stopped.is_none() && self.budget.noise.is_some() && self.done >= self.pass_end
    }

    /// The chunk `samples` was rendered in `seconds`.
    pub fn finished(&mut self, samples: std::ops::Range<u32>, seconds: f64) {
        let n = samples.end.saturating_sub(samples.start).max(1);
        self.seen.push((n, seconds));
        self.done = samples.end;
    }

    /// Stop at the next step (the render was cancelled).
    pub fn cancel(&mut self) {
        self.stopped = Some(Stopped::Cancelled);
    }

    fn stop(&mut self, why: Stopped) -> Result<std::ops::Range<u32>, Stopped> {
        self.stopped = Some(why);
        Err(why)
    }

    /// Where it stands: samples a pixel taken, why it stopped (once it did), the last
    /// error estimate and the passes run.
    pub fn state(&self) -> Schedule {
        Schedule {
            spp: self.done,
            stopped: self.stopped.unwrap_or(Stopped::Samples),
            error: self.error,
            passes: self.passes,
        }
    }
}

/// Render `r` in passes ([`next_pass`]) of chunks ([`next_chunk`]) until `spp_total`
/// samples a pixel are taken or `budget` says stop, its time limit counted from `start`:
/// the schedule ([`PassSchedule`]) shared by the single process, `render --workers N`
/// and the orchestrator, so that the same budget stops each at the same samples.
pub fn run_passes<P: Passes>(
    r: &mut P,
    spp_total: u32,
    budget: &Budget,
    chunk_seconds: f64,
    start: Instant,
) -> Result<Schedule, P::Error> {
    let mut s = PassSchedule::new(spp_total, *budget, chunk_seconds);
    loop {
        let next = s.next(start.elapsed().as_secs_f64(), &mut |spp| r.error(spp));
        let Ok(chunk) = next else {
            return Ok(s.state());
        };
        let t0 = Instant::now();
        let went_on = r.chunk(chunk.start, chunk.end)?;
        s.finished(chunk, t0.elapsed().as_secs_f64());
        if !went_on {
            s.cancel();
        }
    }
}

/// The single process's film in passes: its tiles, rendered on the current rayon pool.
struct TilePasses<'a, 'f> {
    scene: &'a Scene,
    tiles: Vec<Tile>,
    progress: &'a Progress,
    start: Instant,
    on_chunk: &'a mut (dyn FnMut(&Film) + Send + 'f),
}

impl Passes for TilePasses<'_, '_> {
    type Error = std::convert::Infallible;

    fn chunk(&mut self, from: u32, to: u32) -> Result<bool, Self::Error> {
        let (scene, progress) = (self.scene, self.progress);
        self.tiles
            .par_iter_mut()
            .for_each(|t| render_chunk(scene, t, from, to, progress));
        if progress.cancel.load(Ordering::Relaxed) {
            return Ok(false);
        }
        (self.on_chunk)(&Film {
            tiles: &self.tiles,
            size: scene.film.bounds.size(),
            imaging_ratio: scene.film.imaging_ratio,
            spp: to,
            seconds: self.start.elapsed().as_secs_f64(),
        });
        Ok(true)
    }

    fn error(&self, spp: u32) -> Option<f64> {
        estimate_error(&self.tiles, spp, self.scene.film.imaging_ratio)
    }
}

/// Render `scene` on `threads` threads (0: all cores) in passes until its samples are
/// taken or `budget` says stop. `on_chunk` sees the film after every chunk of about
/// `chunk_seconds` (a preview writer resolves it there); it does not change the image.
pub fn render_progressive(
    scene: &Scene,
    threads: usize,
    progress: &Progress,
    budget: &Budget,
    chunk_seconds: f64,
    on_chunk: &mut (dyn FnMut(&Film) + Send),
) -> Result<Outcome, rayon::ThreadPoolBuildError> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()?;
    Ok(pool.install(|| run(scene, progress, budget, chunk_seconds, on_chunk)))
}

fn run(
    scene: &Scene,
    progress: &Progress,
    budget: &Budget,
    chunk_seconds: f64,
    on_chunk: &mut (dyn FnMut(&Film) + Send),
) -> Outcome {
    let start = Instant::now();
    let size = scene.film.bounds.size();
    let spp_total = scene.settings.spp;
    let ratio = scene.film.imaging_ratio;
    progress.samples_total.store(
        scene.film.bounds.area() * spp_total as u64,
        Ordering::Relaxed,
    );
    let mut tiles: Vec<Tile> = Vec::new();
    for ty in 0..size.y.div_ceil(TILE) {
        for tx in 0..size.x.div_ceil(TILE) {
            let lo = UVec2::new(tx * TILE, ty * TILE);
            let hi = (lo + UVec2::splat(TILE)).min(size);
            let n = ((hi.x - lo.x) * (hi.y - lo.y)) as usize;
            tiles.push(Tile {
                lo,
                hi,
                buf: PixelBuffer::new(hi - lo),
                moments: if budget.noise.is_some() {
                    vec![[0.0; 2]; n]
                } else {
                    Vec::new()
                },
                stats: RenderStats::default(),
            });
        }
    }
    let mut r = TilePasses {
        scene,
        tiles,
        progress,
        start,
        on_chunk,
    };
    let Ok(mut sched) = run_passes(&mut r, spp_total, budget, chunk_seconds, start);
    let tiles = r.tiles;
    if budget.noise.is_some() && sched.error.is_none() {
        sched.error = estimate_error(&tiles, sched.spp, ratio);
    }
    let mut stats = RenderStats::default();
    for t in &tiles {
        stats.samples += t.stats.samples;
        stats.paths += t.stats.paths;
        stats.rays += t.stats.rays;
        stats.bad_samples += t.stats.bad_samples;
    }
    stats.seconds = start.elapsed().as_secs_f64();
    Outcome {
        image: assemble(&tiles, size, ratio),
        stats,
        spp: sched.spp,
        stopped: sched.stopped,
        error: sched.error,
        passes: sched.passes,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A render whose error after `n` samples is `1/sqrt(n)`, recording its chunks.
    struct Fake {
        chunks: Vec<(u32, u32)>,
        cancel_at: Option<u32>,
    }

    impl Passes for Fake {
        type Error = String;
        fn chunk(&mut self, from: u32, to: u32) -> Result<bool, String> {
            self.chunks.push((from, to));
            Ok(self.cancel_at.is_none_or(|c| to < c))
        }
        fn error(&self, spp: u32) -> Option<f64> {
            (spp >= 2).then(|| 1.0 / (spp as f64).sqrt())
        }
    }

    fn fake(cancel_at: Option<u32>) -> Fake {
        Fake {
            chunks: Vec::new(),
            cancel_at,
        }
    }

    /// Chunks follow one another from sample 0 to `spp` without gap or overlap.
    fn contiguous(chunks: &[(u32, u32)], spp: u32) {
        let mut at = 0;
        for &(a, b) in chunks {
            assert_eq!(a, at, "{chunks:?}");
            assert!(b > a, "{chunks:?}");
            at = b;
        }
        assert_eq!(at, spp, "{chunks:?}");
    }

    #[test]
    fn the_pass_schedule_stops_on_samples_noise_time_or_cancel() {
        let t0 = Instant::now();
        // No budget: every sample, one pass.
        let mut r = fake(None);
        let s = run_passes(&mut r, 64, &Budget::default(), 10.0, t0).unwrap();
        assert_eq!((s.spp, s.stopped, s.passes), (64, Stopped::Samples, 1));
        contiguous(&r.chunks, 64);
        // A noise target of 0.1 needs 100 samples: the passes stop at the first
        // estimate at or below it, having at most doubled the samples each pass.
        let mut r = fake(None);
        let noise = Budget {
            noise: Some(0.1),
            ..Budget::default()
        };
        let s = run_passes(&mut r, 1024, &noise, 10.0, t0).unwrap();
        assert_eq!(s.stopped, Stopped::Noise);
        assert!((100..=200).contains(&s.spp), "{s:?}");
        assert!(s.error.is_some_and(|e| e <= 0.1), "{s:?}");
        contiguous(&r.chunks, s.spp);
        // The same target is never reached within 50 samples: all of them.
        let mut r = fake(None);
        let s = run_passes(&mut r, 50, &noise, 10.0, t0).unwrap();
        assert_eq!((s.spp, s.stopped), (50, Stopped::Samples));
        // A time limit already spent: the first sample is still taken (the first chunk
        // is one sample while its time is unknown), then nothing more fits.
        let mut r = fake(None);
        let spent = Budget {
            time_limit: Some(Duration::ZERO),
            ..Budget::default()
        };
        let s = run_passes(&mut r, 64, &spent, 10.0, t0).unwrap();
        assert_eq!(
            (s.spp, s.stopped),
            (1, Stopped::TimeLimit),
            "{:?}",
            r.chunks
        );
        // Cancelled in a chunk: it stops after that chunk.
        let mut r = fake(Some(3));
        let s = run_passes(&mut r, 64, &noise, 10.0, t0).unwrap();
        assert_eq!(s.stopped, Stopped::Cancelled);
        assert_eq!(s.spp, r.chunks.last().unwrap().1);
        assert!(s.spp >= 3);
        contiguous(&r.chunks, s.spp);
    }

    #[test]
    fn noise_passes_grow_with_the_estimate_and_stay_within_the_samples() {
        // No target: one pass of everything.
        assert_eq!(next_pass(0, None, None, 64), 64);
        // A target, before an estimate: a sample at a time.
        assert_eq!(next_pass(0, None, Some(0.1), 64), 1);
        assert_eq!(next_pass(1, None, Some(0.1), 64), 1);
        // Twice the target's error needs four times the samples: at most doubling.
        assert_eq!(next_pass(8, Some(0.2), Some(0.1), 64), 8);
        // 1.1x the target: 21 % more.
        assert_eq!(next_pass(100, Some(0.11), Some(0.1), 1000), 21);
        // Never beyond the scene's samples.
        assert_eq!(next_pass(60, Some(0.2), Some(0.1), 64), 4);
    }

    #[test]
    fn chunks_last_the_interval_within_the_time_left() {
        let cost = |overhead, per_spp| Some(ChunkCost { overhead, per_spp });
        // Before a time per sample: one sample.
        assert_eq!(next_chunk(None, 5.0, None, 0.0), Some(1));
        // 0.1 s a sample: 50 samples in 5 s, 10 in the 1 s left of a limit.
        assert_eq!(next_chunk(cost(0.0, 0.1), 5.0, None, 0.0), Some(50));
        let limit = Some(Duration::from_secs(10));
        assert_eq!(next_chunk(cost(0.0, 0.1), 5.0, limit, 9.0), Some(10));
        // Not one more sample fits.
        assert_eq!(next_chunk(cost(0.0, 0.1), 5.0, limit, 9.95), None);
        // A sample longer than the interval still makes a chunk of one.
        assert_eq!(next_chunk(cost(0.0, 9.0), 5.0, None, 0.0), Some(1));
        // 3 s of overhead a chunk: 20 samples in 5 s, and 2 s left hold none.
        assert_eq!(next_chunk(cost(3.0, 0.1), 5.0, None, 0.0), Some(20));
        assert_eq!(next_chunk(cost(3.0, 0.1), 5.0, limit, 8.0), None);
    }

    #[test]
    fn a_chunks_overhead_is_told_from_its_samples_time() {
        assert_eq!(ChunkCost::fit(&[]), None);
        // One chunk: all of its time is its samples'.
        let one = ChunkCost::fit(&[(1, 3.4)]).unwrap();
        assert_eq!((one.overhead, one.per_spp), (0.0, 3.4));
        // 1 sample in 3.4 s and 2 in 3.8 s: 3 s a chunk, 0.4 s a sample.
        let two = ChunkCost::fit(&[(1, 3.4), (2, 3.8), (2, 3.8)]).unwrap();
        assert!((two.overhead - 3.0).abs() < 1e-9 && (two.per_spp - 0.4).abs() < 1e-9);
        // A larger chunk that took less time (noise): no line, the last chunk's rate.
        let noisy = ChunkCost::fit(&[(1, 3.4), (2, 3.0)]).unwrap();
        assert_eq!((noisy.overhead, noisy.per_spp), (0.0, 1.5));
        // The schedule: a first chunk of one sample that took 3.4 s would make the next
        // one sample again; it doubles instead, within the time left.
        let mut s = PassSchedule::new(96, Budget::default(), 4.0);
        assert_eq!(s.next(0.0, &mut |_| None), Ok(0..1));
        s.finished(0..1, 3.4);
        assert_eq!(s.next(3.4, &mut |_| None), Ok(1..3));
        s.finished(1..3, 3.8);
        // Now 3 s a chunk and 0.4 s a sample: (4 - 3) / 0.4 = 2 samples.
        assert_eq!(s.next(7.2, &mut |_| None), Ok(3..5));
    }

    #[test]
    fn the_schedule_says_when_its_next_step_reads_the_image() {
        // A noise target: the error is asked for at each pass's end, and only there; a
        // chunk within a pass can go out before the image of the last one is made.
        let budget = Budget {
            time_limit: None,
            noise: Some(1e-9),
        };
        let mut s = PassSchedule::new(64, budget, 1e-12);
        let mut next = s.next(0.0, &mut |_| None);
        let (mut asked_at, mut steps) = (0, 0);
        while let Ok(chunk) = next {
            s.finished(chunk, 0.01);
            let needs = s.needs_image();
            let mut asked = false;
            next = s.next(0.0, &mut |_| {
                asked = true;
                Some(1.0)
            });
            assert_eq!(asked, needs, "after {} samples", s.state().spp);
            asked_at += usize::from(asked);
            steps += 1;
        }
        assert!(asked_at >= 2 && steps > asked_at, "{asked_at} of {steps}");
        // No noise target: never.
        let mut s = PassSchedule::new(8, Budget::default(), 1e-12);
        while let Ok(chunk) = s.next(0.0, &mut |_| None) {
            s.finished(chunk, 0.01);
            assert!(!s.needs_image());
        }
    }

    #[test]
    fn batch_means_estimate_the_variance_of_the_mean() {
        // One pixel, passes of 1, 1 and 2 samples with means 1, 3 and 2 (weight 1):
        // m = 2, Σ n_b (m_b − m)² = 1 + 1 + 0 = 2, over B − 1 = 2 passes: σ² = 1,
        // Var[m] = 1/4, relative to m² + ε.
        let mut noise = BatchNoise::new(UVec2::new(1, 1));
        let pass = |y: f64, n: f64| PixelBuffer {
            size: UVec2::new(1, 1),
            sums: vec![[y * n, y * n, y * n, n]],
        };
        noise.add(&pass(1.0, 1.0), 1, 1.0);
        assert_eq!(noise.error(), None, "one pass says nothing");
        noise.add(&pass(3.0, 1.0), 1, 1.0);
        noise.add(&pass(2.0, 2.0), 2, 1.0);
        let want = (0.25 / (4.0 + REL_EPSILON)).sqrt();
        let got = noise.error().unwrap();
        assert!((got - want).abs() < 1e-5, "{got} vs {want}");
    }

    #[test]
    fn the_relative_error_is_zero_for_equal_images_and_scales_with_the_difference() {
        let r = vec![1.0f32; 30];
        assert_eq!(relative_rms_error(&r, &r), 0.0);
        let a: Vec<f32> = r.iter().map(|v| v * 1.1).collect();
        let e = relative_rms_error(&a, &r);
        assert!(
            (e - 0.1 / (1.0f64 + REL_EPSILON).sqrt()).abs() < 1e-6,
            "{e}"
        );
    }
}
