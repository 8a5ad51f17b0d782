//! `rayfarm prepare`, `inspect` and rendering prepared scenes, from a local directory and
//! from a real S3-compatible server on 127.0.0.1.

#[cfg(feature = "s3")]
use rayfarm_store::testserver::TestS3;
mod common;

use common::{gallery, rayfarm_env as rayfarm, tmpdir};
use std::path::Path;
use std::process::Output;

fn ok(o: &Output) -> String {
    let err = String::from_utf8_lossy(&o.stderr).to_string();
    assert!(o.status.success(), "failed: {err}");
    String::from_utf8_lossy(&o.stdout).to_string()
}

const RENDER: &[&str] = &[
    "--spp",
    "2",
    "--resolution",
    "96x64",
    "--threads",
    "2",
    "--quiet",
];

fn render(scene: &str, out: &str, cwd: &Path, env: &[(String, String)]) -> Vec<u8> {
    let mut args = vec!["render", scene, "-o", out];
    args.extend_from_slice(RENDER);
    ok(&rayfarm(&args, cwd, env));
    std::fs::read(cwd.join(out)).unwrap()
}

/// The project's own scene cut at 1 MiB: at least 8 treelets, none above 1 MiB, and the
/// prepared scene renders bit-identically to the scene file.
#[test]
fn prepare_local_and_render_identically() {
    let d = tmpdir("local");
    let out = ok(&rayfarm(
        &[
            "prepare",
            &gallery(),
            "--out",
            "p",
            "--treelet-bytes",
            "1MiB",
        ],
        &d,
        &[],
    ));
    assert!(out.contains("expected treelet crossings per ray"), "{out}");
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("p/manifest.json")).unwrap()).unwrap();
    let treelets = m["treelets"].as_array().unwrap();
    assert!(treelets.len() >= 8, "{} treelets", treelets.len());
    for t in treelets {
        let bytes = t["bytes"].as_u64().unwrap();
        assert!(bytes <= 1 << 20, "treelet of {bytes} bytes");
        let file = std::fs::metadata(d.join("p").join(t["blob"].as_str().unwrap())).unwrap();
        assert_eq!(file.len(), bytes);
    }
    // The big instanced object has treelets of its own, the small one is copied.
    let blases = m["blases"].as_array().unwrap();
    let copied: Vec<&str> = blases
        .iter()
        .filter(|b| b["copied"] == true)
        .map(|b| b["name"].as_str().unwrap())
        .collect();
    assert_eq!(copied, vec!["marble"]);
    let inspect = ok(&rayfarm(&["inspect", "p"], &d, &[]));
    assert!(
        inspect.contains("marble") && inspect.lines().count() > treelets.len(),
        "{inspect}"
    );
    let direct = render(&gallery(), "direct.exr", &d, &[]);
    let prepared = render("p/manifest.json", "prepared.exr", &d, &[]);
    assert!(
        direct == prepared,
        "prepared render differs from the scene file's"
    );
}

/// A flipped byte, a truncated blob and a missing blob each stop the render with an
/// error naming the blob, and no image is written.
#[test]
fn corrupt_blobs_are_named() {
    let d = tmpdir("corrupt");
    ok(&rayfarm(
        &[
            "prepare",
            &gallery(),
            "--out",
            "p",
            "--treelet-bytes",
            "1MiB",
            "--quiet",
        ],
        &d,
        &[],
    ));
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("p/manifest.json")).unwrap()).unwrap();
    let blob = m["treelets"][2]["blob"].as_str().unwrap().to_string();
    let path = d.join("p").join(&blob);
    let good = std::fs::read(&path).unwrap();
    let check = |what: &str| {
        let o = rayfarm(
            &["render", "p/manifest.json", "-o", "x.exr", "--quiet"],
            &d,
            &[],
        );
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{what}: {err}");
        assert!(
            err.contains(&blob) && !err.contains("panicked"),
            "{what}: {err}"
        );
        assert!(!d.join("x.exr").exists(), "{what}: an image was written");
        err.to_string()
    };
    let mut bad = good.clone();
    bad[good.len() / 3] ^= 0x10;
    std::fs::write(&path, &bad).unwrap();
    assert!(check("flipped byte").contains("checksum"));
    std::fs::write(&path, &good[..good.len() - 100]).unwrap();
    assert!(check("truncated").contains("truncated"));
    std::fs::remove_file(&path).unwrap();
    assert!(check("missing").contains("not found"));
}

