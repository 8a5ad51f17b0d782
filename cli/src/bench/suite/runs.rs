//! The matrix of the suite: scenes generated and prepared (cached between runs), the
//! single-process baseline, and the embedded and multi-process runs.

use super::{RunRecord, SceneRecord, SingleRecord, SuiteResult};
use crate::bench::BenchArgs;
use crate::generate::terrain::{TerrainSpec, generate};
use crate::generate::{BYTES_PER_TRIANGLE, BYTES_PER_VERTEX};
use crate::prepare::PrepareStats;
use anyhow::{Context, Result};
use rayfarm_orchestrator::cluster::{Cluster, LocalOptions};
use rayfarm_render::distributed::embedded::{DistOptions, render_embedded};
use rayfarm_render::distributed::job::{RunStats, apply_overrides};
use rayfarm_render::distributed::queue::MemQueue;
use rayfarm_render::prepared::BlobIoError;
use rayfarm_render::prepared::blob::BlobBytes;
use rayfarm_render::prepared::{MANIFEST, manifest_hash};
use rayfarm_render::prepared::{Manifest, load_prepared, parse_manifest};
use rayfarm_render::render::{Progress, render};
use rayfarm_store::{BlobStore, LocalStore};
use rayfarm_telemetry::cpu::process_cpu_seconds;
use std::path::Path;
use std::time::Instant;

/// Scenes up to this size also render in one process (the baseline).
const SINGLE_MAX_FRACTION_OF_MEMORY: f64 = 0.45;

fn memory_bytes() -> u64 {
    std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("MemTotal:"))
                .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
        })
        .map_or(0, |kb| kb * 1024)
}

/// Generate and prepare the terrain of about `gb` GB under `cache` (reused when its
/// manifest is there).
fn scene(a: &BenchArgs, gb: f64, cache: &Path) -> Result<(SceneRecord, std::path::PathBuf)> {
    let budget = a
        .suite_treelet_bytes
        .unwrap_or((((gb * 1e9) / 10.0) as u64).max(4 << 20));
    let name = format!(
        "terrain-{gb}g-{}x{}-{}spp{}",
        a.suite_resolution.0,
        a.suite_resolution.1,
        a.suite_spp,
        a.suite_treelet_bytes
            .map_or(String::new(), |b| format!("-{b}b-treelets"))
    );
    let src = cache.join(&name);
    let dir = cache.join(format!("{name}-prepared"));
    let stats_file = cache.join(format!("{name}-prepare-stats.json"));
    let unique = (200.0 * gb).round() as u32;
    // Rocks are 5120 triangles each (level 4); the terrain takes the rest.
    let rock_bytes = unique as f64 * (5120.0 * BYTES_PER_TRIANGLE + 2562.0 * BYTES_PER_VERTEX);
    // A terrain triangle with its half vertex measures about this once prepared in
    // tiles of 2M triangles (fragment borders duplicate fewer vertices than the
    // generator's margin assumes).
    let per_tri = BYTES_PER_TRIANGLE;
    let triangles = ((gb * 1e9 - rock_bytes).max(1e6) / per_tri) as u64;
    let (mut gen_s, mut prep_s) = (0.0, 0.0);
    if !dir.join(MANIFEST).exists() {
        let _ = std::fs::remove_dir_all(&src);
        let _ = std::fs::remove_dir_all(&dir);
        let t0 = Instant::now();
        let spec = TerrainSpec {
            triangles,
            tile_triangles: 2_000_000,
            instances: 2000,
            unique,
            rock_level: 4,
            seed: 1,
            resolution: a.suite_resolution,
            spp: a.suite_spp,
        };
        let g = generate(&spec, &src)?;
        gen_s = t0.elapsed().as_secs_f64();
        println!("  generated {} triangles in {gen_s:.1} s", g.triangles);
        // `rayfarm prepare` in a process of its own, as a user runs it: its peak
        // memory is the suite's prepare-memory curve.
        let t1 = Instant::now();
        let exe = std::env::current_exe().context("locating the rayfarm binary")?;
        let status = std::process::Command::new(&exe)
            .arg("prepare")
            .arg(&g.scene)
            .arg("--out")
            .arg(&dir)
            .args(["--treelet-bytes", &budget.to_string(), "--quiet"])
            .arg("--stats-json")
            .arg(&stats_file)
            .status()
            .with_context(|| format!("running {} prepare", exe.display()))?;
        if !status.success() {
            anyhow::bail!("rayfarm prepare {} failed: {status}", g.scene.display());
        }
        prep_s = t1.elapsed().as_secs_f64();
        // The source geometry is not needed again.
        let _ = std::fs::remove_dir_all(&src);
    }
    let m = read_manifest(a, &dir)?;
    let prepare_stats: Option<PrepareStats> = std::fs::read(&stats_file)
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok());
    if let Some(p) = &prepare_stats {
        println!(
            "  prepared {} treelets ({:.2} GB) with a peak of {:.2} GB resident{}",
            p.treelets,
            p.blob_bytes as f64 / 1e9,
            p.peak_rss_bytes as f64 / 1e9,
            p.cut_peak_rss_bytes.map_or(String::new(), |c| format!(
                " ({:.2} GB cutting and writing)",
                c as f64 / 1e9
            ))
        );
    }
    Ok((
        SceneRecord {
            target_gb: gb,
            triangles: m.treelets.iter().map(|t| t.triangles).sum(),
            bytes: m.treelets.iter().map(|t| t.bytes).sum(),
            treelets: m.treelets.len(),
            treelet_bytes: m.treelet_bytes,
            generate_seconds: gen_s,
            prepare_seconds: prep_s,
            prepare_peak_rss_bytes: prepare_stats.as_ref().map(|p| p.peak_rss_bytes),
            prepare_cut_peak_rss_bytes: prepare_stats.as_ref().and_then(|p| p.cut_peak_rss_bytes),
            single: None,
        },
        dir,
    ))
}

