//! Worker memory budgets with real processes: the allocation packs the gallery's
//! treelets onto fewer workers than services without exceeding a budget, the image is
//! the single-process one, no worker's peak resident memory passes the budget, and a
//! budget that cannot hold the scene fails before anything renders, saying why.

mod common;
use common::*;
use rayfarm_render::distributed::job::services_of;
use rayfarm_render::distributed::memory::{RESERVE_BYTES, data_budget, load_peak_bytes};

#[test]
fn a_worker_memory_budget_packs_within_it_and_renders_the_same_image() {
    let p = gallery_cut((48, 30), 2, true, 512 << 10);
    let m = &p.manifest;
    let services = services_of(m);
    let bytes: Vec<u64> = services.iter().map(|s| load_peak_bytes(m, &[*s])).collect();
    let largest = *bytes.iter().max().unwrap();
    let total: u64 = bytes.iter().sum();
    // Room for about a third of the scene per worker: three workers must share the
    // services, and no worker can take them all.
    let budget = RESERVE_BYTES + (total / 3).max(largest) + largest;
    assert!(services.len() > 3, "{} services", services.len());
    let mut opts = options(3, 1);
    opts.worker_memory = Some(budget);
    let c = cluster(&p, opts.clone());
    let out = finish(c, &opts);
    let r = &out.result;
    assert_close(&r.image, &p.single);
    assert_counts(&r.sample_counts, 2);
    for w in &r.allocation.workers {
        let need = load_peak_bytes(m, w);
        assert!(
            need <= data_budget(budget),
            "{w:?} needs {need} of {budget}"
        );
    }
    assert!(r.allocation.workers.iter().any(|w| w.len() > 1));
    // Every worker's own high-water mark, from its reports of both phases.
    let reports: Vec<_> = r
        .profile
        .iter()
        .map(|p| &p.0.run)
        .chain([&r.render.run])
        .flat_map(|s| s.workers.iter())
        .collect();
    assert_eq!(reports.len(), 6, "3 workers × 2 phases");
    for w in &reports {
        assert!(w.peak_rss_bytes > 0, "{w:?}");
        assert!(
            w.peak_rss_bytes <= budget,
            "worker {} ({:?}) peaked at {} bytes, over its budget of {budget}",
            w.id,
            w.services,
            w.peak_rss_bytes
        );
    }
    eprintln!(
        "budget {budget}, peak RSS {:?}",
        reports.iter().map(|w| w.peak_rss_bytes).collect::<Vec<_>>()
    );
    std::fs::remove_dir_all(&p.dir).ok();
}

#[test]
fn a_budget_too_small_for_the_scene_fails_naming_the_shortfall() {
    let p = gallery_cut((16, 10), 1, false, 512 << 10);
    let m = &p.manifest;
    let services = services_of(m);
    let largest = services
        .iter()
        .map(|s| load_peak_bytes(m, &[*s]))
        .max()
        .unwrap();
    // Every service fits alone, but two workers cannot hold them all.
    let mut opts = options(2, 1);
    opts.worker_memory = Some(RESERVE_BYTES + largest);
    let c = cluster(&p, opts);
    let e = c.wait(|_| {}).err().expect("the job must fail").to_string();
    assert!(e.contains("2 workers holding at most"), "{e}");
    assert!(e.contains("add workers or memory"), "{e}");
    // A budget below one treelet names that treelet.
    let mut opts = options(4, 1);
    opts.worker_memory = Some(RESERVE_BYTES + largest / 2);
    let c = cluster(&p, opts);
    let e = c.wait(|_| {}).err().expect("the job must fail").to_string();
    assert!(e.contains("prepare the scene with smaller treelets"), "{e}");
    std::fs::remove_dir_all(&p.dir).ok();
}
