//! `rayfarm render --workers N`: the embedded distributed renderer. The scene (a pbrt-v4
//! file, cut into treelets in memory, or a prepared scene from a store) is rendered by N
//! worker threads that each hold only their treelets and pass rays in bags.

use crate::prepare::{is_prepared, open_prepared};
use crate::render::{RenderArgs, Watch, output_paths, say_stopped, write_outputs};
use crate::size::{parse_size, show_size};
use anyhow::{Context, Result, anyhow, bail};
use rayfarm_render::builder::{Overrides, load_scene};
use rayfarm_render::diag::Diagnostics;
use rayfarm_render::distributed::allocate::{Allocation, ServiceLoad};
use rayfarm_render::distributed::bag::Codec;
use rayfarm_render::distributed::embedded::{
    DistOptions, paging, render_embedded, render_embedded_budgeted,
};
use rayfarm_render::distributed::forecast::{Forecast, Forecaster, ProfileRun, Runtime};
use rayfarm_render::distributed::job::{RunStats, apply_overrides};
use rayfarm_render::distributed::queue::MemQueue;
use rayfarm_render::film::PixelBuffer;
use rayfarm_render::prepared::BlobIoError;
use rayfarm_render::prepared::blob::BlobBytes;
use rayfarm_render::prepared::write::MIN_TREELET_BYTES;
use rayfarm_render::prepared::{AlignedBuf, Manifest, PrepareOptions, prepare};
use rayfarm_render::progressive::Stopped;
use rayfarm_render::render::Image;
use rayfarm_render::scene::Scene;
use rayfarm_store::BlobStore;
use rayfarm_telemetry::cpu::process_cpu_seconds;
use serde::Serialize;
use std::collections::HashMap;
use std::time::Instant;

/// How far a render went.
struct Reached {
    spp: u32,
    stopped: Stopped,
    error: Option<f64>,
}

/// The statistics file of a distributed render.
#[derive(Serialize)]
struct DistStats<'a> {
    scene: String,
    output: String,
    width: u32,
    height: u32,
    spp: u32,
    workers: u32,
    treelets: usize,
    paths: u64,
    rays_traced: u64,
    closest_hit_rays: u64,
    shadow_rays: u64,
    ray_transfers: u64,
    ray_transfers_per_path: f64,
    bags: u64,
    bytes_uncompressed: u64,
    bytes_compressed: u64,
    bytes_per_ray_transfer: f64,
    codec: String,
    bag_bytes: usize,
    allocation: &'a Allocation,
    allocation_summary: String,
    /// Samples every pixel got (less than `spp` when a budget stopped the render).
    spp_reached: u32,
    /// Why the render stopped: samples, time-limit, noise or cancelled.
    stopped: Stopped,
    /// The estimated relative RMS error at the end (with `--noise`; from the passes'
    /// batch means).
    estimated_error: Option<f64>,
    /// What `rayfarm plan --embedded` predicts for this render's allocation from this
    /// render's profiling pass (none without one).
    forecast: Option<Forecast>,
    profile: Option<&'a RunStats>,
    profile_loads: Option<&'a Vec<ServiceLoad>>,
    render: &'a RunStats,
    prepare_seconds: f64,
    render_seconds: f64,
    wall_seconds: f64,
    cpu_seconds: f64,
    mrays_per_cpu_second: f64,
    worker_memory: Option<u64>,
    /// Workers are threads here: their scene data is `render.workers[].resident_bytes`;
    /// this is the whole process's peak.
    process_peak_rss_bytes: u64,
}

/// Load the scene file of a distributed render (printing its warnings) and the treelet
/// budget to cut it with: `treelet_bytes` (`--treelet-bytes`), or about one treelet per
/// worker.
pub(crate) fn load_to_cut(
    scene: &str,
    ov: &Overrides,
    workers: u32,
    treelet_bytes: Option<&str>,
    worker_memory: Option<u64>,
) -> Result<(Scene, u64)> {
    let mut diag = Diagnostics::default();
    let loaded = load_scene(std::path::Path::new(scene), ov, &mut diag);
    for w in diag.warnings() {
        eprintln!("warning: {w}");
    }
    let (scene, _) = loaded.map_err(anyhow::Error::from)?;
    let budget = match treelet_bytes {
        Some(s) => parse_size(s).map_err(|e| anyhow!("--treelet-bytes: {e}"))?,
        None => default_budget(&scene, workers, worker_memory),
    };
    Ok((scene, budget))
}

/// The prepared scene a distributed render (or its plan) reads: a store's, or a scene
/// file cut into treelets in memory.
pub(crate) struct Source {
    /// The manifest, the job's overrides applied.
    pub manifest: Manifest,
    store: Option<Box<dyn BlobStore>>,
    mem: HashMap<String, Vec<u8>>,
}

