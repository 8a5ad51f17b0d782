//! `rayfarm-operator local` killed (SIGKILL) three times during one render and started
//! again with the same arguments each time: the job continues from the journal on its
//! shards, the image equals the single-process render, every sample is counted once
//! (the orchestrator fails a job whose film says otherwise), and nothing of a killed run
//! is left running when the job ends.

mod common;
use common::*;
use rayfarm_operator::platform::local::Saved;
use rayfarm_orchestrator::cluster::alive;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

const W: u32 = 480;
const H: u32 = 300;
const SPP: u32 = 128;

/// The operator binary: built next to the worker by `cargo test --workspace`.
fn operator_exe() -> PathBuf {
    let p = worker_exe().with_file_name("rayfarm-operator");
    assert!(
        p.exists(),
        "{} is missing: run the tests with `cargo test --workspace`",
        p.display()
    );
    p
}

fn start(job: &Path, state: &Path, logs: &Path, run: u32) -> Child {
    let log = std::fs::File::create(logs.join(format!("operator-{run}.log"))).unwrap();
    Command::new(operator_exe())
        .args(["local", "--job"])
        .arg(job)
        .arg("--log-dir")
        .arg(logs)
        .arg("--state-dir")
        .arg(state)
        .stdout(log.try_clone().unwrap())
        .stderr(log)
        .spawn()
        .unwrap()
}

fn saved(state: &Path) -> Option<Saved> {
    let b = std::fs::read(state.join("local-gallery.json")).ok()?;
    serde_json::from_slice(&b).ok()
}

/// Paths done in the status the running operator saved last.
fn done(s: &Saved) -> u64 {
    s.status
        .as_ref()
        .filter(|st| st.phase.as_deref() == Some("Rendering"))
        .and_then(|st| st.progress.as_ref())
        .map_or(0, |p| p.paths_done)
}

/// The paths a started-again orchestrator found done in the journal (its log).
fn resumed_at(log: &str) -> Option<u64> {
    let line = log
        .lines()
        .find(|l| l.contains("continuing the render phase from its journal"))?;
    let tail = line.split("bags in the system, ").nth(1)?;
    tail.split_whitespace().next()?.parse().ok()
}

#[test]
fn the_operator_killed_three_times_mid_render_continues_to_the_same_image() {
    let p = gallery_cut((W, H), SPP, true, 1 << 20);
    let out = tmpdir("restart-out");
    let logs = tmpdir("restart-logs");
    let state = tmpdir("restart-state");
    let job = logs.join("gallery.yaml");
    std::fs::write(
        &job,
        format!(
            "apiVersion: rayfarm.dev/v1alpha1\nkind: RenderJob\nmetadata:\n  name: gallery\nspec:\n  scene: {}\n  output: {}\n  resolution: {{width: {W}, height: {H}}}\n  samplesPerPixel: {SPP}\n  maxDepth: 5\n  workers: 3\n  rayQueue: {{workersPerShard: 2}}\n  profiling: {{width: 64, height: 40}}\n",
            p.dir.display(),
            out.display()
        ),
    )
    .unwrap();
    let total = (W * H * SPP) as u64;
    let mut pids = Vec::new();
    let mut killed_at = Vec::new();
    for run in 1..=3u32 {
        let mut child = start(&job, &state, &logs, run);
        let log = logs.join(format!("operator-{run}.log"));
        let t0 = Instant::now();
        // Killed once the render is a further eighth along, by this run's own count (the
        // state file holds the killed run's status until this one writes its own).
        let mut target = None;
        loop {
            if let Some(st) = child.try_wait().unwrap() {
                panic!("run {run} ended ({st}) before it was killed: the render is too short");
            }
            let text = std::fs::read_to_string(&log).unwrap_or_default();
            if target.is_none() {
                target = match run {
                    1 => text.contains("Rendering").then_some(total / 8),
                    _ => resumed_at(&text).map(|at| at + total / 8),
                };
            }
            if let (Some(t), Some(s)) = (target, saved(&state))
                && done(&s) >= t
            {
                pids.extend(s.workers.iter().copied());
                pids.extend(s.shards.iter().map(|x| x.0));
                killed_at.push(done(&s));
                break;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(300),
                "run {run} makes no progress"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        child.kill().unwrap(); // SIGKILL
        child.wait().unwrap();
    }
    let mut last = start(&job, &state, &logs, 4);
    let st = last.wait().unwrap();
    let log = |run: u32| std::fs::read_to_string(logs.join(format!("operator-{run}.log"))).unwrap();
    assert!(st.success(), "the last run failed:\n{}", log(4));
    // Each run started again continued from where the killed one had got (at least
    // the progress its status had shown, less the batches in flight).
    let resumed: Vec<u64> = (2..=4)
        .map(|r| {
            resumed_at(&log(r)).unwrap_or_else(|| panic!("run {r} did not resume:\n{}", log(r)))
        })
        .collect();
    for (i, (&at, &was)) in resumed.iter().zip(&killed_at).enumerate() {
        assert!(at > 0, "run {} started over", i + 2);
        assert!(
            at * 10 >= was * 7,
            "run {} resumed at {at} paths, the killed run had shown {was}",
            i + 2
        );
        eprintln!(
            "run {}: killed when its status showed {was} paths; run {} resumed from {at} journaled",
            i + 1,
            i + 2
        );
    }
    assert!(resumed.windows(2).all(|w| w[0] < w[1]), "{resumed:?}");
    // The image, every sample counted once (a film counting otherwise fails the job).
    assert_close(&read_rgb(&out.join("gallery.exr")), &p.single);
    // Nothing of a killed run runs: its workers were stopped, its shards adopted and
    // stopped with the job; the state file is gone.
    let s = saved(&state);
    assert!(s.is_none(), "the state file outlived the job: {s:?}");
    let left: Vec<u32> = pids.iter().copied().filter(|&pid| alive(pid)).collect();
    assert!(
        left.is_empty(),
        "processes of killed runs still run: {left:?}"
    );
    std::fs::remove_dir_all(&p.dir).ok();
    std::fs::remove_dir_all(&out).ok();
}
