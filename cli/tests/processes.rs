//! `rayfarm render --processes N`: worker processes and Redis shards as users run them.

mod common;

use common::{assert_same_image, gallery, rayfarm, tmpdir};

#[test]
fn processes_render_the_single_process_image_and_report_every_process_cpu() {
    let d = tmpdir("procs");
    let scene = gallery();
    let common = [
        "--spp",
        "2",
        "--resolution",
        "48x32",
        "--max-depth",
        "4",
        "--quiet",
    ];
    let mut single = vec!["render", &scene, "-o", "single.exr"];
    single.extend(common);
    let out = rayfarm(&single, &d);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut procs = vec![
        "render",
        &scene,
        "-o",
        "procs.exr",
        "--processes",
        "3",
        "--redis-shards",
        "2",
        "--treelet-bytes",
        "1MiB",
        "--stats",
        "s.json",
    ];
    procs.extend(common);
    let out = rayfarm(&procs, &d);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_same_image(&d.join("single.exr"), &d.join("procs.exr"));
    let s: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("s.json")).unwrap()).unwrap();
    assert_eq!(s["processes"], 3);
    assert_eq!(s["redis_shards"], 2);
    assert_eq!(s["paths"], 48 * 32 * 2);
    assert_eq!(s["cpu"]["workers"].as_array().unwrap().len(), 3);
    assert!(s["cpu"]["total"].as_f64().unwrap() > 0.0);
    assert!(s["redis_bytes"].as_u64().unwrap() > 0);
    assert!(s["treelets"].as_u64().unwrap() >= 8);
}

#[test]
fn bad_process_options_are_named() {
    let d = tmpdir("procs-bad");
    let scene = gallery();
    let out = rayfarm(&["render", &scene, "--processes", "0"], &d);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--processes"));
    let out = rayfarm(
        &[
            "render",
            &scene,
            "--processes",
            "2",
            "--redis",
            "redis://127.0.0.1:1/",
        ],
        &d,
    );
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("ray-queue shard redis://127.0.0.1:1/"),
        "{err}"
    );
}

/// `RUST_LOG` reaches every process of a `--processes` render: the orchestrator (in
/// this process) and the worker processes log through the one tracing subscriber, and
/// `RAYFARM_LOG_FORMAT=json` makes every line a JSON object.
#[test]
fn rust_log_shows_the_orchestrator_and_the_workers() {
    let d = tmpdir("procs-log");
    let scene = gallery();
    let args = [
        "render",
        &scene,
        "-o",
        "log.exr",
        "--processes",
        "2",
        "--spp",
        "1",
        "--resolution",
        "24x16",
        "--quiet",
    ];
    let env = [("RUST_LOG".to_string(), "debug".to_string())];
    let out = common::rayfarm_env(&args, &d, &env);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("rayfarm_orchestrator") && err.contains("register"),
        "no orchestrator debug lines:\n{err}"
    );
    assert!(
        err.contains("rayfarm_worker") && err.contains("batch acknowledged"),
        "no worker debug lines:\n{err}"
    );

    let env = [
        ("RUST_LOG".to_string(), "info".to_string()),
        ("RAYFARM_LOG_FORMAT".to_string(), "json".to_string()),
    ];
    let out = common::rayfarm_env(&args, &d, &env);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    // Log lines are JSON objects (the CLI's own warnings, if any, stay plain text).
    assert!(!err.contains(" INFO "), "a text-format log line:\n{err}");
    let logs: Vec<&str> = err.lines().filter(|l| l.starts_with('{')).collect();
    assert!(!logs.is_empty(), "no JSON log lines at info:\n{err}");
    for l in logs {
        let v: serde_json::Value =
            serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON ({e}): {l}"));
        assert!(v.get("level").is_some() && v.get("fields").is_some(), "{l}");
    }
}
