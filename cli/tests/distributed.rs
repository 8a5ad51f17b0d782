//! `rayfarm render --workers N`: the embedded distributed renderer as users run it.

mod common;

use common::{assert_same_image, gallery, rayfarm, tmpdir};

#[test]
fn workers_render_the_single_process_image_and_report_transfers() {
    let d = tmpdir("same");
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
    let mut dist = vec![
        "render",
        &scene,
        "-o",
        "dist.exr",
        "--workers",
        "8",
        "--treelet-bytes",
        "1MiB",
        "--bag-bytes",
        "64KiB",
        "--stats",
        "s.json",
    ];
    dist.extend(common);
    let out = rayfarm(&dist, &d);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_same_image(&d.join("single.exr"), &d.join("dist.exr"));
    let s: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("s.json")).unwrap()).unwrap();
    assert_eq!(s["workers"], 8);
    assert!(s["treelets"].as_u64().unwrap() >= 8, "{}", s["treelets"]);
    assert!(s["ray_transfers"].as_u64().unwrap() > 0);
    assert!(s["bags"].as_u64().unwrap() > 0);
    let (raw, packed) = (
        s["bytes_uncompressed"].as_u64().unwrap(),
        s["bytes_compressed"].as_u64().unwrap(),
    );
    assert!(raw > 0 && packed > 0, "{raw} {packed}");
    assert_eq!(s["paths"], 48 * 32 * 2);
    let alloc = &s["allocation"]["per_service"];
    assert!(alloc.as_array().unwrap().len() >= 9, "{alloc}");
    assert_eq!(s["allocation"]["workers"].as_array().unwrap().len(), 8);
    assert_eq!(s["render"]["workers"].as_array().unwrap().len(), 8);
}

fn fails(args: &[&str]) -> String {
    let d = tmpdir("bad");
    let out = rayfarm(args, &d);
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!out.status.success(), "must fail: {args:?}");
    assert!(err.starts_with("error: "), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    err
}

#[test]
fn bad_distributed_options_are_named() {
    let scene = gallery();
    assert!(fails(&["render", &scene, "--workers", "0"]).contains("--workers"));
    assert!(
        fails(&["render", &scene, "--workers", "2", "--bag-bytes", "lots"]).contains("--bag-bytes")
    );
    assert!(fails(&["render", &scene, "--workers", "2", "--codec", "gzip"]).contains("--codec"));
    assert!(
        fails(&[
            "render",
            &scene,
            "--workers",
            "2",
            "--treelet-bytes",
            "1KiB"
        ])
        .contains("too small")
    );
    assert!(fails(&["render", &scene, "--no-profile"]).contains("--workers"));
}