/// The prepared scene in `dir`, set to the suite's image size and samples (a scene
/// prepared elsewhere and linked into the cache renders like the generated ones).
fn read_manifest(a: &BenchArgs, dir: &Path) -> Result<Manifest> {
    let bytes = LocalStore::new(dir).get(MANIFEST)?;
    let mut m = parse_manifest(&bytes, &dir.join(MANIFEST).display().to_string())?;
    let (w, h) = a.suite_resolution;
    let ov = rayfarm_render::builder::Overrides {
        spp: Some(a.suite_spp),
        resolution: Some(glam::UVec2::new(w, h)),
        ..Default::default()
    };
    apply_overrides(&mut m, &ov);
    Ok(m)
}

fn fetcher(dir: &Path) -> impl Fn(&str) -> Result<BlobBytes, BlobIoError> + Sync + use<> {
    let store = LocalStore::new(dir);
    move |name: &str| crate::prepare::fetch_kept(&store, name)
}

fn single(dir: &Path, m: &Manifest, threads: usize) -> Result<SingleRecord> {
    let fetch = fetcher(dir);
    let t0 = Instant::now();
    let sc = load_prepared(m, &fetch)?;
    let load_seconds = t0.elapsed().as_secs_f64();
    let c0 = process_cpu_seconds();
    let t1 = Instant::now();
    let (_, st) = render(&sc, threads, &Progress::default())?;
    let cpu = process_cpu_seconds() - c0;
    let rays = st.rays.closest + st.rays.shadow;
    Ok(SingleRecord {
        threads,
        load_seconds,
        render_seconds: t1.elapsed().as_secs_f64(),
        rays,
        cpu_seconds: cpu,
        rays_per_cpu_second: rays as f64 / cpu.max(1e-9),
    })
}

/// Slowest and mean load of a phase's workers, and mean bytes loaded.
fn loads(r: &RunStats) -> (f64, f64, f64) {
    let n = r.workers.len().max(1) as f64;
    let max = r.workers.iter().map(|w| w.load_seconds).fold(0.0, f64::max);
    let mean = r.workers.iter().map(|w| w.load_seconds).sum::<f64>() / n;
    let bytes = r
        .workers
        .iter()
        .map(|w| w.resident_bytes as f64)
        .sum::<f64>()
        / n;
    (max, mean, bytes)
}

