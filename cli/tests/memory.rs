//! `--worker-memory` as users pass it: the embedded renderer packs treelets within the
//! budget and renders the single-process image; workers whose budgets add up to less
//! than the scene page their treelets and still render it; budgets that cannot work
//! are refused with the reason; the single-process renderer rejects the flag.

mod common;

use common::{assert_same_image, gallery, json, ok, rayfarm, tmpdir};
use std::path::PathBuf;

/// The render settings of these tests (small and quick).
const BASE: [&str; 7] = [
    "--spp",
    "2",
    "--resolution",
    "40x24",
    "--max-depth",
    "4",
    "--quiet",
];

/// The single-process render of `scene` into `d/single.exr`, the reference.
fn render_single(scene: &str, d: &std::path::Path) {
    let mut single = vec!["render", scene, "-o", "single.exr"];
    single.extend(BASE);
    ok(&single, d);
}

#[test]
fn embedded_workers_stay_within_their_memory_and_render_the_same_image() {
    let d = tmpdir("memory");
    let scene = gallery();
    let base = BASE;
    render_single(&scene, &d);
    // 132 MiB: the 128 MiB reserve leaves 4 MiB of scene data per worker (the scene is
    // about 11 MB), so its 512 KiB treelets are spread over the workers.
    let mut dist = vec![
        "render",
        scene.as_str(),
        "-o",
        "dist.exr",
        "--workers",
        "6",
        "--treelet-bytes",
        "512KiB",
        "--worker-memory",
        "132MiB",
        "--stats",
        "s.json",
    ];
    dist.extend(base);
    ok(&dist, &d);
    assert_same_image(&d.join("single.exr"), &d.join("dist.exr"));
    let s = json(&d.join("s.json"));
    assert_eq!(s["worker_memory"], 132 << 20);
    let workers = s["render"]["workers"].as_array().unwrap();
    assert!(!workers.is_empty());
    for w in workers {
        let r = w["resident_bytes"].as_u64().unwrap();
        assert!(r <= 4 << 20, "worker {} holds {r} bytes", w["id"]);
    }
    assert!(s["process_peak_rss_bytes"].as_u64().unwrap() > 0);

    // Too small for one treelet: named, before anything renders.
    let mut tiny = vec![
        "render",
        scene.as_str(),
        "-o",
        "x.exr",
        "--workers",
        "6",
        "--treelet-bytes",
        "16MiB",
        "--worker-memory",
        "132MiB",
    ];
    tiny.extend(base);
    let out = rayfarm(&tiny, &d);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("smaller treelets"), "{err}");
    // The single-process renderer has no workers to budget.
    let out = rayfarm(&["render", scene.as_str(), "--worker-memory", "1GiB"], &d);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--worker-memory"));
}

#[test]
fn workers_too_small_for_the_scene_page_their_treelets_and_render_the_same_image() {
    let d = tmpdir("paging");
    let scene = gallery();
    let base = BASE;
    render_single(&scene, &d);
    // Two workers of 132 MiB leave 2 × 4 MiB of scene data for a scene of about 11 MB.
    let args = [
        "render",
        scene.as_str(),
        "-o",
        "paged.exr",
        "--workers",
        "2",
        "--treelet-bytes",
        "512KiB",
        "--worker-memory",
        "132MiB",
        "--stats",
        "s.json",
    ];
    let mut paged = args.to_vec();
    paged.extend(base);
    ok(&paged, &d);
    assert_same_image(&d.join("single.exr"), &d.join("paged.exr"));
    let s = json(&d.join("s.json"));
    let workers = s["render"]["workers"].as_array().unwrap();
    assert_eq!(workers.len(), 2);
    let mut paged_in = 0;
    for w in workers {
        let r = w["resident_bytes"].as_u64().unwrap();
        assert!(r <= 4 << 20, "worker {} held {r} bytes", w["id"]);
        paged_in += w["stats"]["treelets_paged_in"].as_u64().unwrap();
    }
    assert!(paged_in > 0, "no treelet was paged: {workers:?}");
    // Without --quiet the render says it paged.
    let mut loud: Vec<&str> = args.to_vec();
    loud.extend(&base[..base.len() - 1]);
    let out = rayfarm(&loud, &d);
    assert!(out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("treelets loaded as rays needed them"), "{err}");
}

#[test]
fn a_film_that_cannot_fit_in_memory_is_refused_before_it_is_allocated() {
    let d = tmpdir("too-big");
    let scene = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../examples/cornell-glass/scene.pbrt")
        .display()
        .to_string();
    // 60000x60000 is 3.6 Gpixel: ~134 GiB in one process, more than this machine has.
    for mode in [&[][..], &["--workers", "2"], &["--processes", "2"]] {
        let mut args = vec![
            "render",
            scene.as_str(),
            "-o",
            "big.exr",
            "--resolution",
            "60000x60000",
            "--quiet",
        ];
        args.extend_from_slice(mode);
        let out = rayfarm(&args, &d);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{mode:?}: {err}");
        assert!(
            err.contains("a 60000x60000 film needs about")
                && err.contains("the memory available on this machine is")
                && err.contains("lower --resolution"),
            "{mode:?}: {err}"
        );
        assert!(!err.contains("panicked"), "{err}");
        assert!(!d.join("big.exr").exists());
    }
}