/// Prepare into and render from a real S3 server (s3s-fs on 127.0.0.1, SigV4 checked).
#[cfg(feature = "s3")]
#[test]
fn prepare_to_s3_and_render_from_it() {
    let d = tmpdir("s3");
    std::fs::create_dir_all(d.join("s3root")).unwrap();
    let s3 = TestS3::start(&d.join("s3root"));
    let env = s3.env();
    let url = format!("s3://{}/scenes/gallery", s3.bucket);
    ok(&rayfarm(
        &[
            "prepare",
            &gallery(),
            "--out",
            &url,
            "--treelet-bytes",
            "1MiB",
            "--quiet",
        ],
        &d,
        &env,
    ));
    let inspect = ok(&rayfarm(&["inspect", &url], &d, &env));
    assert!(inspect.contains("marble"), "{inspect}");
    let direct = render(&gallery(), "direct.exr", &d, &[]);
    let from_s3 = render(&format!("{url}/manifest.json"), "s3.exr", &d, &env);
    assert!(direct == from_s3, "render from S3 differs");
    // Wrong credentials: a clear error, not a hang or a panic.
    let mut bad = env.clone();
    for (k, v) in bad.iter_mut() {
        if k == "AWS_SECRET_ACCESS_KEY" {
            *v = "wrong-secret".into();
        }
    }
    let o = rayfarm(
        &["render", &format!("{url}/manifest.json"), "--quiet"],
        &d,
        &bad,
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("manifest.json") && !err.contains("panicked"),
        "{err}"
    );
}

/// Copy the directory `from` into `to`, recursively.
#[cfg(feature = "s3")]
fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let dst = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &dst);
        } else {
            std::fs::copy(e.path(), dst).unwrap();
        }
    }
}

#[cfg(feature = "s3")]
#[test]
fn prepare_a_scene_file_in_s3_with_its_plys_beside_it() {
    let d = tmpdir("s3-source");
    std::fs::create_dir_all(d.join("s3root")).unwrap();
    let s3 = TestS3::start(&d.join("s3root"));
    let env = s3.env();
    let gen_args = [
        "generate",
        "terrain",
        "-o",
        "src",
        "--triangles",
        "40k",
        "--tile-triangles",
        "10k",
        "--unique",
        "3",
        "--instances",
        "6",
    ];
    ok(&rayfarm(&gen_args, &d, &[]));
    // The S3 server keeps objects as files under <root>/<bucket>/: upload by copying.
    copy_dir(
        &d.join("src"),
        &d.join("s3root").join(&s3.bucket).join("in/t"),
    );
    let budget = ["--treelet-bytes", "256KiB", "--quiet"];
    let mut local = vec!["prepare", "src/scene.pbrt", "--out", "local"];
    local.extend(budget);
    ok(&rayfarm(&local, &d, &[]));
    let scene_url = format!("s3://{}/in/t/scene.pbrt", s3.bucket);
    let out_url = format!("s3://{}/out/t", s3.bucket);
    let mut remote = vec!["prepare", scene_url.as_str(), "--out", out_url.as_str()];
    remote.extend(budget);
    ok(&rayfarm(&remote, &d, &env));
    let manifest = |p: &Path| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(p.join("manifest.json")).unwrap()).unwrap()
    };
    let a = manifest(&d.join("local"));
    let b = manifest(&d.join("s3root").join(&s3.bucket).join("out/t"));
    assert_eq!(
        b["source"],
        scene_url.as_str(),
        "the manifest names the S3 scene"
    );
    assert!(a["treelets"].as_array().unwrap().len() >= 2);
    assert_eq!(
        a["treelets"], b["treelets"],
        "the same blobs, fetched or local"
    );
    assert_eq!(a["blases"], b["blases"]);
    // A scene file that is not there is named.
    let missing = format!("s3://{}/in/t/nope.pbrt", s3.bucket);
    let o = rayfarm(&["prepare", &missing, "--out", "x"], &d, &env);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("nope.pbrt"), "{err}");
}
