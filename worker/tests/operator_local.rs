//! The operator's reconciler run locally (`rayfarm-operator local`): the same lifecycle
//! as on Kubernetes — shards, the worker pool, profiling, the allocation on the same
//! workers, output, cleanup — with processes on this machine.

mod common;
use common::*;
use rayfarm_operator::crd::RenderJob;

/// The RenderJob's budget: fewer workers than services, as in most real jobs.
const WORKERS: u32 = 3;

#[test]
fn the_operator_runs_a_renderjob_locally_to_the_single_process_image() {
    let p = gallery_cut((64, 40), 4, true, 4 << 20);
    let services = p.manifest.treelets.len() + 1;
    let out = tmpdir("rj-out");
    let yaml = format!(
        "apiVersion: rayfarm.dev/v1alpha1\nkind: RenderJob\nmetadata:\n  name: gallery\nspec:\n  scene: {}\n  output: {}\n  resolution: {{width: 64, height: 40}}\n  samplesPerPixel: 4\n  maxDepth: 5\n  workers: {}\n  rayQueue: {{workersPerShard: 4}}\n  profiling: {{width: 32, height: 20}}\n",
        p.dir.display(),
        out.display(),
        WORKERS
    );
    assert!(services > WORKERS as usize, "{services} services");
    let rj: RenderJob = serde_saphyr::from_str(&yaml).unwrap();
    // A log folder that does not exist yet is made (before, the workers failed to start
    // and the job waited out its registration timeout).
    let logs = tmpdir("rj-logs").join("nested");
    let rt = tokio::runtime::Runtime::new().unwrap();
    let (st, events) = rt
        .block_on(rayfarm_operator::platform::local::run_local(
            rj,
            vec![worker_exe().into()],
            Some(logs.clone()),
        ))
        .unwrap();
    if st.phase.as_deref() != Some("Succeeded") {
        for e in std::fs::read_dir(&logs).unwrap().flatten() {
            eprintln!(
                "--- {}\n{}",
                e.path().display(),
                std::fs::read_to_string(e.path()).unwrap()
            );
        }
        panic!("{st:?}");
    }
    let phases: Vec<&str> = events
        .iter()
        .filter_map(|e| e.split_whitespace().nth(1))
        .collect();
    assert_eq!(
        phases,
        ["Pending", "Profiling", "Rendering", "Rendered", "Succeeded"],
        "{events:?}"
    );
    // The job's own totals: every path of both phases, the bags' bytes.
    let note = events[3].split_once(": ").map_or("", |(_, n)| n);
    let figure = |k: &str| -> f64 {
        note.split_whitespace()
            .find_map(|kv| kv.strip_prefix(k)?.strip_prefix('=')?.parse().ok())
            .unwrap_or_else(|| panic!("no {k} in {note:?}"))
    };
    assert_eq!(figure("paths"), (64 * 40 * 4 + 32 * 20) as f64, "{note}");
    assert!(figure("bytesSent") > 0.0, "{note}");
    // The workers received what they sent and the camera bags.
    assert!(figure("bytesReceived") > figure("bytesSent"), "{note}");
    // The scene is in several treelets: rays went between their services.
    assert!(figure("rayTransfers") > 0.0, "{note}");
    assert!(note.ends_with("phases=profiling+render"), "{note}");
    // `workers` is the budget: that many worker processes ran both phases (one log each,
    // none restarted), hosting every service between them.
    let alloc = st.allocation.expect("allocation in the status");
    assert_eq!(alloc.per_service.len(), services);
    assert!(alloc.per_service.values().all(|&n| n >= 1), "{alloc:?}");
    assert!(
        alloc.summary.contains(&format!("on {WORKERS} workers")),
        "{alloc:?}"
    );
    let worker_logs = std::fs::read_dir(&logs)
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with("worker-"))
        .count();
    assert_eq!(worker_logs, WORKERS as usize);
    let url = st.output_url.unwrap();
    assert!(url.ends_with("gallery.exr"), "{url}");
    let got = read_rgb(&out.join("gallery.exr"));
    assert_close(&got, &p.single);
    std::fs::remove_dir_all(&p.dir).ok();
    std::fs::remove_dir_all(&out).ok();
}
