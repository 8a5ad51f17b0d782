//! `rayfarm render --processes N`: the multi-process renderer on this machine. The scene
//! (prepared, or cut into a temporary directory store) is rendered by N `rayfarm worker`
//! processes that pass rays through K local `redis-server` shards, scheduled by the
//! orchestrator running in this process.

use crate::prepare::is_prepared;
use crate::render::workers::load_to_cut;
use crate::render::{RenderArgs, Watch, output_paths, say_stopped, write_outputs};
use crate::size::{parse_size, show_size};
use anyhow::{Context, Result, anyhow, bail};
use indicatif::{ProgressBar, ProgressStyle};
use rayfarm_orchestrator::cluster::{Cluster, LocalOptions, ProcessCpu};
use rayfarm_render::builder::Overrides;
use rayfarm_render::distributed::allocate::Allocation;
use rayfarm_render::distributed::bag::Codec;
use rayfarm_render::distributed::job::{RunStats, apply_overrides};
use rayfarm_render::fits::{ACCUM_PIXEL_BYTES, ASSEMBLY_PIXEL_BYTES, ORCHESTRATOR_BASE_BYTES};
use rayfarm_render::prepared::{MANIFEST, manifest_hash};
use rayfarm_render::prepared::{Manifest, PrepareOptions, parse_manifest, prepare};
use rayfarm_store::{BlobStore, LocalStore, open_store};
use serde::Serialize;
use std::time::{Duration, Instant};

/// The statistics file of a multi-process render.
#[derive(Serialize)]
struct ProcessStats<'a> {
    scene: String,
    output: String,
    width: u32,
    height: u32,
    spp: u32,
    /// Samples every pixel got (less than `spp` when the time limit stopped the render).
    spp_reached: u32,
    /// Why the render stopped: samples, time-limit or noise.
    stopped: rayfarm_render::progressive::Stopped,
    /// The estimated relative error at the end (with `--noise`).
    estimated_error: Option<f64>,
    processes: u32,
    redis_shards: usize,
    treelets: usize,
    paths: u64,
    rays_traced: u64,
    ray_transfers: u64,
    bytes_per_ray_transfer: f64,
    redis_bytes: u64,
    redis_bytes_per_second: f64,
    cpu: &'a ProcessCpu,
    render_phase_cpu: &'a ProcessCpu,
    mrays_per_cpu_second: f64,
    mrays_per_render_phase_cpu_second: f64,
    allocation: &'a Allocation,
    allocation_summary: String,
    profile: Option<&'a RunStats>,
    render: &'a RunStats,
    deaths: u32,
    events: &'a [String],
    worker_memory: Option<u64>,
    peak_worker_rss_bytes: u64,
    worker_processes: &'a [rayfarm_orchestrator::cluster::Ended],
    wall_seconds: f64,
}

/// Multi-process options from the command line.
pub struct ProcessArgs {
    /// Worker processes.
    pub processes: u32,
    /// Redis shards to start.
    pub redis_shards: u32,
    /// Existing Redis servers to use instead.
    pub redis: Vec<String>,
}