impl Source {
    /// Open `scene` (a prepared scene's URL, or a scene file to cut with
    /// `treelet_bytes`, default about one treelet per worker) with overrides `ov`.
    pub(crate) fn open(
        scene: &str,
        ov: &Overrides,
        workers: u32,
        treelet_bytes: Option<&str>,
        worker_memory: Option<u64>,
        quiet: bool,
    ) -> Result<Source> {
        if is_prepared(scene) {
            if treelet_bytes.is_some() {
                bail!("--treelet-bytes applies to scene files; {scene} is already prepared");
            }
            let (s, mut m) = open_prepared(scene)?;
            apply_overrides(&mut m, ov);
            return Ok(Source {
                manifest: m,
                store: Some(s),
                mem: HashMap::new(),
            });
        }
        let (loaded, budget) = load_to_cut(scene, ov, workers, treelet_bytes, worker_memory)?;
        let mut blobs = HashMap::new();
        let m = prepare(
            &loaded,
            scene,
            &PrepareOptions {
                treelet_bytes: budget,
            },
            &mut |name, data| {
                blobs.insert(name.to_string(), data.to_vec());
                Ok(())
            },
        )?;
        if !quiet {
            eprintln!(
                "{scene}: cut into {} treelets of at most {}",
                m.treelets.len(),
                show_size(budget)
            );
        }
        Ok(Source {
            manifest: m,
            store: None,
            mem: blobs,
        })
    }

    /// A blob of the scene, by name.
    pub(crate) fn fetch(&self, name: &str) -> Result<BlobBytes, BlobIoError> {
        match &self.store {
            Some(s) => s
                .get(name)
                .map(|b| BlobBytes::Owned(Box::new(b)))
                .map_err(BlobIoError::from),
            None => self
                .mem
                .get(name)
                .map(|b| BlobBytes::Owned(Box::new(AlignedBuf::from_slice(b))))
                .ok_or_else(|| format!("blob {name} is not in the prepared scene").into()),
        }
    }
}

/// A byte budget large enough that the scene cuts into about one treelet per worker,
/// and no larger than a worker's memory budget holds.
fn default_budget(scene: &Scene, workers: u32, worker_memory: Option<u64>) -> u64 {
    let fits = worker_memory.map_or(u64::MAX, |b| {
        rayfarm_render::distributed::memory::data_budget(b).max(MIN_TREELET_BYTES)
    });
    per_worker_budget(scene, workers).min(fits)
}

fn per_worker_budget(scene: &Scene, workers: u32) -> u64 {
    let est: u64 = scene
        .world
        .blases
        .iter()
        .map(|b| {
            b.bvh().memory_bytes() as u64
                + b.meshes
                    .iter()
                    .map(|m| m.mesh.memory_bytes() as u64)
                    .sum::<u64>()
        })
        .sum();
    (est / workers.max(1) as u64).max(MIN_TREELET_BYTES)
}

