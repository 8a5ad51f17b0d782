//! The single-process renderer: tiles of pixels rendered in parallel, each pixel's
//! samples in order, so the image is bit-identical whatever the number of threads.

use crate::film::PixelBuffer;
use crate::integrator::{RayCounts, li};
use crate::scene::Scene;
use glam::{UVec2, Vec3};
use rayon::prelude::*;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Instant;

/// Tile edge in pixels: small enough to balance load, large enough to amortise setup.
pub const TILE: u32 = 16;

/// Shared progress of a render, read by the CLI's progress bar from another thread.
#[derive(Debug, Default)]
pub struct Progress {
    /// Camera samples finished so far.
    pub samples_done: AtomicU64,
    /// Camera samples in the whole render.
    pub samples_total: AtomicU64,
    /// Set to stop the render early.
    pub cancel: AtomicBool,
}

/// What a render produced besides the image.
#[derive(Clone, Debug, Default)]
pub struct RenderStats {
    /// Camera samples taken.
    pub samples: u64,
    /// Paths traced (one per camera sample).
    pub paths: u64,
    /// Ray queries.
    pub rays: RayCounts,
    /// Samples whose radiance was NaN or infinite (discarded, as pbrt does).
    pub bad_samples: u64,
    /// Seconds spent in the render loop.
    pub seconds: f64,
}

/// A rendered image: linear RGB, row-major, top row first.
#[derive(Clone, Debug)]
pub struct Image {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// 3 floats per pixel.
    pub rgb: Vec<f32>,
}

/// Render `scene` on `threads` threads (0: all cores).
pub fn render(
    scene: &Scene,
    threads: usize,
    progress: &Progress,
) -> Result<(Image, RenderStats), rayon::ThreadPoolBuildError> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()?;
    Ok(pool.install(|| render_in_pool(scene, progress)))
}

fn render_in_pool(scene: &Scene, progress: &Progress) -> (Image, RenderStats) {
    let start = Instant::now();
    let b = scene.film.bounds;
    let size = b.size();
    let spp = scene.settings.spp;
    progress
        .samples_total
        .store(b.area() * spp as u64, Ordering::Relaxed);
    let tiles_x = size.x.div_ceil(TILE);
    let tiles_y = size.y.div_ceil(TILE);
    let tiles: Vec<(UVec2, UVec2)> = (0..tiles_y)
        .flat_map(|ty| (0..tiles_x).map(move |tx| (tx, ty)))
        .map(|(tx, ty)| {
            let lo = UVec2::new(tx * TILE, ty * TILE);
            let hi = (lo + UVec2::splat(TILE)).min(size);
            (lo, hi)
        })
        .collect();
    // Each tile is resolved as it finishes: only its pixels' values are kept (12 bytes a
    // pixel, not the 32 of its sums), then copied into the image.
    let ratio = scene.film.imaging_ratio;
    let results: Vec<(Vec<f32>, RenderStats)> = tiles
        .par_iter()
        .map(|&(lo, hi)| {
            let (buf, st) = render_tile(scene, lo, hi, progress);
            (buf.resolve(ratio), st)
        })
        .collect();
    let mut rgb = vec![0.0f32; size.x as usize * size.y as usize * 3];
    let mut stats = RenderStats::default();
    for ((lo, hi), (tile, st)) in tiles.iter().zip(results) {
        let w = (hi.x - lo.x) as usize;
        for y in 0..(hi.y - lo.y) as usize {
            let at = ((lo.y as usize + y) * size.x as usize + lo.x as usize) * 3;
            rgb[at..at + 3 * w].copy_from_slice(&tile[3 * w * y..3 * w * (y + 1)]);
        }
        stats.samples += st.samples;
        stats.paths += st.paths;
        stats.rays += st.rays;
        stats.bad_samples += st.bad_samples;
    }
    stats.seconds = start.elapsed().as_secs_f64();
    (
        Image {
            width: size.x,
            height: size.y,
            rgb,
        },
        stats,
    )
}

/// Render one tile: pixels [lo, hi) of the crop window.
fn render_tile(
    scene: &Scene,
    lo: UVec2,
    hi: UVec2,
    progress: &Progress,
) -> (PixelBuffer, RenderStats) {
    let mut buf = PixelBuffer::new(hi - lo);
    let mut st = RenderStats::default();
    let spp = scene.settings.spp;
    let origin = scene.film.bounds.min;
    for y in lo.y..hi.y {
        if progress.cancel.load(Ordering::Relaxed) {
            break;
        }
        for x in lo.x..hi.x {
            let pixel = origin + UVec2::new(x, y);
            for s in 0..spp {
                let (l, w) = render_sample(scene, pixel, s, &mut st);
                buf.add(UVec2::new(x - lo.x, y - lo.y), l, w);
            }
        }
        progress
            .samples_done
            .fetch_add((hi.x - lo.x) as u64 * spp as u64, Ordering::Relaxed);
    }
    (buf, st)
}

/// One camera sample of `pixel`: its radiance (clamped as the film asks) and filter
/// weight.
pub fn render_sample(scene: &Scene, pixel: UVec2, index: u32, st: &mut RenderStats) -> (Vec3, f32) {
    let (ray, path) = scene.camera_path(pixel, index);
    let w = path.weight;
    let mut l = li(scene, ray, path, &mut st.rays);
    st.samples += 1;
    st.paths += 1;
    if !l.is_finite() {
        st.bad_samples += 1;
        l = Vec3::ZERO;
    }
    let m = l.max_element();
    if m > scene.film.max_component {
        l *= scene.film.max_component / m;
    }
    (l, w)
}