fn record(
    sc: &SceneRecord,
    mode: &str,
    workers: u32,
    profile: Option<&RunStats>,
    run: &RunStats,
    all_cpu: Option<f64>,
) -> RunRecord {
    let (pmax, _, _) = profile.map_or((0.0, 0.0, 0.0), loads);
    let (rmax, rmean, rbytes) = loads(run);
    let rays = run.closest_rays + run.shadow_rays;
    RunRecord {
        scene_bytes: sc.bytes,
        scene_gb: sc.target_gb,
        mode: mode.into(),
        workers,
        load_seconds: pmax + rmax,
        profile_seconds: profile.map_or(0.0, |p| (p.seconds - pmax).max(0.0)),
        trace_seconds: (run.seconds - rmax).max(0.0),
        worker_load_seconds_mean: rmean,
        worker_bytes_mean: rbytes,
        worker_peak_rss_bytes: profile
            .into_iter()
            .chain([run])
            .flat_map(|r| r.workers.iter().map(|w| w.peak_rss_bytes))
            .max()
            .unwrap_or(0),
        rays,
        cpu_seconds: run.cpu_seconds,
        rays_per_cpu_second: rays as f64 / run.cpu_seconds.max(1e-9),
        efficiency: None,
        all_cpu_seconds: all_cpu,
        efficiency_all_cpu: None,
        bytes_per_ray_transfer: run.ray_bag_bytes as f64 / run.ray_transfers.max(1) as f64,
        transfers_per_path: run.ray_transfers as f64 / run.paths.max(1) as f64,
        timeline: Vec::new(),
    }
}

fn embedded(dir: &Path, m: &Manifest, sc: &SceneRecord, workers: u32) -> Result<RunRecord> {
    let fetch = fetcher(dir);
    let opts = DistOptions {
        workers,
        profile_width: 160,
        ..Default::default()
    };
    let out = render_embedded(m, &fetch, &opts, &MemQueue::default())?;
    let run = &out.run;
    Ok(record(
        sc,
        "embedded",
        workers,
        out.profile.as_ref().map(|p| &p.0),
        run,
        None,
    ))
}

fn processes(
    dir: &Path,
    m: &Manifest,
    sc: &SceneRecord,
    workers: u32,
    exe: &Path,
) -> Result<RunRecord> {
    let hash = manifest_hash(&LocalStore::new(dir).get(MANIFEST)?);
    let logs = dir.join("logs");
    std::fs::create_dir_all(&logs)?;
    let opts = LocalOptions {
        processes: workers,
        redis_shards: workers.div_ceil(8),
        worker_command: vec![exe.into(), "worker".into()],
        log_dir: Some(logs),
        profile: Some(rayfarm_render::distributed::job::ProfilePass::new(160, 5)),
        stall_after: std::time::Duration::from_secs(600),
        dead_after: std::time::Duration::from_secs(30),
        ..Default::default()
    };
    let c = Cluster::start(&dir.display().to_string(), m.clone(), &hash, opts)?;
    let t0 = Instant::now();
    let mut timeline = Vec::new();
    let out =
        c.wait(|p| timeline.push((t0.elapsed().as_secs_f64(), p.phase.clone(), p.paths_done)))?;
    let r = &out.result;
    let mut rec = record(
        sc,
        "processes",
        workers,
        r.profile.as_ref().map(|p| &p.0.run),
        &r.render.run,
        Some(out.render_cpu.total),
    );
    rec.timeline = timeline;
    Ok(rec)
}

/// Memory a run may need at worst: every worker's share (or its treelet, if workers
/// outnumber the treelets and hold copies), plus a treelet blob per worker while they
/// all load at once; the embedded runtime profiles with a worker per service, and its
/// threads' allocator arenas keep some of one phase's memory into the next.
fn run_needs(sc: &SceneRecord, largest: u64, workers: u32, services: u32, mode: &str) -> u64 {
    let n = u64::from(workers);
    let held = sc.bytes.max(n * largest);
    if mode == "embedded" {
        held + u64::from(workers.max(services)) * largest + sc.bytes / 2
    } else {
        held + n * largest
    }
}

