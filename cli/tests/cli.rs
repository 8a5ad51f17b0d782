//! The `rayfarm` binary as users run it: outputs, statistics, determinism and the
//! handling of bad input.

mod common;

use common::{rayfarm, tmpdir};
use std::path::PathBuf;

fn example() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../examples/cornell-glass/scene.pbrt")
}

#[test]
fn renders_exr_png_and_stats() {
    let d = tmpdir("stats");
    let scene = example();
    let out = rayfarm(
        &[
            "render",
            scene.to_str().unwrap(),
            "-o",
            "out/img.exr",
            "--spp",
            "4",
            "--resolution",
            "64x48",
            "--stats",
            "s.json",
            "--quiet",
        ],
        &d,
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let exr = std::fs::read(d.join("out/img.exr")).unwrap();
    assert_eq!(&exr[..4], &[0x76, 0x2f, 0x31, 0x01], "OpenEXR magic");
    let png = std::fs::read(d.join("out/img.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    let stats: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("s.json")).unwrap()).unwrap();
    assert_eq!(stats["width"], 64);
    assert_eq!(stats["height"], 48);
    assert_eq!(stats["spp"], 4);
    assert_eq!(stats["samples"], 64 * 48 * 4);
    assert_eq!(stats["paths"], 64 * 48 * 4);
    let rays = stats["rays_traced"].as_u64().unwrap();
    assert!(
        rays >= 64 * 48 * 4,
        "every path traces at least its camera ray: {rays}"
    );
    assert_eq!(
        rays,
        stats["closest_hit_rays"].as_u64().unwrap() + stats["shadow_rays"].as_u64().unwrap()
    );
    assert!(stats["wall_seconds"].as_f64().unwrap() > 0.0);
    assert!(stats["cpu_seconds"].as_f64().unwrap() > 0.0);
}

/// The image does not depend on the number of threads: the EXR files are identical.
#[test]
fn one_and_two_threads_give_identical_exr() {
    let d = tmpdir("threads");
    let scene = example();
    for t in ["1", "2"] {
        let out = rayfarm(
            &[
                "render",
                scene.to_str().unwrap(),
                "-o",
                &format!("t{t}.exr"),
                "--spp",
                "8",
                "--resolution",
                "96x96",
                "--threads",
                t,
                "--quiet",
            ],
            &d,
        );
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let a = std::fs::read(d.join("t1.exr")).unwrap();
    let b = std::fs::read(d.join("t2.exr")).unwrap();
    assert!(a.len() > 1000);
    assert!(a == b, "1-thread and 2-thread renders differ");
}

/// Run a render that must fail; return its stderr, checked to be one `error:` line with
/// no panic and a non-zero exit.
fn failing(scene_text: &str, files: &[(&str, &[u8])]) -> String {
    let d = tmpdir(&format!("bad{}", scene_text.len()));
    std::fs::write(d.join("scene.pbrt"), scene_text).unwrap();
    for (name, bytes) in files {
        std::fs::write(d.join(name), bytes).unwrap();
    }
    let out = rayfarm(&["render", "scene.pbrt", "--quiet"], &d);
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(out.status.code(), Some(1), "expected exit 1: {err}");
    assert!(!err.contains("panicked"), "{err}");
    let errors: Vec<&str> = err.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(errors.len(), 1, "one error line expected: {err}");
    errors[0].to_string()
}

const HEAD: &str = "LookAt 0 0 -5 0 0 0 0 1 0\nCamera \"perspective\"\nFilm \"rgb\" \"integer xresolution\" 8 \"integer yresolution\" 8\nWorldBegin\nLightSource \"infinite\"\n";

#[test]
fn malformed_scene_names_file_line_column() {
    let e = failing(
        &format!("{HEAD}Shape \"sphere\" \"float radius\" [ 1\n"),
        &[],
    );
    assert!(e.contains("scene.pbrt:6:16: unterminated '['"), "{e}");
    let e = failing(
        &format!("{HEAD}Shape \"sphere\" \"float radius\" \"one\"\n"),
        &[],
    );
    assert!(e.contains("scene.pbrt:6:16"), "{e}");
    let e = failing(&format!("{HEAD}Translate 1 2\n"), &[]);
    assert!(
        e.contains("scene.pbrt:6:1: Translate needs 3 numbers"),
        "{e}"
    );
}

#[test]
fn missing_ply_names_the_file_and_directive() {
    let e = failing(
        &format!("{HEAD}Shape \"plymesh\" \"string filename\" \"nothere.ply\"\n"),
        &[],
    );
    assert!(
        e.contains("scene.pbrt:6:17") && e.contains("nothere.ply"),
        "{e}"
    );
    assert_eq!(e.matches("No such file").count(), 1, "cause repeated: {e}");
}

#[test]
fn truncated_ply_is_an_error() {
    let mut ply = b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n".to_vec();
    for v in [0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0] {
        ply.extend_from_slice(&v.to_le_bytes());
    }
    let e = failing(
        &format!("{HEAD}Shape \"plymesh\" \"string filename\" \"cut.ply\"\n"),
        &[("cut.ply", &ply)],
    );
    assert!(
        e.contains("scene.pbrt:6:17")
            && e.contains("cut.ply")
            && e.contains("truncated: vertex 2 of 3"),
        "{e}"
    );
    assert_eq!(e.matches("truncated").count(), 1, "cause repeated: {e}");
}

#[test]
fn unknown_material_names_its_location() {
    let e = failing(
        &format!("{HEAD}Material \"velvetine\"\nShape \"sphere\"\n"),
        &[],
    );
    assert!(
        e.contains("scene.pbrt:6:1: unknown material type \"velvetine\""),
        "{e}"
    );
    let e = failing(
        &format!("{HEAD}NamedMaterial \"nope\"\nShape \"sphere\"\n"),
        &[],
    );
    assert!(
        e.contains("scene.pbrt:6:15: unknown named material \"nope\""),
        "{e}"
    );
}

#[test]
fn unsupported_features_warn_once_with_location() {
    let d = tmpdir("warn");
    let text = format!(
        "{HEAD}Shape \"sphere\" \"float bogus\" 1\nShape \"sphere\" \"float bogus\" 2\nShape \"curve\"\n"
    );
    std::fs::write(d.join("scene.pbrt"), text).unwrap();
    let out = rayfarm(&["render", "scene.pbrt", "--quiet", "--spp", "1"], &d);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let bogus: Vec<&str> = err.lines().filter(|l| l.contains("bogus")).collect();
    assert_eq!(bogus.len(), 1, "{err}");
    assert!(
        bogus[0].contains("scene.pbrt:6:16") && bogus[0].contains("and 1 more"),
        "{err}"
    );
    assert!(
        err.lines()
            .any(|l| l.contains("scene.pbrt:8:1") && l.contains("\"curve\" is not supported")),
        "{err}"
    );
}

#[test]
fn missing_scene_file_is_one_line() {
    let d = tmpdir("missing");
    let out = rayfarm(&["render", "no-such.pbrt"], &d);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1));
    assert!(
        err.starts_with("error: ") && err.contains("no-such.pbrt") && err.lines().count() == 1,
        "{err}"
    );
}
