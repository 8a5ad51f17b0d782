//! Worker memory budgets with real processes: the allocation packs the gallery's
//! treelets onto fewer workers than services without exceeding a budget, the image is
//! the single-process one, no worker's peak resident memory passes the budget; workers
//! whose budgets add up to less than the scene page their treelets and make the same
//! image; and a budget that cannot hold the scene even paged fails before anything
//! renders, saying why.

mod common;
use common::*;
use rayfarm_render::distributed::allocate::{CostModel, Sharing};
use rayfarm_render::distributed::job::{WorkerReport, services_of};
use rayfarm_render::distributed::memory::{
    RESERVE_BYTES, data_budget, load_peak_bytes, needs_paging, paged_peak_bytes, services_bytes,
};

/// Every worker's reports of both phases (profiling, render).
fn phase_reports(r: &rayfarm_orchestrator::plan::JobResult) -> Vec<&WorkerReport> {
    r.profile
        .iter()
        .map(|p| &p.0.run)
        .chain([&r.render.run])
        .flat_map(|s| s.workers.iter())
        .collect()
}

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
    let reports = phase_reports(r);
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
fn workers_whose_budgets_cannot_hold_the_scene_page_treelets_and_render_the_same_image() {
    let p = gallery_cut((48, 30), 2, true, 256 << 10);
    let m = &p.manifest;
    let services = services_of(m);
    let whole = services_bytes(m, &services);
    // Room for one worker's pinned data and one page at a time, beside the root: two
    // such workers hold less than the scene.
    let budget = RESERVE_BYTES + paged_peak_bytes(m, &services) + (whole / 8);
    assert!(
        2 * data_budget(budget) < whole,
        "the budgets ({budget} × 2) must not hold the scene ({whole} bytes)"
    );
    assert_eq!(
        needs_paging(
            m,
            &services,
            2,
            &CostModel::default(),
            budget,
            Sharing::Balanced
        ),
        Ok(true)
    );
    let mut opts = options(2, 1);
    opts.worker_memory = Some(budget);
    let c = cluster(&p, opts.clone());
    let out = finish(c, &opts);
    let r = &out.result;
    assert_close(&r.image, &p.single);
    assert_counts(&r.sample_counts, 2);
    let reports = phase_reports(r);
    assert_eq!(reports.len(), 4, "2 workers × 2 phases");
    let paged_in: u64 = reports.iter().map(|w| w.stats.treelets_paged_in).sum();
    let paged_out: u64 = reports.iter().map(|w| w.stats.treelets_paged_out).sum();
    assert!(paged_in > 0, "no treelet was paged in");
    assert!(
        r.events
            .iter()
            .any(|e| e.contains("page them in as rays need them")),
        "{:?}",
        r.events
    );
    assert!(paged_out > 0, "no treelet was dropped for another");
    for w in &reports {
        assert!(
            w.resident_bytes <= data_budget(budget),
            "worker {} held {} bytes of scene data, over the {} its budget leaves",
            w.id,
            w.resident_bytes,
            data_budget(budget)
        );
        assert!(
            w.peak_rss_bytes <= budget,
            "worker {} peaked at {} bytes, over its budget of {budget}",
            w.id,
            w.peak_rss_bytes
        );
    }
    eprintln!(
        "scene {whole} bytes, budget {budget} × 2: {paged_in} treelets paged in, \
         {paged_out} out; peak RSS {:?}",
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
    // Every service fits alone, but one worker cannot hold them all, not even paging
    // its treelets (the root treelet, a page and the rest must fit its budget).
    let paged = paged_peak_bytes(m, &services);
    let budget = RESERVE_BYTES + largest;
    assert!(paged > largest, "{paged} vs {largest}");
    let mut opts = options(1, 1);
    opts.worker_memory = Some(budget);
    let c = cluster(&p, opts);
    let e = c.wait(|_| {}).err().expect("the job must fail").to_string();
    assert!(e.contains("1 workers holding at most"), "{e}");
    assert!(e.contains("add workers or memory"), "{e}");
    // A budget below one treelet names that treelet.
    let mut opts = options(4, 1);
    opts.worker_memory = Some(RESERVE_BYTES + largest / 2);
    let c = cluster(&p, opts);
    let e = c.wait(|_| {}).err().expect("the job must fail").to_string();
    assert!(e.contains("prepare the scene with smaller treelets"), "{e}");
    std::fs::remove_dir_all(&p.dir).ok();
}
