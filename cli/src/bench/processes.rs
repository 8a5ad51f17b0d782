//! `rayfarm bench --only processes`: the multi-process renderer (worker processes, Redis
//! shards, the orchestrator) against the single-process one on bmw-m6, for several
//! process counts: bytes per ray transfer, Redis bytes moved per second, and efficiency
//! counting the CPU of every process (whole job, and the render phase alone).

use crate::bench::BenchArgs;
use crate::bench::distributed::{bench_scene, single_rates};
use anyhow::{Context, Result};
use rayfarm_orchestrator::cluster::{Cluster, LocalOptions};
use rayfarm_render::distributed::job::apply_overrides;
use rayfarm_render::prepared::{MANIFEST, manifest_hash};
use rayfarm_render::prepared::{PrepareOptions, prepare};
use rayfarm_store::{BlobStore, LocalStore};

/// Run the multi-process benchmark.
pub fn bench_processes(a: &BenchArgs) -> Result<()> {
    let scene = bench_scene(a)?;
    let dir = std::env::temp_dir().join(format!("rayfarm-bench-procs-{}", std::process::id()));
    let store = LocalStore::new(&dir);
    let mut m = prepare(
        &scene,
        "bmw-m6",
        &PrepareOptions {
            treelet_bytes: a.treelet_bytes_dist,
        },
        &mut |n, d| store.put(n, d).map_err(Into::into),
    )?;
    let json = serde_json::to_vec_pretty(&m)?;
    store.put(MANIFEST, &json)?;
    apply_overrides(&mut m, &Default::default());
    println!(
        "bmw-m6 at 480x270, {} spp, depth 5: {} treelets of at most {}, {} shards",
        a.dist_spp,
        m.treelets.len(),
        crate::size::show_size(a.treelet_bytes_dist),
        a.redis_shards
    );
    let single = single_rates(&scene, a.repeat)?;
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let exe = std::env::current_exe().context("locating the rayfarm executable")?;
    let r = run_all(a, &dir, &m, &json, &exe, &single, cores);
    let _ = std::fs::remove_dir_all(&dir);
    r
}

fn run_all(
    a: &BenchArgs,
    dir: &std::path::Path,
    m: &rayfarm_render::prepared::Manifest,
    json: &[u8],
    exe: &std::path::Path,
    single: &std::collections::HashMap<usize, f64>,
    cores: usize,
) -> Result<()> {
    let logs = dir.join("logs");
    std::fs::create_dir_all(&logs)?;
    for &n in &a.processes {
        let opts = LocalOptions {
            processes: n,
            redis_shards: a.redis_shards,
            worker_command: vec![exe.into(), "worker".into()],
            log_dir: Some(logs.clone()),
            ..Default::default()
        };
        let c = Cluster::start(
            &dir.display().to_string(),
            m.clone(),
            &manifest_hash(json),
            opts,
        )?;
        let out = c.wait(|_| {})?;
        let run = &out.result.render.run;
        let rays = (run.closest_rays + run.shadow_rays) as f64;
        let base = single[&cores];
        println!(
            "{n} processes: {:.1} B per ray transfer, {:.1} wire bytes per path (every bag), {:.3} transfers per path, {} bags, Redis {:.1} MB/s ({:.1} MB in {:.2}s)",
            run.ray_bag_bytes as f64 / run.ray_transfers.max(1) as f64,
            run.bytes_compressed as f64 / run.paths.max(1) as f64,
            run.ray_transfers as f64 / run.paths.max(1) as f64,
            run.bags,
            out.redis_bytes as f64 / out.seconds.max(1e-9) / 1e6,
            out.redis_bytes as f64 / 1e6,
            out.seconds
        );
        for (what, cpu) in [("whole job", &out.cpu), ("render phase", &out.render_cpu)] {
            println!(
                "  {what}: {:.2} CPU-s (orchestrator {:.2}, workers {:.2}, Redis {:.2}): {:.3} Mrays per CPU-second, efficiency {:.0}% of the single process on {cores} threads ({:.0}% of one thread)",
                cpu.total,
                cpu.orchestrator,
                cpu.workers.iter().sum::<f64>(),
                cpu.redis.iter().sum::<f64>(),
                rays / cpu.total.max(1e-9) / 1e6,
                100.0 * rays / cpu.total.max(1e-9) / base,
                100.0 * rays / cpu.total.max(1e-9) / single[&1],
            );
        }
        println!(
            "  bag work alone (thread CPU of the render phase): {:.2} CPU-s, efficiency {:.0}%",
            run.cpu_seconds,
            100.0 * rays / run.cpu_seconds.max(1e-9) / base
        );
    }
    Ok(())
}