/// Run every scene size × mode × worker count, writing what is done so far to
/// `checkpoint` after each run (a run that fails or is killed leaves the rest).
pub fn run_matrix(a: &BenchArgs, have_single: &[f64], checkpoint: &Path) -> Result<SuiteResult> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let memory = memory_bytes();
    let exe = std::env::current_exe().context("locating the rayfarm executable")?;
    let cache = a
        .cache
        .clone()
        .unwrap_or_else(|| std::env::temp_dir().join("rayfarm-bench-suite"));
    std::fs::create_dir_all(&cache).with_context(|| format!("creating {}", cache.display()))?;
    let mut scenes: Vec<SceneRecord> = Vec::new();
    let mut runs: Vec<RunRecord> = Vec::new();
    let date = jiff::Timestamp::now()
        .round(jiff::Unit::Second)?
        .to_string();
    let result = |scenes: &[SceneRecord], runs: &[RunRecord]| SuiteResult {
        date: date.clone(),
        cores,
        memory_bytes: memory,
        resolution: a.suite_resolution,
        spp: a.suite_spp,
        scenes: scenes.to_vec(),
        runs: runs.to_vec(),
    };
    let save = |r: &SuiteResult| -> Result<()> {
        let mut bytes = serde_json::to_vec_pretty(r)?;
        bytes.push(b'\n');
        std::fs::write(checkpoint, bytes)
            .with_context(|| format!("writing {}", checkpoint.display()))
    };
    for &gb in &a.sizes {
        println!("scene of {gb} GB:");
        let (mut sc, dir) = scene(a, gb, &cache)?;
        let m = read_manifest(a, &dir)?;
        println!(
            "  {} treelets, {:.2} GB in memory, {} triangles",
            sc.treelets,
            sc.bytes as f64 / 1e9,
            sc.triangles
        );
        if a.suite_prepare_only {
            std::fs::remove_dir_all(&dir)
                .with_context(|| format!("removing the measured scene {}", dir.display()))?;
            scenes.push(sc);
            save(&result(&scenes, &runs))?;
            continue;
        }
        if (sc.bytes as f64) < SINGLE_MAX_FRACTION_OF_MEMORY * memory as f64
            && !have_single.contains(&gb)
        {
            let s = single(&dir, &m, cores)?;
            println!(
                "  single process ({cores} threads): load {:.1} s, render {:.1} s, {:.3} Mrays per CPU-s",
                s.load_seconds,
                s.render_seconds,
                s.rays_per_cpu_second / 1e6
            );
            sc.single = Some(s);
        }
        let largest = m.treelets.iter().map(|t| t.bytes).max().unwrap_or(0);
        let services = m.treelets.len() as u32 + 2;
        for mode in &a.modes {
            for &n in &a.suite_workers {
                let need = run_needs(&sc, largest, n, services, mode);
                if need as f64 > 0.75 * memory as f64 {
                    println!(
                        "  {mode:>9} × {n:>2}: skipped, it could need {:.1} GB at once ({:.1} GB here)",
                        need as f64 / 1e9,
                        memory as f64 / 1e9
                    );
                    continue;
                }
                let rec = match mode.as_str() {
                    "embedded" => embedded(&dir, &m, &sc, n)?,
                    "processes" => processes(&dir, &m, &sc, n, &exe)?,
                    other => anyhow::bail!("--modes: '{other}' is not embedded or processes"),
                };
                println!(
                    "  {mode:>9} × {n:>2}: load {:.1} s, profile {:.1} s, trace {:.1} s, {:.1} B per ray transfer, {:.3} Mrays per CPU-s of bag work",
                    rec.load_seconds,
                    rec.profile_seconds,
                    rec.trace_seconds,
                    rec.bytes_per_ray_transfer,
                    rec.rays_per_cpu_second / 1e6
                );
                runs.push(rec);
                let mut partial = scenes.clone();
                partial.push(sc.clone());
                save(&result(&partial, &runs))?;
            }
        }
        let _ = std::fs::remove_dir_all(dir.join("logs"));
        scenes.push(sc);
    }
    set_efficiency(&scenes, &mut runs);
    Ok(result(&scenes, &runs))
}

/// Efficiency against the single process on the same scene, else on the largest scene
/// that ran single (per-CPU throughput barely depends on scene size).
pub fn set_efficiency(scenes: &[SceneRecord], runs: &mut [RunRecord]) {
    let fallback = scenes
        .iter()
        .rev()
        .find_map(|s| s.single.as_ref().map(|x| x.rays_per_cpu_second));
    for r in runs.iter_mut() {
        let base = scenes
            .iter()
            .find(|s| s.target_gb == r.scene_gb)
            .and_then(|s| s.single.as_ref().map(|x| x.rays_per_cpu_second))
            .or(fallback);
        r.efficiency = base.map(|b| r.rays_per_cpu_second / b);
        r.efficiency_all_cpu = base
            .zip(r.all_cpu_seconds)
            .map(|(b, c)| r.rays as f64 / c.max(1e-9) / b);
    }
}
