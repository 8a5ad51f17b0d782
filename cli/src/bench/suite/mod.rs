//! `rayfarm bench --only suite`: the scaling benchmark of docs/benchmarks.md. It
//! generates terrain scenes from about 0.5 GB to the largest asked for, cuts each into
//! treelets of at most a tenth of the scene, renders each with the embedded runtime and
//! with worker processes for several worker counts, and the single-process renderer as
//! the baseline; writes everything to `<results>/<date>.json` and draws the plots from
//! that file (`--plot FILE` redraws them from an earlier run).

mod plots;
mod runs;

use crate::bench::BenchArgs;
use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// One generated scene of the matrix.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SceneRecord {
    /// The size asked for, in GB (10^9 bytes).
    pub target_gb: f64,
    /// Triangles stored.
    pub triangles: u64,
    /// In-memory bytes of its treelets (the scene's size).
    pub bytes: u64,
    /// Treelets.
    pub treelets: usize,
    /// Treelet budget used.
    pub treelet_bytes: u64,
    /// Seconds to generate (0 when cached).
    pub generate_seconds: f64,
    /// Seconds to prepare (0 when cached).
    pub prepare_seconds: f64,
    /// Peak resident memory of `rayfarm prepare` on it (`None` in results from before
    /// the suite measured it).
    #[serde(default)]
    pub prepare_peak_rss_bytes: Option<u64>,
    /// Peak resident memory of `prepare`'s cut and write alone (after the scene was
    /// built), where its tables grow with the scene.
    #[serde(default)]
    pub prepare_cut_peak_rss_bytes: Option<u64>,
    /// Single-process baseline, when the scene was rendered that way.
    pub single: Option<SingleRecord>,
}

/// The single-process renderer on a scene.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SingleRecord {
    /// Threads.
    pub threads: usize,
    /// Seconds to load the prepared scene into one process.
    pub load_seconds: f64,
    /// Seconds to render.
    pub render_seconds: f64,
    /// Rays traced (closest-hit + shadow).
    pub rays: u64,
    /// CPU seconds of the render.
    pub cpu_seconds: f64,
    /// Rays per CPU-second.
    pub rays_per_cpu_second: f64,
}

/// One distributed run.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RunRecord {
    /// Scene size (bytes).
    pub scene_bytes: u64,
    /// The scene's target size (GB), naming it.
    pub scene_gb: f64,
    /// `embedded` or `processes`.
    pub mode: String,
    /// Workers.
    pub workers: u32,
    /// Seconds loading treelets (slowest worker, profiling and render phases).
    pub load_seconds: f64,
    /// Seconds of the profiling pass beyond its load.
    pub profile_seconds: f64,
    /// Seconds tracing in the render phase (beyond its load).
    pub trace_seconds: f64,
    /// Mean per-worker load time of the render phase.
    pub worker_load_seconds_mean: f64,
    /// Mean bytes a worker loaded in the render phase.
    pub worker_bytes_mean: f64,
    /// Largest peak resident memory of a worker process (processes mode).
    pub worker_peak_rss_bytes: u64,
    /// Rays traced in the render phase.
    pub rays: u64,
    /// CPU seconds of the workers' bag work in the render phase (thread CPU, after
    /// loading): what R2E2's per-CPU throughput counts.
    pub cpu_seconds: f64,
    /// Rays per CPU-second of bag work.
    pub rays_per_cpu_second: f64,
    /// `rays_per_cpu_second` against the single-process renderer on the same scene (if
    /// it ran), else on the largest scene it ran on.
    pub efficiency: Option<f64>,
    /// Processes mode: every process's CPU in the render phase (orchestrator, workers
    /// including their reload, Redis).
    pub all_cpu_seconds: Option<f64>,
    /// Processes mode: efficiency counting `all_cpu_seconds`.
    pub efficiency_all_cpu: Option<f64>,
    /// Compressed bytes per ray transfer.
    pub bytes_per_ray_transfer: f64,
    /// Ray transfers per path.
    pub transfers_per_path: f64,
    /// (seconds since start, phase, paths done) samples (processes mode).
    pub timeline: Vec<(f64, String, u64)>,
}

/// The whole result file.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SuiteResult {
    /// When it ran (UTC, RFC 3339).
    pub date: String,
    /// Cores of the machine.
    pub cores: usize,
    /// Memory of the machine in bytes.
    pub memory_bytes: u64,
    /// Image size and samples per pixel of every render.
    pub resolution: (u32, u32),
    /// Samples per pixel.
    pub spp: u32,
    /// The scenes.
    pub scenes: Vec<SceneRecord>,
    /// The distributed runs.
    pub runs: Vec<RunRecord>,
}

