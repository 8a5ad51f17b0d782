//! `rayfarm render`: load a scene, render it with a progress bar, write EXR + PNG and
//! optional statistics. `--workers N` runs the embedded distributed renderer
//! ([`workers`]); `--processes N` the orchestrator, Redis shards and worker processes
//! ([`processes`], with the `processes` feature).

mod display;
#[cfg(feature = "processes")]
pub mod processes;
pub mod workers;

use crate::prepare::{fetch_kept, is_prepared, open_prepared};
use crate::size::parse_size;
use anyhow::{Context, Result, bail};
use clap::Args;
use glam::UVec2;
use indicatif::{ProgressBar, ProgressStyle};
use rayfarm_render::builder::{Overrides, SceneInfo, load_scene};
use rayfarm_render::diag::Diagnostics;
use rayfarm_render::fits::{self, PROGRESSIVE_PIXEL_BYTES, SINGLE_PIXEL_BYTES};
use rayfarm_render::imageio::{write_exr, write_png_srgb};
use rayfarm_render::prepared::load_prepared;
use rayfarm_render::progressive::{Budget, Stopped, render_progressive};
use rayfarm_render::render::{Image, Progress, RenderStats, render};
use rayfarm_telemetry::cpu::process_cpu_seconds;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

/// Arguments of `rayfarm render`.
#[derive(Args, Debug)]
pub struct RenderArgs {
    /// The pbrt-v4 scene file, or a prepared scene (its manifest.json, directory, or
    /// s3://bucket/prefix).
    pub scene: String,
    /// Output EXR (default: the scene's Film filename, as .exr, in the current directory).
    #[arg(short, long)]
    pub output: Option<PathBuf>,
    /// Samples, image size and depth, if not the scene's.
    #[command(flatten)]
    pub image: ImageArgs,
    /// Sampler seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Worker threads (default: all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Write render statistics as JSON.
    #[arg(long)]
    pub stats: Option<PathBuf>,
    /// Do not show the progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Render distributed over this many workers (threads of this process, each holding
    /// only its treelets); without it, the single-process renderer runs.
    #[arg(long)]
    pub workers: Option<u32>,
    /// Treelet budget when cutting a scene file for `--workers` (e.g. 4MiB; default:
    /// about one treelet per worker).
    #[arg(long)]
    pub treelet_bytes: Option<String>,
    /// Ray bags are sealed at this many uncompressed bytes.
    #[arg(long, default_value = "1MiB")]
    pub bag_bytes: String,
    /// Bag compression: none, lz4, zstd or zstd:LEVEL.
    #[arg(long, default_value = "lz4")]
    pub codec: String,
    /// Skip the profiling pass (workers are split evenly over the services).
    #[arg(long)]
    pub no_profile: bool,
    /// Memory budget of one worker (e.g. 1.5GiB) for `--workers` and `--processes`: the
    /// allocation keeps every worker's scene data within it (less a reserve for the
    /// runtime) and a worker refuses more.
    #[arg(long, value_parser = parse_size)]
    pub worker_memory: Option<u64>,
    /// Render with this many worker processes passing rays through Redis shards (the
    /// topology of a cluster, on this machine).
    #[arg(long, conflicts_with = "workers")]
    pub processes: Option<u32>,
    /// Local `redis-server` shards to start for `--processes`.
    #[arg(long, default_value_t = 1, requires = "processes")]
    pub redis_shards: u32,
    /// Use these Redis servers (comma-separated redis:// URLs) as shards instead.
    #[arg(long, value_delimiter = ',', requires = "processes")]
    pub redis: Vec<String>,
    /// Write the image so far to this PNG every `--preview-interval` while rendering
    /// (replaced atomically, so a viewer never reads half a file).
    #[arg(long)]
    pub preview: Option<PathBuf>,
    /// Seconds between previews (and the length of the chunks of samples a budgeted
    /// render checks its time limit between).
    #[arg(long, default_value_t = 5.0)]
    pub preview_interval: f64,
    /// Send the image so far to a running tev viewer at HOST:PORT every
    /// `--preview-interval` while rendering (tev's protocol, as pbrt-v4's option of the
    /// same name); a viewer that is not there costs a warning, not the render.
    #[arg(long, value_name = "HOST:PORT")]
    pub display_server: Option<String>,
    /// Stop rendering once the next sample a pixel would not fit in this time (e.g. 90s,
    /// 5m, 1h30m); every pixel gets the same samples, and the image equals a render
    /// with `--spp` set to what was reached.
    #[arg(long, value_parser = humantime::parse_duration)]
    pub time_limit: Option<Duration>,
    /// Stop once the estimated relative RMS error of the image (from each pixel's sample
    /// variance, on luminance, ε = 0.01) is at or below this, e.g. 0.02; at most the
    /// scene's samples per pixel are taken.
    #[arg(long)]
    pub noise: Option<f64>,
}

