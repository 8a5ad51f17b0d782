//! `rayfarm bench --only dist`: the distributed renderer against the single-process one
//! on bmw-m6 cut into treelets: bytes per ray transfer after compression, compression
//! ratio and speed, ray transfers per path, and efficiency (rays traced per CPU-second,
//! distributed, over the same for the single-process renderer, same image).

use crate::bench::BenchArgs;
use anyhow::{Result, bail};
use rayfarm_render::builder::{Overrides, load_scene};
use rayfarm_render::diag::Diagnostics;
use rayfarm_render::distributed::bag::Codec;
use rayfarm_render::distributed::embedded::{DistOptions, render_embedded};
use rayfarm_render::distributed::queue::MemQueue;
use rayfarm_render::prepared::BlobIoError;
use rayfarm_render::prepared::blob::{AlignedBuf, BlobBytes};
use rayfarm_render::prepared::{PrepareOptions, prepare};
use rayfarm_render::render::{Progress, render};
use rayfarm_render::scene::Scene;
use rayfarm_telemetry::cpu::process_cpu_seconds;
use std::collections::HashMap;

/// Rays per CPU-second of the single-process renderer on `scene`, best of `repeat`, on
/// one thread and on every core: on a VM whose cores share a physical core or memory
/// bandwidth, per-CPU throughput drops when all cores work, so distributed runs are
/// compared with the single process at the same concurrency.
pub fn single_rates(scene: &Scene, repeat: usize) -> Result<HashMap<usize, f64>> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut single_rate = HashMap::new();
    for threads in [1, cores] {
        let mut best = f64::INFINITY;
        let mut rays = 0u64;
        for _ in 0..repeat.max(1) {
            let c0 = process_cpu_seconds();
            let (_, st) = render(scene, threads, &Progress::default())?;
            best = best.min(process_cpu_seconds() - c0);
            rays = st.rays.closest + st.rays.shadow;
        }
        single_rate.insert(threads, rays as f64 / best);
        println!(
            "single process, {threads} thread(s): {:.3} Mrays per CPU-second ({rays} rays, {best:.2} CPU-s)",
            rays as f64 / best / 1e6
        );
    }
    Ok(single_rate)
}

/// bmw-m6 at 480x270, `--dist-spp` samples, depth 5 (what the distributed benchmarks
/// render).
pub fn bench_scene(a: &BenchArgs) -> Result<Scene> {
    let path = a.scenes.join("bmw-m6").join("scene.pbrt");
    if !path.exists() {
        bail!(
            "{} not found (pass --scenes or set RAYFARM_SCENES)",
            path.display()
        );
    }
    let ov = Overrides {
        spp: Some(a.dist_spp),
        resolution: Some(glam::UVec2::new(480, 270)),
        max_depth: Some(5),
        seed: None,
    };
    let mut diag = Diagnostics::default();
    let (scene, _) = load_scene(&path, &ov, &mut diag).map_err(anyhow::Error::from)?;
    Ok(scene)
}