/// Run the distributed render.
pub fn run(args: RenderArgs, workers: u32) -> Result<()> {
    let wall = Instant::now();
    if workers == 0 {
        bail!("--workers must be at least 1");
    }
    let ov = args.image.overrides(args.seed)?;
    let bag_bytes = parse_size(&args.bag_bytes).map_err(|e| anyhow!("--bag-bytes: {e}"))? as usize;
    if bag_bytes < 1024 {
        bail!("--bag-bytes must be at least 1KiB");
    }
    let codec = Codec::parse(&args.codec).ok_or_else(|| {
        anyhow!(
            "--codec '{}': expected none, lz4, zstd or zstd:LEVEL",
            args.codec
        )
    })?;
    let t_prep = Instant::now();
    let src = Source::open(
        &args.scene,
        &ov,
        workers,
        args.treelet_bytes.as_deref(),
        args.worker_memory,
        args.quiet,
    )?;
    let m = &src.manifest;
    let prepare_seconds = t_prep.elapsed().as_secs_f64();
    // The Accum threads' films and the image, with the treelets, in this process.
    // (In passes, also every pass's sums and the noise estimate's.)
    let passes = if args.progressive() {
        rayfarm_render::fits::PASSES_PIXEL_BYTES
    } else {
        0
    };
    super::check_memory(
        m.film.bounds.size(),
        rayfarm_render::fits::ACCUM_PIXEL_BYTES + rayfarm_render::fits::SINGLE_PIXEL_BYTES + passes,
        super::treelet_bytes(m),
        "in its Accum threads and the image, with the scene's treelets",
    )?;
    let fetch = |name: &str| src.fetch(name);
    let opts = DistOptions {
        workers,
        bag_bytes,
        codec,
        profile: !args.no_profile,
        worker_memory: args.worker_memory,
        ..Default::default()
    };
    let (exr_path, png_path) = output_paths(&args, &m.film.filename);
    let size = m.film.bounds.size();
    if !args.quiet {
        eprintln!(
            "{}x{} px, {} spp, {} workers{}",
            size.x,
            size.y,
            m.settings.spp,
            workers,
            if opts.profile {
                ", profiling first"
            } else {
                ""
            }
        );
    }
    let t = Instant::now();
    let budgeted = if args.progressive() {
        let budget = args.budget()?;
        let mut watch = Watch::new(&args, size)?;
        let ratio = m.film.imaging_ratio;
        let mut on_chunk = |film: &PixelBuffer, _spp: u32| {
            watch.chunk(&|| Image {
                width: size.x,
                height: size.y,
                rgb: film.resolve(ratio),
            })
        };
        let b = render_embedded_budgeted(
            m,
            &fetch,
            &opts,
            &MemQueue::default(),
            &budget,
            args.preview_interval,
            &mut on_chunk,
        )
        .context("distributed render")?;
        watch.finish(&b.out.image)?;
        if !args.quiet {
            say_stopped(&args, b.stopped, b.error, b.spp, m.settings.spp);
        }
        Some(b)
    } else {
        None
    };
    let (out, reached) = match budgeted {
        Some(b) => (
            b.out,
            Reached {
                spp: b.spp,
                stopped: b.stopped,
                error: b.error,
            },
        ),
        None => (
            render_embedded(m, &fetch, &opts, &MemQueue::default())
                .context("distributed render")?,
            Reached {
                spp: m.settings.spp,
                stopped: Stopped::Samples,
                error: None,
            },
        ),
    };
    let render_seconds = t.elapsed().as_secs_f64();
    // (A render stopped on a budget is not the render its profile scales to.)
    let forecast = match &out.profile {
        Some((run, loads)) if !args.progressive() => {
            let cores = std::thread::available_parallelism().map_or(1, |n| n.get()) as u32;
            let profile = ProfileRun {
                run,
                loads,
                depth: opts.profile_depth,
                cores,
            };
            let fc = Forecaster::new(m, &profile, Runtime::Embedded { cores }, paging(m, &opts)?);
            Some(fc.forecast(workers, out.allocation.clone()))
        }
        _ => None,
    };
    let img = &out.image;
    write_outputs(&exr_path, &png_path, img)?;
    let r = &out.run;
    let rays = r.closest_rays + r.shadow_rays;
    let per_transfer = if r.ray_transfers > 0 {
        r.ray_bag_bytes as f64 / r.ray_transfers as f64
    } else {
        0.0
    };
    if !args.quiet {
        eprintln!("allocation: {}", out.allocation.summary());
        eprintln!(
            "rendered in {render_seconds:.2}s: {:.2} Mrays/s, worker CPU max/mean {:.2}, {} ray transfers ({:.2} per path, {per_transfer:.1} B each), {:.1} wire B per path, {} bags -> {} (+ {})",
            rays as f64 / r.seconds / 1e6,
            r.worker_cpu_spread,
            r.ray_transfers,
            r.ray_transfers as f64 / r.paths.max(1) as f64,
            r.bytes_compressed as f64 / r.paths.max(1) as f64,
            r.bags,
            exr_path.display(),
            png_path.display()
        );
    }
    if !args.quiet
        && let Some(f) = &forecast
    {
        eprintln!(
            "the profile predicted {:.2}s, {:.0} ray transfers, {:.0} wire bytes (rayfarm plan --embedded)",
            f.render_seconds, f.ray_transfers, f.wire_bytes
        );
    }
    if !args.quiet
        && let Some(line) = r.paging_summary()
    {
        eprintln!("{line}");
    }
    if r.bad_contributions > 0 {
        eprintln!(
            "warning: {} contributions were NaN or infinite and were discarded",
            r.bad_contributions
        );
    }
    if let Some(path) = &args.stats {
        let cpu = r.cpu_seconds;
        let stats = DistStats {
            scene: args.scene.clone(),
            output: exr_path.display().to_string(),
            width: img.width,
            height: img.height,
            spp: m.settings.spp,
            workers,
            treelets: m.treelets.len(),
            paths: r.paths,
            rays_traced: rays,
            closest_hit_rays: r.closest_rays,
            shadow_rays: r.shadow_rays,
            ray_transfers: r.ray_transfers,
            ray_transfers_per_path: r.ray_transfers as f64 / r.paths.max(1) as f64,
            bags: r.bags,
            bytes_uncompressed: r.bytes_uncompressed,
            bytes_compressed: r.bytes_compressed,
            bytes_per_ray_transfer: per_transfer,
            codec: args.codec.clone(),
            bag_bytes,
            allocation: &out.allocation,
            allocation_summary: out.allocation.summary(),
            spp_reached: reached.spp,
            stopped: reached.stopped,
            estimated_error: reached.error,
            forecast,
            profile: out.profile.as_ref().map(|p| &p.0),
            profile_loads: out.profile.as_ref().map(|p| &p.1),
            render: r,
            prepare_seconds,
            render_seconds,
            wall_seconds: wall.elapsed().as_secs_f64(),
            cpu_seconds: process_cpu_seconds(),
            mrays_per_cpu_second: rays as f64 / cpu.max(1e-9) / 1e6,
            worker_memory: args.worker_memory,
            process_peak_rss_bytes: rayfarm_telemetry::cpu::peak_rss_bytes(),
        };
        let json = serde_json::to_string_pretty(&stats)?;
        std::fs::write(path, json + "\n").with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