/// The options that override the image a scene file describes: shared by `render` and
/// `plan`, so that a plan prices the very render these options would run.
#[derive(Args, Debug, Clone, Default)]
pub struct ImageArgs {
    /// Samples per pixel (overrides the scene's Sampler).
    #[arg(long)]
    pub spp: Option<u32>,
    /// Image size as WxH (overrides the scene's Film).
    #[arg(long, value_parser = parse_resolution)]
    pub resolution: Option<UVec2>,
    /// Maximum number of bounces (overrides the scene's Integrator).
    #[arg(long)]
    pub max_depth: Option<u32>,
}

impl ImageArgs {
    /// The scene overrides these options ask for, with sampler seed `seed`, checked.
    pub fn overrides(&self, seed: Option<u64>) -> Result<Overrides> {
        if self.spp == Some(0) {
            bail!("--spp must be at least 1");
        }
        Ok(Overrides {
            spp: self.spp,
            resolution: self.resolution,
            max_depth: self.max_depth,
            seed,
        })
    }
}

impl RenderArgs {
    /// The budget asked for (time limit, noise target), checked.
    fn budget(&self) -> Result<Budget> {
        if let Some(n) = self.noise
            && !(n.is_finite() && n > 0.0)
        {
            bail!("--noise {n}: the target must be a relative error above 0, e.g. 0.02");
        }
        if !(self.preview_interval.is_finite() && self.preview_interval > 0.0) {
            bail!(
                "--preview-interval {}: must be a number of seconds above 0",
                self.preview_interval
            );
        }
        Ok(Budget {
            time_limit: self.time_limit,
            noise: self.noise,
        })
    }

    /// Whether the render runs in passes (a preview or a budget asked for).
    pub(crate) fn progressive(&self) -> bool {
        self.preview.is_some()
            || self.display_server.is_some()
            || self.time_limit.is_some()
            || self.noise.is_some()
    }
}

pub(crate) fn parse_resolution(s: &str) -> Result<UVec2, String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("resolution '{s}' must be WxH, e.g. 640x480"))?;
    let w: u32 = w
        .trim()
        .parse()
        .map_err(|_| format!("bad width in '{s}'"))?;
    let h: u32 = h
        .trim()
        .parse()
        .map_err(|_| format!("bad height in '{s}'"))?;
    if w == 0 || h == 0 || w > 65536 || h > 65536 {
        return Err(format!("resolution '{s}' is out of range"));
    }
    Ok(UVec2::new(w, h))
}

