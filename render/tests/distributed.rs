//! Distributed rendering with the embedded runtime: the image equals the single-process
//! render, every sample counts once, workers hold only their treelets, profiling favours
//! the busy services, corrupt bags are rejected and named.

mod common;

use common::{prepare_mem, render_scene, scene_from_file, scenes_root};
use rayfarm_render::builder::Overrides;
use rayfarm_render::distributed::DistError;
use rayfarm_render::distributed::embedded::{DistOptions, DistOutput, render_embedded};
use rayfarm_render::distributed::queue::{MemQueue, RayQueue};
use rayfarm_render::distributed::service::Service;
use rayfarm_render::prepared::blob::BlobBytes;
use rayfarm_render::prepared::{AlignedBuf, Manifest};
use rayfarm_render::render::Image;
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};

fn dist(
    m: &Manifest,
    blobs: &HashMap<String, Vec<u8>>,
    opts: &DistOptions,
    q: &dyn RayQueue,
) -> Result<DistOutput, DistError> {
    render_embedded(
        m,
        &|name| {
            blobs
                .get(name)
                .map(|b| BlobBytes::Owned(Box::new(AlignedBuf::from_slice(b))))
                .ok_or_else(|| "not found".into())
        },
        opts,
        q,
    )
}

fn opts(workers: u32) -> DistOptions {
    DistOptions {
        workers,
        profile_width: 120,
        bag_bytes: 64 * 1024,
        ..Default::default()
    }
}

/// Pixels equal up to float summation order: relative difference below 1e-5 (with an
/// absolute floor of 1e-6 for near-black pixels).
fn assert_close(a: &Image, b: &Image) {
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

fn gallery() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../examples/subdiv-gallery/scene.pbrt")
}

fn check_run(out: &DistOutput, m: &Manifest) {
    let spp = m.settings.spp;
    // Every sample is counted exactly once, whatever its number of contributions.
    assert!(
        out.sample_counts.iter().all(|&c| c == spp),
        "per-pixel sample counts differ from spp"
    );
    let pixels = m.film.bounds.area();
    assert_eq!(out.run.paths, pixels * spp as u64);
    assert_eq!(out.run.film_samples, pixels * spp as u64);
    // A worker holds exactly the treelets of the services it hosts.
    for w in &out.run.workers {
        let want: Vec<u32> = w
            .services
            .iter()
            .filter_map(|s| {
                s.strip_prefix("trace[")
                    .and_then(|r| r.strip_suffix(']'))
                    .and_then(|t| t.parse().ok())
            })
            .collect();
        assert_eq!(w.treelets, want, "worker {} hosting {:?}", w.id, w.services);
        // What the worker holds once loaded is within what the allocation packed it by
        // (else a set judged to fit a budget would be refused once loaded).
        let hosted: Vec<Service> = w
            .services
            .iter()
            .filter_map(|s| Service::parse(s))
            .collect();
        let counted = rayfarm_render::distributed::memory::services_bytes(m, &hosted);
        assert!(
            w.resident_bytes <= counted,
            "worker {} holds {} bytes, more than the {counted} its allocation counted for {:?}",
            w.id,
            w.resident_bytes,
            w.services
        );
        let total: u64 = m.treelets.iter().map(|t| t.bytes).sum();
        if m.treelets.len() > 2 && want.len() == 1 {
            assert!(
                w.resident_bytes < total,
                "worker {} holds {} of {total} bytes",
                w.id,
                w.resident_bytes
            );
        }
    }
}

