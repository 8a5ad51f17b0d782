//! `rayfarm plan`: the profiling pass alone, and what it predicts against what a render
//! then measures.

mod common;

use common::{ok, rayfarm, tmpdir};
use serde_json::Value;
use std::path::Path;

/// The runtime's reserve in every worker's memory (`distributed::memory::RESERVE_BYTES`).
const RESERVE: f64 = (128u64 << 20) as f64;

fn terrain(dir: &Path) -> String {
    let out = rayfarm(
        &[
            "generate",
            "terrain",
            "--triangles",
            "300k",
            "--tile-triangles",
            "100k",
            "--instances",
            "200",
            "--unique",
            "20",
            "--rock-level",
            "3",
            "-o",
            "terrain",
        ],
        dir,
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    dir.join("terrain/scene.pbrt").display().to_string()
}

const JOB: [&str; 6] = [
    "--spp",
    "4",
    "--resolution",
    "160x90",
    "--treelet-bytes",
    "2MiB",
];

fn json(bytes: &[u8]) -> Value {
    serde_json::from_slice(bytes).unwrap_or_else(|e| {
        panic!("not JSON ({e}): {}", String::from_utf8_lossy(bytes));
    })
}

fn f(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} missing in {v}"))
}

#[test]
fn a_plan_predicts_the_render_it_profiles() {
    let dir = tmpdir("plan");
    let scene = terrain(&dir);
    let mut args = vec![
        "plan",
        scene.as_str(),
        "--workers",
        "2",
        "--embedded",
        "--json",
    ];
    args.extend(JOB);
    let plan = json(&ok(&args, &dir).stdout);
    assert_eq!(plan["paths"].as_u64(), Some(160 * 90 * 4));
    assert!(plan["profile"]["paths"].as_u64().unwrap() > 0);
    let asked = &plan["asked"];
    assert_eq!(asked["workers"].as_u64(), Some(2));
    let hosts = asked["allocation"]["workers"].as_array().unwrap();
    assert_eq!(hosts.len(), 2);
    let mem = asked["worker_memory_bytes"].as_array().unwrap();
    assert_eq!(mem.len(), 2);
    assert!(mem.iter().all(|b| b.as_f64().unwrap() > RESERVE));
    assert!(f(asked, "render_seconds") > 0.0);
    assert!(
        f(asked, "ray_transfers") > 0.0,
        "the terrain's treelets send rays"
    );
    assert!(f(asked, "wire_bytes") > f(asked, "ray_wire_bytes"));
    let best = &plan["fastest_at_same_cost"];
    assert!(f(best, "cpu_hours") <= f(asked, "cpu_hours") * (1.0 + 1e-9));
    assert!(f(best, "render_seconds") <= f(asked, "render_seconds"));

    // The render makes its own profile and records what it predicts for its allocation.
    // Its traffic varies from run to run (its profile's timings choose the allocation,
    // and bags go to the least busy host of their treelet): three renders, their medians.
    let runs: Vec<Value> = (0..3)
        .map(|i| {
            let stats_file = format!("stats{i}.json");
            let mut args = vec![
                "render",
                scene.as_str(),
                "--workers",
                "2",
                "--quiet",
                "--stats",
                &stats_file,
                "-o",
                "t.exr",
            ];
            args.extend(JOB);
            ok(&args, &dir);
            json(&std::fs::read(dir.join(&stats_file)).unwrap())
        })
        .collect();
    let median = |key: &str| {
        let mut v: Vec<f64> = runs.iter().map(|r| f(&r["render"], key)).collect();
        v.sort_by(f64::total_cmp);
        v[1]
    };
    let stats = &runs[0];
    let fc = &stats["forecast"];
    let run = &stats["render"];
    // Each worker holds no more than the memory predicted for it.
    for (w, m) in run["workers"]
        .as_array()
        .unwrap()
        .iter()
        .zip(fc["worker_memory_bytes"].as_array().unwrap())
    {
        assert!(
            f(w, "resident_bytes") + RESERVE <= m.as_f64().unwrap(),
            "{w} over {m}"
        );
    }
    // The plan's traffic, from a trial of its allocation at the profile's size, against
    // the renders' medians (single renders measured 7-11 % off, one 28 %: the
    // allocations come from different profiles).
    // The render's own forecast is the model's alone, without a trial. Wall time is not
    // compared here: docs/benchmarks.md, "Planning a render".
    assert_eq!(asked["traffic_from_trial"].as_bool(), Some(true));
    assert_eq!(fc["traffic_from_trial"].as_bool(), Some(false));
    for (p, m) in [
        ("ray_transfers", "ray_transfers"),
        ("wire_bytes", "bytes_compressed"),
    ] {
        let (pred, meas) = (f(asked, p), median(m));
        assert!(meas > 0.0);
        let all: Vec<f64> = runs.iter().map(|r| f(&r["render"], m)).collect();
        assert!(
            (pred / meas - 1.0).abs() <= 0.25,
            "predicted {pred} {p}, measured {meas} (the median of {all:?})"
        );
    }
}

#[test]
fn a_scene_in_one_treelet_is_planned_without_transfers() {
    let dir = tmpdir("plan-one");
    let out = rayfarm(
        &[
            "plan",
            &common::gallery(),
            "--workers",
            "3",
            "--treelet-bytes",
            "1GiB",
            "--spp",
            "2",
            "--resolution",
            "64x48",
        ],
        &dir,
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        text.contains("on a cluster, a core for every worker"),
        "{text}"
    );
    assert!(text.contains("asked: 3 workers"), "{text}");
    assert!(text.contains(" 0 ray transfers"), "{text}");
}

#[test]
fn bad_plans_are_refused_by_name() {
    let dir = tmpdir("plan-bad");
    let out = rayfarm(&["plan", &common::gallery(), "--workers", "0"], &dir);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--workers"));
    let out = rayfarm(&["plan", "nowhere.pbrt", "--workers", "2"], &dir);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("nowhere.pbrt"));
    // The image options are the render's, checked as the render checks them.
    let out = rayfarm(
        &["plan", &common::gallery(), "--workers", "2", "--spp", "0"],
        &dir,
    );
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--spp must be at least 1"));
}