/// The statistics file.
#[derive(Serialize)]
struct Stats {
    scene: String,
    output: String,
    width: u32,
    height: u32,
    spp: u32,
    threads: usize,
    samples: u64,
    paths: u64,
    rays_traced: u64,
    closest_hit_rays: u64,
    shadow_rays: u64,
    bad_samples: u64,
    triangles: usize,
    lights: usize,
    parse_seconds: f64,
    build_seconds: f64,
    render_seconds: f64,
    wall_seconds: f64,
    cpu_seconds: f64,
    msamples_per_second: f64,
    mrays_per_second: f64,
    /// Samples every pixel got (less than `spp` when a budget stopped the render).
    spp_reached: u32,
    /// Why the render stopped: samples, time-limit, noise or cancelled.
    stopped: Stopped,
    /// The estimated relative RMS error at the end (with `--noise`).
    estimated_error: Option<f64>,
    warnings: usize,
    /// Peak resident memory of the process (VmHWM).
    peak_rss_bytes: u64,
    /// Resident memory at the end of the render, the scene still loaded, that is the
    /// process's own (RssAnon): a prepared scene's treelets are mapped, so they are not in
    /// it.
    anon_rss_bytes: Option<u64>,
    /// Resident memory at the end of the render backed by mapped files (RssFile: the
    /// treelets of a prepared scene, the binary).
    file_rss_bytes: Option<u64>,
}

/// Write a rendered image as EXR and PNG preview, creating the output folder.
pub fn write_outputs(exr_path: &Path, png_path: &Path, image: &Image) -> Result<()> {
    if let Some(dir) = exr_path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    write_exr(exr_path, image.width, image.height, &image.rgb)
        .with_context(|| format!("writing {}", exr_path.display()))?;
    write_png_srgb(png_path, image.width, image.height, &image.rgb)
        .with_context(|| format!("writing {}", png_path.display()))?;
    Ok(())
}

/// The EXR and PNG paths of a render.
pub fn output_paths(args: &RenderArgs, film_name: &str) -> (PathBuf, PathBuf) {
    let base = args
        .output
        .clone()
        .unwrap_or_else(|| PathBuf::from(Path::new(film_name).file_name().unwrap_or_default()));
    let exr = if base
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("exr"))
    {
        base
    } else {
        base.with_extension("exr")
    };
    let png = exr.with_extension("png");
    (exr, png)
}