#[test]
fn distributed_equals_single_process_on_the_gallery() {
    let ov = Overrides {
        spp: Some(4),
        resolution: Some(glam::UVec2::new(64, 40)),
        max_depth: Some(5),
        seed: None,
    };
    let scene = scene_from_file(&gallery(), &ov);
    let (single, _) = render_scene(&scene, 2);
    let (m, blobs) = prepare_mem(&scene, 1 << 20);
    assert!(m.treelets.len() >= 8, "{} treelets", m.treelets.len());
    let out = dist(&m, &blobs, &opts(8), &MemQueue::default()).unwrap_or_else(|e| panic!("{e}"));
    assert_close(&out.image, &single);
    check_run(&out, &m);
    assert_eq!(out.run.workers.len(), 8);
    assert!(out.run.ray_transfers > 0, "no ray crossed a treelet");
    // No reload at the profiling→render switch: every treelet a render worker hosts was
    // held by a profiling worker (each service had one), and each render worker took it
    // from there, replicas included (they share one copy in this process).
    for w in &out.run.workers {
        assert_eq!(
            w.kept_treelets as usize,
            w.treelets.len(),
            "worker {} loaded treelets again: {:?}",
            w.id,
            out.run.workers
        );
    }
    // Profiling measured the rays each treelet sent to the others (what keeps treelets
    // that trade rays on one worker), and only between treelets.
    let (_, loads) = out.profile.as_ref().expect("profiled");
    let sent: u64 = loads
        .iter()
        .flat_map(|l| l.rays_to.iter().map(|(_, n)| *n))
        .sum();
    let transfers: u64 = out.profile.as_ref().map_or(0, |(run, _)| run.ray_transfers);
    assert!(sent > 0, "no traffic measured");
    assert!(
        sent <= transfers,
        "{sent} rays to treelets of {transfers} transfers"
    );
    for l in loads {
        assert!(
            l.rays_to
                .iter()
                .all(|(to, _)| matches!(to, Service::Trace(_)))
        );
        assert!(l.rays_to.iter().all(|(to, _)| *to != l.service));
    }
    // Profiling: every service has a worker; the busiest has the most.
    let per: HashMap<Service, u32> = out.allocation.per_service.iter().copied().collect();
    assert!(per.values().all(|&n| n >= 1));
    let (busiest, _) = out
        .allocation
        .work
        .iter()
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .copied()
        .unwrap();
    assert_eq!(per[&busiest], *per.values().max().unwrap());
    // Fewer workers than services: packed, same image.
    let out3 = dist(
        &m,
        &blobs,
        &DistOptions {
            profile: false,
            ..opts(3)
        },
        &MemQueue::default(),
    )
    .unwrap();
    assert_close(&out3.image, &single);
    check_run(&out3, &m);
}