/// Run the multi-process render.
pub fn run(args: RenderArgs, p: ProcessArgs) -> Result<()> {
    let wall = Instant::now();
    if p.processes == 0 {
        bail!("--processes must be at least 1");
    }
    if p.redis.is_empty() && p.redis_shards == 0 {
        bail!("--redis-shards must be at least 1");
    }
    let ov = args.image.overrides(args.seed)?;
    let bag_bytes = parse_size(&args.bag_bytes).map_err(|e| anyhow!("--bag-bytes: {e}"))?;
    if bag_bytes < 1024 {
        bail!("--bag-bytes must be at least 1KiB");
    }
    if Codec::parse(&args.codec).is_none() {
        bail!(
            "--codec '{}': expected none, lz4, zstd or zstd:LEVEL",
            args.codec
        );
    }
    // The workers read the scene from a store: the given one, or a temporary directory.
    let mut temp = None;
    let (store_url, bytes) = if is_prepared(&args.scene) {
        if args.treelet_bytes.is_some() {
            bail!(
                "--treelet-bytes applies to scene files; {} is already prepared",
                args.scene
            );
        }
        let base = args
            .scene
            .strip_suffix(MANIFEST)
            .map(|b| b.trim_end_matches('/'))
            .unwrap_or(&args.scene);
        let base = if base.is_empty() { "." } else { base }.to_string();
        let store = open_store(&base).with_context(|| format!("opening {base}"))?;
        let bytes = store
            .get(MANIFEST)
            .with_context(|| format!("reading the manifest of {}", args.scene))?;
        (base, bytes.as_slice().to_vec())
    } else {
        let (scene, budget) = load_to_cut(
            &args.scene,
            &ov,
            p.processes,
            args.treelet_bytes.as_deref(),
            args.worker_memory,
        )?;
        let dir = std::env::temp_dir().join(format!("rayfarm-scene-{}", std::process::id()));
        let store = LocalStore::new(&dir);
        let m = prepare(
            &scene,
            &args.scene,
            &PrepareOptions {
                treelet_bytes: budget,
            },
            &mut |name, data| store.put(name, data).map_err(Into::into),
        )?;
        let json = serde_json::to_vec_pretty(&m)?;
        store.put(MANIFEST, &json).context("writing the manifest")?;
        if !args.quiet {
            eprintln!(
                "{}: cut into {} treelets of at most {} (in {})",
                args.scene,
                m.treelets.len(),
                show_size(budget),
                dir.display()
            );
        }
        temp = Some(dir.clone());
        (dir.display().to_string(), json)
    };
    let result = render(&args, &p, &ov, &store_url, &bytes, bag_bytes, wall);
    if let Some(d) = temp {
        let _ = std::fs::remove_dir_all(d);
    }
    result
}