/// Run `rayfarm render`.
pub fn run(args: RenderArgs) -> Result<()> {
    let budget = args.budget()?;
    if let Some(n) = args.workers {
        return workers::run(args, n);
    }
    if let Some(n) = args.processes {
        #[cfg(feature = "processes")]
        {
            let p = processes::ProcessArgs {
                processes: n,
                redis_shards: args.redis_shards,
                redis: args.redis.clone(),
            };
            return processes::run(args, p);
        }
        #[cfg(not(feature = "processes"))]
        bail!(
            "--processes {n}: this build of rayfarm has no multi-process mode; rebuild with \
             the `processes` feature (`cargo build -p rayfarm --features processes`, or \
             `--features full`)"
        );
    }
    if args.treelet_bytes.is_some() || args.no_profile || args.worker_memory.is_some() {
        bail!(
            "--treelet-bytes, --no-profile and --worker-memory apply to distributed renders \
             (--workers N or --processes N)"
        );
    }
    let wall = Instant::now();
    let ov = args.image.overrides(args.seed)?;
    let mut diag = Diagnostics::default();
    let (scene, info) = if is_prepared(&args.scene) {
        let t = Instant::now();
        let (store, m) = open_prepared(&args.scene)?;
        // The treelets are kept (mapped, when they are local files) and traversed in
        // place: the scene is their bytes, plus each triangle's entry in the map from
        // primitives to fragments, plus a window of texture partitions as they load.
        let size = args.image.resolution.unwrap_or(m.film.bounds.size());
        let triangles: u64 = m.blases.iter().map(|b| b.triangles).sum();
        let largest = m
            .texture_partitions
            .iter()
            .map(|t| t.bytes)
            .max()
            .unwrap_or(0);
        let in_flight = largest.max(rayfarm_render::prepared::LOAD_WINDOW_BYTES);
        check_memory(
            size,
            SINGLE_PIXEL_BYTES,
            treelet_bytes(&m) + LOADED_BYTES_PER_TRIANGLE * triangles + in_flight,
            "to load the scene's treelets and render and write the film",
        )?;
        let mut scene = load_prepared(&m, &|name| fetch_kept(store.as_ref(), name))?;
        scene.apply_overrides(&ov);
        let info = SceneInfo {
            triangles: scene.world.unique_triangles(),
            lights: scene.lights.len(),
            build_seconds: t.elapsed().as_secs_f64(),
            ..Default::default()
        };
        (scene, info)
    } else {
        let loaded = load_scene(std::path::Path::new(&args.scene), &ov, &mut diag);
        for w in diag.warnings() {
            eprintln!("warning: {w}");
        }
        loaded.map_err(anyhow::Error::from)?
    };
    let (exr_path, png_path) = output_paths(&args, &scene.film.filename);
    let size = scene.film.bounds.size();
    if args.progressive() {
        check_memory(
            size,
            PROGRESSIVE_PIXEL_BYTES,
            0,
            "to render in passes (the whole film's sums) and write",
        )?;
    } else {
        check_memory(size, SINGLE_PIXEL_BYTES, 0, "to render and write")?;
    }
    if !args.quiet {
        eprintln!(
            "{}: {}x{} px, {} spp, {} triangles, {} lights (parsed in {:.2}s, built in {:.2}s)",
            args.scene,
            size.x,
            size.y,
            scene.settings.spp,
            info.triangles,
            info.lights,
            info.parse_seconds,
            info.build_seconds
        );
    }
    let progress = Arc::new(Progress::default());
    let bar = (!args.quiet).then(|| spawn_progress_bar(progress.clone()));
    let result = if args.progressive() {
        render_watched(&args, &scene, &progress, &budget)
    } else {
        render(&scene, args.threads, &progress)
            .context("cannot start the render threads")
            .map(|(image, st)| Rendered {
                image,
                stats: st,
                spp: scene.settings.spp,
                stopped: Stopped::Samples,
                error: None,
            })
    };
    if let Some((pb, handle)) = bar {
        progress.cancel.store(false, Ordering::Relaxed);
        handle.0.store(true, Ordering::Relaxed);
        let _ = handle.1.join();
        pb.finish_and_clear();
    }
    let Rendered {
        image,
        stats: st,
        spp: spp_reached,
        stopped,
        error,
    } = result?;
    write_outputs(&exr_path, &png_path, &image)?;
    if !args.quiet {
        say_stopped(&args, stopped, error, spp_reached, scene.settings.spp);
    }
    let rays = st.rays.closest + st.rays.shadow;
    if !args.quiet {
        eprintln!(
            "rendered in {:.2}s: {:.2} Msamples/s, {:.2} Mrays/s -> {} (+ {})",
            st.seconds,
            st.samples as f64 / st.seconds / 1e6,
            rays as f64 / st.seconds / 1e6,
            exr_path.display(),
            png_path.display()
        );
    }
    if st.bad_samples > 0 {
        eprintln!(
            "warning: {} samples had NaN or infinite radiance and were discarded",
            st.bad_samples
        );
    }
    if let Some(path) = &args.stats {
        // Read while the scene is still loaded.
        let rss = rayfarm_telemetry::cpu::rss_split_bytes();
        let stats = Stats {
            scene: args.scene.clone(),
            output: exr_path.display().to_string(),
            width: image.width,
            height: image.height,
            spp: scene.settings.spp,
            threads: if args.threads == 0 {
                rayon_threads()
            } else {
                args.threads
            },
            samples: st.samples,
            paths: st.paths,
            rays_traced: rays,
            closest_hit_rays: st.rays.closest,
            shadow_rays: st.rays.shadow,
            bad_samples: st.bad_samples,
            triangles: info.triangles,
            lights: info.lights,
            parse_seconds: info.parse_seconds,
            build_seconds: info.build_seconds,
            render_seconds: st.seconds,
            wall_seconds: wall.elapsed().as_secs_f64(),
            cpu_seconds: process_cpu_seconds(),
            msamples_per_second: st.samples as f64 / st.seconds / 1e6,
            mrays_per_second: rays as f64 / st.seconds / 1e6,
            spp_reached,
            stopped,
            estimated_error: error,
            warnings: diag.warnings().len(),
            peak_rss_bytes: rayfarm_telemetry::cpu::peak_rss_bytes(),
            anon_rss_bytes: rss.map(|r| r.0),
            file_rss_bytes: rss.map(|r| r.1),
        };
        let json = serde_json::to_string_pretty(&stats)?;
        std::fs::write(path, json + "\n").with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

/// Say why a render stopped before its samples were all taken, if it did.
pub(crate) fn say_stopped(
    args: &RenderArgs,
    stopped: Stopped,
    error: Option<f64>,
    spp_reached: u32,
    spp: u32,
) {
    let why = match stopped {
        Stopped::Samples => return,
        Stopped::TimeLimit => "the time limit".to_string(),
        Stopped::Noise => format!(
            "the noise target (estimated relative error {:.4} <= {})",
            error.unwrap_or(0.0),
            args.noise.unwrap_or(0.0)
        ),
        Stopped::Cancelled => "cancellation".to_string(),
    };
    eprintln!(
        "stopped by {why} at {spp_reached} of {spp} samples per pixel (every pixel has {spp_reached})"
    );
}

/// A finished single-process render.
struct Rendered {
    image: Image,
    stats: RenderStats,
    /// Samples every pixel got.
    spp: u32,
    stopped: Stopped,
    error: Option<f64>,
}

/// Who watches a render in passes: the preview PNG and the tev viewer, each shown the
/// image so far at most every `--preview-interval`, and the final image last.
pub(crate) struct Watch<'a> {
    args: &'a RenderArgs,
    display: Option<display::DisplayServer>,
    last: Option<Instant>,
    error: Option<anyhow::Error>,
}

impl<'a> Watch<'a> {
    /// The watchers `args` ask for, of an image of `size`.
    pub(crate) fn new(args: &'a RenderArgs, size: UVec2) -> Result<Watch<'a>> {
        let display = match &args.display_server {
            Some(addr) => {
                let name = Path::new(&args.scene)
                    .file_name()
                    .map_or_else(|| args.scene.clone(), |n| n.to_string_lossy().into_owned());
                let title = format!("{name} ({})", std::process::id());
                Some(display::DisplayServer::new(addr, &title, size.x, size.y)?)
            }
            None => None,
        };
        Ok(Watch {
            args,
            display,
            last: None,
            error: None,
        })
    }

    /// Show the image `image()` makes, if a watcher wants one and the interval passed.
    pub(crate) fn chunk(&mut self, image: &dyn Fn() -> Image) {
        if self.error.is_some() || (self.args.preview.is_none() && self.display.is_none()) {
            return;
        }
        if self
            .last
            .is_some_and(|t| t.elapsed().as_secs_f64() < self.args.preview_interval)
        {
            return;
        }
        self.last = Some(Instant::now());
        let image = image();
        if let Some(d) = &mut self.display {
            d.show(&image);
        }
        if let Some(path) = &self.args.preview
            && let Err(e) = write_preview(path, &image)
        {
            self.error = Some(e);
        }
    }

    /// Show the final image (the last preview is it); a preview that failed to write
    /// fails the render here.
    pub(crate) fn finish(mut self, image: &Image) -> Result<()> {
        if let Some(e) = self.error {
            return Err(e);
        }
        if let Some(path) = &self.args.preview {
            write_preview(path, image)?;
        }
        if let Some(d) = &mut self.display {
            d.show(image);
        }
        Ok(())
    }
}

/// The render in passes: previews written as it goes, stopped on the budget.
fn render_watched(
    args: &RenderArgs,
    scene: &rayfarm_render::scene::Scene,
    progress: &Progress,
    budget: &Budget,
) -> Result<Rendered> {
    let mut watch = Watch::new(args, scene.film.bounds.size())?;
    let mut on_chunk = |film: &rayfarm_render::progressive::Film| watch.chunk(&|| film.image());
    let out = render_progressive(
        scene,
        args.threads,
        progress,
        budget,
        args.preview_interval,
        &mut on_chunk,
    )
    .context("cannot start the render threads")?;
    watch.finish(&out.image)?;
    Ok(Rendered {
        image: out.image,
        stats: out.stats,
        spp: out.spp,
        stopped: out.stopped,
        error: out.error,
    })
}

/// Write a preview PNG atomically: to a temporary file beside it, then renamed over it.
fn write_preview(path: &Path, image: &Image) -> Result<()> {
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let bytes =
        rayfarm_render::imageio::encode_png_srgb(path, image.width, image.height, &image.rgb)
            .with_context(|| format!("encoding the preview {}", path.display()))?;
    let mut builder = tempfile::Builder::new();
    builder.prefix(".preview-").suffix(".png");
    // Readable as the final image is (a temporary file is private by default).
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        builder.permissions(std::fs::Permissions::from_mode(0o644));
    }
    let mut tmp = builder
        .tempfile_in(dir)
        .with_context(|| format!("writing the preview in {}", dir.display()))?;
    std::io::Write::write_all(&mut tmp, &bytes)
        .with_context(|| format!("writing the preview {}", path.display()))?;
    tmp.persist(path)
        .with_context(|| format!("writing the preview {}", path.display()))?;
    Ok(())
}

fn rayon_threads() -> usize {
    std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
}

type BarHandle = (
    Arc<std::sync::atomic::AtomicBool>,
    std::thread::JoinHandle<()>,
);

fn spawn_progress_bar(progress: Arc<Progress>) -> (ProgressBar, BarHandle) {
    let pb = ProgressBar::new(100);
    pb.set_style(
        ProgressStyle::with_template("{bar:40.cyan/blue} {percent:>3}% {msg} ETA {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let (pb2, stop2) = (pb.clone(), stop.clone());
    let handle = std::thread::spawn(move || {
        let start = Instant::now();
        while !stop2.load(Ordering::Relaxed) {
            let total = progress.samples_total.load(Ordering::Relaxed).max(1);
            let done = progress.samples_done.load(Ordering::Relaxed);
            pb2.set_length(total);
            pb2.set_position(done);
            let secs = start.elapsed().as_secs_f64().max(1e-3);
            pb2.set_message(format!("{:.2} Msamples/s", done as f64 / secs / 1e6));
            std::thread::sleep(Duration::from_millis(100));
        }
    });
    (pb, (stop, handle))
}

/// Refuse a render whose film (at `per_pixel` bytes a pixel, plus `base` bytes of scene or
/// runtime) cannot fit in the memory this machine, or its cgroup, has left: before it is
/// allocated, with the figures.
pub(crate) fn check_memory(size: UVec2, per_pixel: u64, base: u64, how: &str) -> Result<()> {
    let Some(have) = fits::available_bytes() else {
        return Ok(());
    };
    let need = fits::pixels(size.x, size.y) * per_pixel + base;
    let how = if base > 0 {
        format!(
            "{how} ({per_pixel} bytes per pixel and {})",
            fits::gib(base)
        )
    } else {
        format!("{how} ({per_pixel} bytes per pixel)")
    };
    fits::check(
        &format!("a {}x{} film", size.x, size.y),
        &how,
        need,
        have,
        "the memory available on this machine",
    )
    .map_err(|e| anyhow::anyhow!("{e}: lower --resolution, or render a crop of the film"))
}

/// Bytes a prepared scene's triangle takes in the single process beside its treelet at
/// most: its 12-byte entry in the table of primitives collected as the treelets load,
/// and in the map to fragments built from it (at most 13 bytes, `PrimMap::from_table`).
const LOADED_BYTES_PER_TRIANGLE: u64 = 25;

/// Bytes of a prepared scene's treelets (what its workers hold between them).
pub(crate) fn treelet_bytes(m: &rayfarm_render::prepared::Manifest) -> u64 {
    m.treelets.iter().map(|t| t.bytes).sum()
}