/// Run the distributed benchmark.
pub fn bench_dist(a: &BenchArgs) -> Result<()> {
    let scene = bench_scene(a)?;
    let mut blobs: HashMap<String, Vec<u8>> = HashMap::new();
    let m = prepare(
        &scene,
        "bmw-m6",
        &PrepareOptions {
            treelet_bytes: a.treelet_bytes_dist,
        },
        &mut |n, d| {
            blobs.insert(n.to_string(), d.to_vec());
            Ok(())
        },
    )?;
    println!(
        "bmw-m6 at 480x270, {} spp, depth 5: {} treelets of at most {}, {} workers",
        a.dist_spp,
        m.treelets.len(),
        crate::size::show_size(a.treelet_bytes_dist),
        a.workers,
    );
    let single_rate = single_rates(&scene, a.repeat)?;
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let fetch = |name: &str| -> Result<BlobBytes, BlobIoError> {
        blobs
            .get(name)
            .map(|b| BlobBytes::Owned(Box::new(AlignedBuf::from_slice(b))))
            .ok_or_else(|| format!("no blob {name}").into())
    };
    for (codec, concurrency, rep) in [
        (Codec::Lz4, cores, true),
        (Codec::Lz4, cores, false),
        (Codec::Zstd(1), cores, false),
        (Codec::Lz4, 1, false),
    ] {
        let opts = DistOptions {
            workers: a.workers,
            codec,
            concurrency,
            replicate_root: rep,
            ..Default::default()
        };
        // (output, (the whole job's CPU of every thread, its wall time))
        let mut best: Option<(
            rayfarm_render::distributed::embedded::DistOutput,
            (f64, f64),
        )> = None;
        for _ in 0..a.repeat {
            let (c0, t0) = (process_cpu_seconds(), std::time::Instant::now());
            let out = render_embedded(&m, &fetch, &opts, &MemQueue::default())?;
            let job = (process_cpu_seconds() - c0, t0.elapsed().as_secs_f64());
            if best
                .as_ref()
                .is_none_or(|b| out.run.cpu_seconds < b.0.run.cpu_seconds)
            {
                best = Some((out, job));
            }
        }
        let Some((out, (job_cpu, job_wall))) = best else {
            continue;
        };
        let r = &out.run;
        let rays = r.closest_rays + r.shadow_rays;
        let rate = rays as f64 / r.cpu_seconds;
        println!(
            "distributed, {codec:?}, {concurrency} at a time, root replicated {rep}: {:.1} B per ray transfer ({:.1} B uncompressed, \
             ratio {:.2}), {:.1} wire bytes per path (every bag), compression {:.2} GB/s per core, {:.3} ray transfers per path, {} bags",
            r.ray_bag_bytes as f64 / r.ray_transfers.max(1) as f64,
            r.ray_bag_bytes_uncompressed as f64 / r.ray_transfers.max(1) as f64,
            r.bytes_uncompressed as f64 / r.bytes_compressed.max(1) as f64,
            r.bytes_compressed as f64 / r.paths.max(1) as f64,
            r.bytes_uncompressed as f64 / r.compress_seconds.max(1e-9) / 1e9,
            r.ray_transfers as f64 / r.paths.max(1) as f64,
            r.bags
        );
        println!(
            "  {:.3} Mrays per CPU-second ({rays} rays, {:.2} CPU-s over {} workers, loading excluded): \
             efficiency {:.0}% of the single process at the same concurrency ({:.0}% of one thread)",
            rate / 1e6,
            r.cpu_seconds,
            r.workers.len(),
            100.0 * rate / single_rate[&concurrency],
            100.0 * rate / single_rate[&1],
        );
        let job_rate = rays as f64 / job_cpu.max(1e-9);
        println!(
            "  whole job ({job_cpu:.2} CPU-s of every thread, profiling, loads and orchestration included, {job_wall:.2}s wall): \
             efficiency {:.0}% of the single process at the same concurrency",
            100.0 * job_rate / single_rate[&concurrency],
        );
        let kinds: Vec<(u64, u64)> = (0..3)
            .map(|k| {
                r.workers.iter().fold((0, 0), |(n, b), w| {
                    (n + w.stats.rays_out_kind[k], b + w.stats.ray_bytes_kind[k])
                })
            })
            .collect();
        println!(
            "  ray records (uncompressed): new {:.1} B ×{}, mid-traversal {:.1} B ×{}, finished (to shade) {:.1} B ×{}",
            kinds[0].1 as f64 / kinds[0].0.max(1) as f64,
            kinds[0].0,
            kinds[1].1 as f64 / kinds[1].0.max(1) as f64,
            kinds[1].0,
            kinds[2].1 as f64 / kinds[2].0.max(1) as f64,
            kinds[2].0
        );
        if concurrency == cores && codec == Codec::Lz4 {
            println!("  allocation: {}", out.allocation.summary());
        }
    }
    Ok(())
}