fn render(
    args: &RenderArgs,
    p: &ProcessArgs,
    ov: &Overrides,
    store_url: &str,
    bytes: &[u8],
    bag_bytes: u64,
    wall: Instant,
) -> Result<()> {
    let mut m: Manifest = parse_manifest(bytes, &format!("{store_url}/{MANIFEST}"))?;
    apply_overrides(&mut m, ov);
    let exe = std::env::current_exe().context("locating the rayfarm executable")?;
    let opts = LocalOptions {
        processes: p.processes,
        redis_shards: p.redis_shards,
        redis_urls: p.redis.clone(),
        worker_command: vec![exe.into(), "worker".into()],
        bag_bytes,
        codec: args.codec.clone(),
        profile: (!args.no_profile)
            .then_some(rayfarm_render::distributed::job::ProfilePass::new(960, 5)),
        dead_after: Duration::from_secs(5),
        worker_memory: args.worker_memory,
        // A budget or a preview: chunks of samples of about the preview interval, the
        // image so far after each.
        chunks: args
            .progressive()
            .then_some(rayfarm_orchestrator::plan::ChunkPlan {
                time_limit: args.time_limit,
                noise: args.noise,
                chunk_seconds: args.preview_interval,
            }),
        ..Default::default()
    };
    let size = m.film.bounds.size();
    // On this machine: the treelets (each at least once), an Accum worker's film, and
    // the image this process assembles.
    super::check_memory(
        size,
        ACCUM_PIXEL_BYTES + ASSEMBLY_PIXEL_BYTES,
        super::treelet_bytes(&m) + ORCHESTRATOR_BASE_BYTES,
        "in its Accum worker and its assembly, with the scene's treelets",
    )?;
    if !args.quiet {
        eprintln!(
            "{}x{} px, {} spp, {} worker processes, {} ray-queue shards{}",
            size.x,
            size.y,
            m.settings.spp,
            p.processes,
            if p.redis.is_empty() {
                p.redis_shards as usize
            } else {
                p.redis.len()
            },
            if args.no_profile {
                ""
            } else {
                ", profiling first"
            }
        );
    }
    let treelets = m.treelets.len();
    let spp = m.settings.spp;
    let cluster = Cluster::start(store_url, m.clone(), &manifest_hash(bytes), opts)?;
    let pb = if args.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(1)
    };
    pb.set_style(
        ProgressStyle::with_template("{msg:>10} [{bar:40}] {pos}/{len} paths ({per_sec}, {eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    let mut phase = String::new();
    // The orchestrator's previews (a render in chunks), to the preview file and tev.
    let handle = cluster.handle().clone();
    let mut watch = Watch::new(args, m.film.bounds.size())?;
    let mut seen = 0;
    let out = cluster
        .wait(|pr| {
            if pr.phase != phase {
                phase = pr.phase.clone();
                pb.reset();
                pb.set_message(phase.clone());
            }
            pb.set_length(pr.paths_total.max(1));
            pb.set_position(pr.paths_done);
            if let Some(pv) = handle.preview().filter(|p| p.seq > seen) {
                seen = pv.seq;
                watch.chunk(&|| (*pv.image).clone());
            }
        })
        .context("multi-process render")?;
    pb.finish_and_clear();
    let r = &out.result;
    watch.finish(&r.image)?;
    let stopped = r
        .stopped
        .unwrap_or(rayfarm_render::progressive::Stopped::Samples);
    if !args.quiet {
        say_stopped(args, stopped, r.error, r.spp, m.settings.spp);
    }
    let (exr_path, png_path) = output_paths(args, &m.film.filename);
    write_outputs(&exr_path, &png_path, &r.image)?;
    let run = &r.render.run;
    let rays = run.closest_rays + run.shadow_rays;
    let per_transfer = run.ray_bag_bytes as f64 / run.ray_transfers.max(1) as f64;
    if !args.quiet {
        eprintln!("allocation: {}", r.allocation.summary());
        eprintln!(
            "rendered in {:.2}s: {:.2} Mrays/s, {:.3} Mrays per CPU-second of all processes ({:.1} CPU-s: orchestrator {:.1}, workers {:.1} (max/mean {:.2}), redis {:.1}), {per_transfer:.1} B per ray transfer, {:.1} wire B per path, redis {:.1} MB/s -> {} (+ {})",
            out.seconds,
            rays as f64 / run.seconds.max(1e-9) / 1e6,
            rays as f64 / out.cpu.total.max(1e-9) / 1e6,
            out.cpu.total,
            out.cpu.orchestrator,
            out.cpu.workers.iter().sum::<f64>(),
            rayfarm_render::distributed::allocate::spread(&out.cpu.workers),
            out.cpu.redis.iter().sum::<f64>(),
            run.bytes_compressed as f64 / run.paths.max(1) as f64,
            out.redis_bytes as f64 / out.seconds.max(1e-9) / 1e6,
            exr_path.display(),
            png_path.display()
        );
    }
    if !args.quiet
        && let Some(line) = run.paging_summary()
    {
        eprintln!("{line}");
    }
    if let Some(path) = &args.stats {
        let stats = ProcessStats {
            scene: args.scene.clone(),
            output: exr_path.display().to_string(),
            width: r.image.width,
            height: r.image.height,
            spp,
            spp_reached: r.spp,
            stopped,
            estimated_error: r.error,
            processes: p.processes,
            redis_shards: out.cpu.redis.len(),
            treelets,
            paths: run.paths,
            rays_traced: rays,
            ray_transfers: run.ray_transfers,
            bytes_per_ray_transfer: per_transfer,
            redis_bytes: out.redis_bytes,
            redis_bytes_per_second: out.redis_bytes as f64 / out.seconds.max(1e-9),
            cpu: &out.cpu,
            render_phase_cpu: &out.render_cpu,
            mrays_per_cpu_second: rays as f64 / out.cpu.total.max(1e-9) / 1e6,
            mrays_per_render_phase_cpu_second: rays as f64 / out.render_cpu.total.max(1e-9) / 1e6,
            allocation: &r.allocation,
            allocation_summary: r.allocation.summary(),
            profile: r.profile.as_ref().map(|p| &p.0.run),
            render: run,
            deaths: r.render.deaths,
            events: &r.events,
            worker_memory: args.worker_memory,
            peak_worker_rss_bytes: r
                .profile
                .iter()
                .map(|p| &p.0.run)
                .chain([run])
                .flat_map(|s| s.workers.iter().map(|w| w.peak_rss_bytes))
                .max()
                .unwrap_or(0),
            worker_processes: &out.workers,
            wall_seconds: wall.elapsed().as_secs_f64(),
        };
        let json = serde_json::to_string_pretty(&stats)?;
        std::fs::write(path, json + "\n").with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