/// Run the suite (or only redraw its plots with `--plot`).
pub fn run(a: &BenchArgs) -> Result<()> {
    if let Some(file) = &a.plot {
        let r: SuiteResult = serde_json::from_slice(
            &std::fs::read(file).with_context(|| format!("reading {}", file.display()))?,
        )
        .with_context(|| format!("parsing {}", file.display()))?;
        let dir = file.with_extension("");
        return draw(&r, &dir);
    }
    if a.sizes.is_empty() || a.sizes.iter().any(|&s| !(0.001..=1000.0).contains(&s)) {
        bail!("--sizes must be scene sizes in GB, e.g. 0.5,1,2,4,8");
    }
    let earlier: Option<SuiteResult> = match &a.append {
        Some(f) => Some(
            serde_json::from_slice(
                &std::fs::read(f).with_context(|| format!("reading {}", f.display()))?,
            )
            .with_context(|| format!("parsing {}", f.display()))?,
        ),
        None => None,
    };
    let known: Vec<f64> = earlier
        .iter()
        .flat_map(|r| r.scenes.iter().filter(|s| s.single.is_some()))
        .map(|s| s.target_gb)
        .collect();
    std::fs::create_dir_all(&a.results)
        .with_context(|| format!("creating {}", a.results.display()))?;
    let stamp = jiff::Timestamp::now()
        .round(jiff::Unit::Second)?
        .to_string()
        .replace(':', "-");
    let partial = a.results.join(format!("{stamp}.partial.json"));
    let mut r = runs::run_matrix(a, &known, &partial)?;
    let _ = std::fs::remove_file(&partial);
    if let Some(mut e) = earlier {
        for s in r.scenes {
            if !e.scenes.iter().any(|x| x.target_gb == s.target_gb) {
                e.scenes.push(s);
            }
        }
        e.scenes.sort_by(|x, y| x.target_gb.total_cmp(&y.target_gb));
        e.runs.extend(r.runs);
        runs::set_efficiency(&e.scenes, &mut e.runs);
        r = e;
    }
    let file = match &a.append {
        Some(f) => f.clone(),
        None => a.results.join(format!("{stamp}.json")),
    };
    let mut bytes = serde_json::to_vec_pretty(&r)?;
    bytes.push(b'\n');
    std::fs::write(&file, bytes).with_context(|| format!("writing {}", file.display()))?;
    println!("wrote {}", file.display());
    draw(&r, &file.with_extension(""))
}

fn draw(r: &SuiteResult, dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut files: Vec<PathBuf> = plots::draw_all(r, dir)?;
    let md = dir.join("summary.md");
    std::fs::write(&md, summary(r)).with_context(|| format!("writing {}", md.display()))?;
    files.push(md);
    for f in files {
        println!("wrote {}", f.display());
    }
    Ok(())
}

fn pct(v: Option<f64>) -> String {
    v.map_or("–".into(), |x| format!("{:.0} %", 100.0 * x))
}

/// The result as Markdown tables (what docs/benchmarks.md quotes).
pub fn summary(r: &SuiteResult) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "Run {} on {} cores, {:.1} GiB; every render {}x{} at {} spp.\n",
        r.date,
        r.cores,
        r.memory_bytes as f64 / (1u64 << 30) as f64,
        r.resolution.0,
        r.resolution.1,
        r.spp
    );
    let _ = writeln!(
        s,
        "| scene | in memory | triangles | treelets | prepare: peak memory | of which cut and write | single process: load | single: Mrays/CPU-s |\n|---|---|---|---|---|---|---|---|"
    );
    for sc in &r.scenes {
        let (load, rate) = sc.single.as_ref().map_or(("–".into(), "–".into()), |x| {
            (
                format!("{:.1} s", x.load_seconds),
                format!("{:.3}", x.rays_per_cpu_second / 1e6),
            )
        });
        let prep = sc
            .prepare_peak_rss_bytes
            .map_or("–".into(), |p| format!("{:.2} GB", p as f64 / 1e9));
        let cut = sc
            .prepare_cut_peak_rss_bytes
            .map_or("–".into(), |p| format!("{:.2} GB", p as f64 / 1e9));
        let _ = writeln!(
            s,
            "| {} GB | {:.2} GB | {} | {} | {prep} | {cut} | {load} | {rate} |",
            sc.target_gb,
            sc.bytes as f64 / 1e9,
            sc.triangles,
            sc.treelets
        );
    }
    if r.runs.is_empty() {
        return s;
    }
    let _ = writeln!(
        s,
        "\n| scene | mode | workers | load s | profile s | trace s | per-worker load s | per-worker GB | per-worker GB/s | B/ray transfer | Mrays/CPU-s (bag work) | efficiency | efficiency, all CPU |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|"
    );
    for x in &r.runs {
        let _ = writeln!(
            s,
            "| {} GB | {} | {} | {:.1} | {:.1} | {:.1} | {:.2} | {:.2} | {:.2} | {:.1} | {:.3} | {} | {} |",
            x.scene_gb,
            x.mode,
            x.workers,
            x.load_seconds,
            x.profile_seconds,
            x.trace_seconds,
            x.worker_load_seconds_mean,
            x.worker_bytes_mean / 1e9,
            x.worker_bytes_mean / 1e9 / x.worker_load_seconds_mean.max(1e-9),
            x.bytes_per_ray_transfer,
            x.rays_per_cpu_second / 1e6,
            pct(x.efficiency),
            pct(x.efficiency_all_cpu)
        );
    }
    s
}
