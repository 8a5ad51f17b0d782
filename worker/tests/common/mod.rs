//! Helpers of the process tests: a prepared scene on disk, the single-process reference,
//! a local cluster of real worker processes and Redis servers.

#![allow(dead_code)]

use rayfarm_orchestrator::cluster::{Cluster, LocalOptions};
use rayfarm_render::builder::{Overrides, load_scene};
use rayfarm_render::diag::Diagnostics;
use rayfarm_render::prepared::{MANIFEST, manifest_hash};
use rayfarm_render::prepared::{Manifest, PrepareOptions, prepare};
use rayfarm_render::render::{Image, Progress, render};
use rayfarm_store::{BlobStore, LocalStore};
use std::path::PathBuf;
use std::time::Duration;

/// A fresh directory under the system temp dir.
pub fn tmpdir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!(
        "rayfarm-{tag}-{}-{:x}",
        std::process::id(),
        rand_u64()
    ));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn rand_u64() -> u64 {
    use std::hash::{BuildHasher, RandomState};
    RandomState::new().hash_one(std::time::SystemTime::now())
}

/// A scene prepared into a directory store, with its single-process render.
pub struct Prepared {
    pub dir: PathBuf,
    pub manifest: Manifest,
    pub hash: String,
    pub single: Image,
}

/// Prepare the subdiv gallery at `res`, `spp`, cut at 1 MiB (12 treelets).
pub fn gallery(res: (u32, u32), spp: u32) -> Prepared {
    gallery_with(res, spp, true)
}

/// As [`gallery`]; the single-process reference only if `reference`.
pub fn gallery_with(res: (u32, u32), spp: u32, reference: bool) -> Prepared {
    gallery_cut(res, spp, reference, 1 << 20)
}

/// As [`gallery_with`], cut into treelets of at most `bytes`.
pub fn gallery_cut(res: (u32, u32), spp: u32, reference: bool, bytes: u64) -> Prepared {
    let path =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../examples/subdiv-gallery/scene.pbrt");
    let ov = Overrides {
        spp: Some(spp),
        resolution: Some(glam::UVec2::new(res.0, res.1)),
        max_depth: Some(5),
        seed: None,
    };
    let mut diag = Diagnostics::default();
    let (scene, _) = load_scene(&path, &ov, &mut diag).unwrap_or_else(|e| panic!("{e}"));
    let single = if reference {
        render(&scene, 2, &Progress::default()).expect("render").0
    } else {
        Image {
            width: 0,
            height: 0,
            rgb: Vec::new(),
        }
    };
    let dir = tmpdir("scene");
    let store = LocalStore::new(&dir);
    let manifest = prepare(
        &scene,
        "gallery",
        &PrepareOptions {
            treelet_bytes: bytes,
        },
        &mut |name, data| store.put(name, data).map_err(Into::into),
    )
    .unwrap();
    if bytes <= 1 << 20 {
        assert!(
            manifest.treelets.len() >= 8,
            "{} treelets",
            manifest.treelets.len()
        );
    }
    let json = serde_json::to_vec_pretty(&manifest).unwrap();
    store.put(MANIFEST, &json).unwrap();
    Prepared {
        dir,
        manifest,
        hash: manifest_hash(&json),
        single,
    }
}

/// The worker binary of this crate.
pub fn worker_exe() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_rayfarm-worker"))
}

/// Options for `n` processes and `k` shards, worker logs in a temp dir.
pub fn options(n: u32, k: u32) -> LocalOptions {
    LocalOptions {
        processes: n,
        redis_shards: k,
        worker_command: vec![worker_exe().into()],
        bag_bytes: 64 << 10,
        profile: Some(rayfarm_render::distributed::job::ProfilePass::new(32, 5)),
        heartbeat: Duration::from_millis(200),
        dead_after: Duration::from_secs(3),
        stall_after: Duration::from_secs(60),
        log_dir: Some(tmpdir("logs")),
        ..Default::default()
    }
}

/// Start a cluster on `p`.
pub fn cluster(p: &Prepared, opts: LocalOptions) -> Cluster {
    Cluster::start(p.dir.to_str().unwrap(), p.manifest.clone(), &p.hash, opts)
        .unwrap_or_else(|e| panic!("{e}"))
}

/// The RGB of an EXR the operator wrote.
pub fn read_rgb(path: &std::path::Path) -> Image {
    let img =
        rayfarm_render::imageio::read_image(path, rayfarm_render::imageio::ColorEncoding::Linear)
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let rgb: Vec<f32> = img
        .pixels
        .chunks(img.channels as usize)
        .flat_map(|c| c[..3].to_vec())
        .collect();
    Image {
        width: img.width,
        height: img.height,
        rgb,
    }
}

/// Per-pixel equality within the distributed bound.
pub fn assert_close(a: &Image, b: &Image) {
    assert_eq!((a.width, a.height), (b.width, b.height));
    let mut worst = 0f64;
    for (i, (x, y)) in a.rgb.iter().zip(&b.rgb).enumerate() {
        let (x, y) = (*x as f64, *y as f64);
        let d = (x - y).abs();
        let tol = 1e-5 * x.abs().max(y.abs()) + 1e-6;
        assert!(d <= tol, "pixel {} channel {}: {x} vs {y}", i / 3, i % 3);
        worst = worst.max(d / x.abs().max(y.abs()).max(1e-6));
    }
    eprintln!("largest relative pixel difference: {worst:.3e}");
}

/// Every pixel counted exactly `spp` samples.
pub fn assert_counts(counts: &[u32], spp: u32) {
    for (i, &c) in counts.iter().enumerate() {
        assert_eq!(c, spp, "pixel {i} counted {c} samples, expected {spp}");
    }
}

/// Wait for the job to end; if it failed, print the workers' logs and panic with why.
pub fn finish(c: Cluster, opts: &LocalOptions) -> rayfarm_orchestrator::cluster::LocalOutput {
    c.wait(|_| {}).unwrap_or_else(|e| {
        dump_logs(opts);
        panic!("{e}")
    })
}

/// Print the worker logs (for failures).
pub fn dump_logs(opts: &LocalOptions) {
    if let Some(d) = &opts.log_dir
        && let Ok(rd) = std::fs::read_dir(d)
    {
        for e in rd.flatten() {
            eprintln!("--- {}", e.path().display());
            eprintln!("{}", std::fs::read_to_string(e.path()).unwrap_or_default());
        }
    }
}
