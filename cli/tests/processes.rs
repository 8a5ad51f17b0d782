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
