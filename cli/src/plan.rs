//! `rayfarm plan`: run a distributed render's profiling pass only and print what the
//! render would cost before any worker pool is provisioned: the allocation, each
//! worker's memory, wall time and CPU-hours, ray transfers, wire bytes and Redis
//! bandwidth, at the workers asked for and at the count that would be fastest for no
//! more CPU-hours ([`rayfarm_render::distributed::forecast`]). The traffic of each of
//! the two allocations is measured on the profiling pass's job run again on it (a
//! trial, as cheap as the profile: its treelets are the profile's), then scaled.

use crate::render::ImageArgs;
use crate::render::workers::Source;
use crate::size::{parse_size, show_size};
use anyhow::{Context, Result, bail};
use clap::Args;
use rayfarm_render::distributed::embedded::{
    DistOptions, allocate_for, paging, profile_embedded, trial_embedded,
};
use rayfarm_render::distributed::forecast::{Forecast, Forecaster, Plan, ProfileRun, Runtime};
use rayfarm_render::distributed::queue::MemQueue;
use rayfarm_render::distributed::worker::Kept;

/// Arguments of `rayfarm plan`.
#[derive(Args, Debug)]
pub struct PlanArgs {
    /// The pbrt-v4 scene file, or a prepared scene (its manifest.json, directory, or
    /// s3://bucket/prefix).
    pub scene: String,
    /// Workers the render would run on.
    #[arg(long)]
    pub workers: u32,
    /// Memory budget of one worker (e.g. 1.5GiB), as the render's `--worker-memory`.
    #[arg(long, value_parser = parse_size)]
    pub worker_memory: Option<u64>,
    /// Samples, image size and depth, as the render's.
    #[command(flatten)]
    pub image: ImageArgs,
    /// Treelet budget when cutting a scene file, as the render's `--treelet-bytes`.
    #[arg(long)]
    pub treelet_bytes: Option<String>,
    /// Predict `rayfarm render --workers N` on this machine (the workers share its
    /// cores) instead of a cluster with a core for every worker.
    #[arg(long)]
    pub embedded: bool,
    /// Print the plan as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Run `rayfarm plan`.
pub fn run(args: PlanArgs) -> Result<()> {
    if args.workers == 0 {
        bail!("--workers must be at least 1");
    }
    let ov = args.image.overrides(None)?;
    let src = Source::open(
        &args.scene,
        &ov,
        args.workers,
        args.treelet_bytes.as_deref(),
        args.worker_memory,
        args.json,
    )?;
    let m = &src.manifest;
    // The render's own options, so the profile and the allocations are the render's.
    let opts = DistOptions {
        workers: args.workers,
        worker_memory: args.worker_memory,
        ..Default::default()
    };
    let paging = paging(m, &opts).context("the workers' memory")?;
    let fetch = |name: &str| src.fetch(name);
    let queue = MemQueue::default();
    let kept = Kept::default();
    let profiled = profile_embedded(m, &fetch, &opts, &queue, &kept).context("profiling pass")?;
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get()) as u32;
    let runtime = if args.embedded {
        Runtime::Embedded { cores }
    } else {
        Runtime::Cluster
    };
    let profile = ProfileRun {
        run: &profiled.0,
        loads: &profiled.1,
        depth: opts.profile_depth,
        cores,
    };
    let fc = Forecaster::new(m, &profile, runtime, paging);
    let mut p = fc
        .plan(args.workers, &|n| {
            allocate_for(m, &profiled.1, &opts, n, paging)
        })
        .context("forecasting the render")?;
    // The traffic and work of each allocation planned, measured on a trial.
    let other = p.fastest_at_same_cost.workers != p.asked.workers;
    let mut planned = vec![&mut p.asked];
    if other {
        planned.push(&mut p.fastest_at_same_cost);
    }
    for f in planned {
        let trial = trial_embedded(m, &fetch, &opts, &queue, &kept, &f.allocation)
            .with_context(|| format!("trial of the allocation on {} workers", f.workers))?;
        fc.with_trial(f, &trial);
    }
    // The model chose the other count; if its trial says otherwise, none is better.
    let (a, b) = (&p.asked, &p.fastest_at_same_cost);
    if !(other && b.cpu_hours <= a.cpu_hours * (1.0 + 1e-9) && b.render_seconds < a.render_seconds)
    {
        p.fastest_at_same_cost = p.asked.clone();
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&p)?);
    } else {
        print!("{}", show(&args.scene, &p));
    }
    Ok(())
}

/// The plan for people.
fn show(scene: &str, p: &Plan) -> String {
    let pf = &p.profile;
    let mut out = format!(
        "{scene}: {} paths of up to {} bounces, profiled on {} paths of {} in {:.2} s ({:.2} segments a path{})\n",
        p.paths,
        p.depth,
        pf.paths,
        pf.depth,
        pf.seconds,
        pf.segments_per_path,
        if p.depth_factor != 1.0 {
            format!(", ×{:.2} at the render's depth", p.depth_factor)
        } else {
            String::new()
        }
    );
    out += &match p.runtime {
        Runtime::Cluster => "on a cluster, a core for every worker:\n".to_string(),
        Runtime::Embedded { cores } => {
            format!("in this process, the workers sharing {cores} cores:\n")
        }
    };
    out += &forecast("asked", &p.asked);
    if p.fastest_at_same_cost.workers != p.asked.workers {
        out += &forecast("fastest for no more CPU-hours", &p.fastest_at_same_cost);
    } else {
        out += &format!(
            "  no other worker count (1 to {}) is faster for no more CPU-hours\n",
            (p.asked.workers * 4).min(1024)
        );
    }
    out
}

fn forecast(what: &str, f: &Forecast) -> String {
    let most = f.worker_memory_bytes.iter().copied().max().unwrap_or(0);
    format!(
        "  {what}: {} workers: {}\n    \
         memory: {} the most a worker needs ({})\n    \
         time: {:.2} s ({:.2} s loading), {:.4} CPU-hours\n    \
         traffic{}: {:.0} ray transfers, {} on the wire, Redis {}/s\n",
        f.workers,
        f.allocation_summary,
        show_size(most),
        f.worker_memory_bytes
            .iter()
            .map(|b| show_size(*b))
            .collect::<Vec<_>>()
            .join(", "),
        f.render_seconds,
        f.load_seconds,
        f.cpu_hours,
        if f.traffic_from_trial {
            " (from a trial of this allocation)"
        } else {
            ""
        },
        f.ray_transfers,
        show_size(f.wire_bytes as u64),
        show_size(f.redis_bytes_per_second as u64),
    )
}
