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

/// bmw-m6 at 480x270, 8 spp, depth 5 (what the distributed benchmarks render).
pub fn bench_scene(a: &BenchArgs) -> Result<Scene> {
    let path = a.scenes.join("bmw-m6").join("scene.pbrt");
    if !path.exists() {
        bail!(
            "{} not found (pass --scenes or set RAYFARM_SCENES)",
            path.display()
        );
    }
    let ov = Overrides {
        spp: Some(8),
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
        "bmw-m6 at 480x270, 8 spp, depth 5: {} treelets of at most {}, {} workers",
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
        let mut best: Option<rayfarm_render::distributed::embedded::DistOutput> = None;
        for _ in 0..a.repeat {
            let out = render_embedded(&m, &fetch, &opts, &MemQueue::default())?;
            if best
                .as_ref()
                .is_none_or(|b| out.run.cpu_seconds < b.run.cpu_seconds)
            {
                best = Some(out);
            }
        }
        let Some(out) = best else { continue };
        let r = &out.run;
        let rays = r.closest_rays + r.shadow_rays;
        let rate = rays as f64 / r.cpu_seconds;
        println!(
            "distributed, {codec:?}, {concurrency} at a time, root replicated {rep}: {:.1} B per ray transfer ({:.1} B uncompressed, \
             ratio {:.2}), compression {:.2} GB/s per core, {:.3} ray transfers per path, {} bags",
            r.ray_bag_bytes as f64 / r.ray_transfers.max(1) as f64,
            r.ray_bag_bytes_uncompressed as f64 / r.ray_transfers.max(1) as f64,
            r.bytes_uncompressed as f64 / r.bytes_compressed.max(1) as f64,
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