#[test]
fn a_worker_traverses_the_treelets_it_holds_as_one_bvh() {
    // One worker holding every treelet: a BLAS cut over treelets is traversed as one
    // BVH, so no traversal hands a subtree back to be started again, and the image is
    // the single process's. With eight workers, subtrees in other workers' treelets are
    // handed back (the count is what the single worker saves).
    let ov = Overrides {
        spp: Some(2),
        resolution: Some(glam::UVec2::new(48, 30)),
        max_depth: Some(4),
        seed: None,
    };
    let scene = scene_from_file(&gallery(), &ov);
    let (single, _) = render_scene(&scene, 2);
    let (m, blobs) = prepare_mem(&scene, 1 << 20);
    let cut_blases = (0..m.blases.len() as u32)
        .filter(|&b| {
            m.treelets
                .iter()
                .filter(|t| t.parts.iter().any(|p| p.blas == b && p.nodes > 0))
                .count()
                > 1
        })
        .count();
    assert!(cut_blases > 0, "no BLAS is cut over treelets");
    let deferred = |out: &DistOutput| -> u64 {
        out.run
            .workers
            .iter()
            .map(|w| w.stats.entries_deferred)
            .sum()
    };
    let one = dist(
        &m,
        &blobs,
        &DistOptions {
            profile: false,
            ..opts(1)
        },
        &MemQueue::default(),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    assert_close(&one.image, &single);
    check_run(&one, &m);
    assert_eq!(
        deferred(&one),
        0,
        "a worker holding everything deferred subtrees"
    );
    let eight = dist(
        &m,
        &blobs,
        &DistOptions {
            profile: false,
            ..opts(8)
        },
        &MemQueue::default(),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    assert_close(&eight.image, &single);
    assert!(
        deferred(&eight) > 0,
        "eight workers: no subtree crossed a worker"
    );
}

#[test]
fn profiling_gives_the_dominant_root_treelet_more_workers() {
    // A wide open ground plane fills the view from the root treelet; a dense mesh far
    // behind the camera fills the other treelets and is almost never reached.
    let mut s = String::from(
        "LookAt 0 2 -10  0 0 0  0 1 0\nCamera \"perspective\" \"float fov\" [ 50 ]\n\
         Film \"rgb\" \"integer xresolution\" [ 48 ] \"integer yresolution\" [ 32 ]\n\
         Sampler \"independent\" \"integer pixelsamples\" [ 2 ]\nWorldBegin\n\
         LightSource \"distant\" \"point3 from\" [ 0 10 0 ] \"point3 to\" [ 0 0 0 ] \"rgb L\" [ 2 2 2 ]\n\
         Material \"diffuse\"\n\
         Shape \"trianglemesh\" \"point3 P\" [ -100 0 -100 100 0 -100 100 0 100 -100 0 100 ] \"integer indices\" [ 0 1 2 0 2 3 ]\n",
    );
    let n = 120;
    let (mut p, mut idx) = (Vec::new(), Vec::new());
    for j in 0..=n {
        for i in 0..=n {
            p.push(format!(
                "{} {} {}",
                i as f32 * 0.1 - 6.0,
                j as f32 * 0.1,
                -60.0 + ((i * j) % 7) as f32 * 0.01
            ));
        }
    }
    for j in 0..n {
        for i in 0..n {
            let a = j * (n + 1) + i;
            idx.push(format!(
                "{} {} {} {} {} {}",
                a,
                a + 1,
                a + n + 2,
                a,
                a + n + 2,
                a + n + 1
            ));
        }
    }
    s += &format!(
        "Shape \"trianglemesh\" \"point3 P\" [ {} ] \"integer indices\" [ {} ]\n",
        p.join(" "),
        idx.join(" ")
    );
    let scene = common::scene_from_str(&s);
    let (m, blobs) = prepare_mem(&scene, 256 * 1024);
    assert!(m.treelets.len() >= 3, "{} treelets", m.treelets.len());
    let n = m.treelets.len() as u32 + 8;
    // By default the root treelet is on every worker (rays start where they are made).
    let every = dist(&m, &blobs, &opts(n), &MemQueue::default()).unwrap();
    assert_eq!(
        every.allocation.hosts(Service::Trace(m.root_treelet)).len(),
        n as usize,
        "{}",
        every.allocation.summary()
    );
    let (single, _) = render_scene(&scene, 1);
    assert_close(&every.image, &single);
    // Without that, the profiled work alone gives the root more workers than any other.
    let plain = DistOptions {
        replicate_root: false,
        ..opts(n)
    };
    let out = dist(&m, &blobs, &plain, &MemQueue::default()).unwrap();
    let per: HashMap<Service, u32> = out.allocation.per_service.iter().copied().collect();
    let root = per[&Service::Trace(m.root_treelet)];
    for (s, &n) in &per {
        assert!(n >= 1, "{s} got no worker");
        if *s != Service::Trace(m.root_treelet) {
            assert!(
                root > n,
                "root treelet got {root} workers, {s} got {n}: {}",
                out.allocation.summary()
            );
        }
    }
    assert_close(&out.image, &single);
}

/// Corrupts the payload of the `n`th worker-made bag it stores.
struct Corrupting {
    inner: MemQueue,
    n: u64,
    seen: AtomicU64,
    victim: AtomicU64,
}

impl RayQueue for Corrupting {
    fn put(&self, id: u64, mut bytes: Vec<u8>) {
        if id >> 63 == 0 && self.seen.fetch_add(1, Ordering::SeqCst) == self.n {
            let last = bytes.len() - 1;
            bytes[last] ^= 0x5a;
            self.victim.store(id, Ordering::SeqCst);
        }
        self.inner.put(id, bytes)
    }
    fn take(&self, id: u64) -> Option<Vec<u8>> {
        self.inner.take(id)
    }
}

#[test]
fn a_corrupt_bag_is_rejected_named_and_fails_the_job() {
    let ov = Overrides {
        spp: Some(1),
        resolution: Some(glam::UVec2::new(32, 20)),
        max_depth: Some(3),
        seed: None,
    };
    let scene = scene_from_file(&gallery(), &ov);
    let (m, blobs) = prepare_mem(&scene, 1 << 20);
    let q = Corrupting {
        inner: MemQueue::default(),
        n: 2,
        seen: AtomicU64::new(0),
        victim: AtomicU64::new(u64::MAX),
    };
    let e = dist(
        &m,
        &blobs,
        &DistOptions {
            profile: false,
            bag_bytes: 4096,
            ..opts(4)
        },
        &q,
    )
    .err()
    .expect("the job must fail");
    let victim = q.victim.load(Ordering::SeqCst);
    assert_ne!(victim, u64::MAX, "no bag was corrupted");
    let msg = e.to_string();
    assert!(msg.contains(&format!("{victim:016x}")), "{msg}");
    assert!(msg.contains("checksum"), "{msg}");
    assert!(matches!(e, DistError::Job(_)), "{e:?}");
}

#[test]
fn bmw_m6_distributed_equals_single_process() {
    let Some(root) = scenes_root() else {
        eprintln!("skipped: ../shared/scenes not found");
        return;
    };
    let dir = root.join("bmw-m6");
    let Some(file) = std::fs::read_dir(&dir).ok().and_then(|d| {
        d.flatten()
            .map(|e| e.path())
            .find(|p| p.extension().is_some_and(|x| x == "pbrt"))
    }) else {
        eprintln!("skipped: no bmw-m6 scene");
        return;
    };
    let ov = Overrides {
        spp: Some(2),
        resolution: Some(glam::UVec2::new(64, 36)),
        max_depth: Some(5),
        seed: None,
    };
    let scene = scene_from_file(&file, &ov);
    let (single, _) = render_scene(&scene, 2);
    let (m, blobs) = prepare_mem(&scene, 4 << 20);
    assert!(m.treelets.len() >= 8);
    let out = dist(&m, &blobs, &opts(8), &MemQueue::default()).unwrap_or_else(|e| panic!("{e}"));
    assert_close(&out.image, &single);
    check_run(&out, &m);
}
