//! Fault tolerance with real processes: workers SIGKILLed at random points (with and
//! without replacements) and a SIGTERMed worker that drains; the image stays the
//! undisturbed one and every sample is counted once, also when the killed worker was
//! paging its treelets.

mod common;
use common::*;
use rayfarm_orchestrator::cluster::Cluster;
use std::time::{Duration, Instant};

/// Random progress fractions of the render phase at which to act.
fn points(n: usize) -> Vec<f64> {
    let mut v: Vec<f64> = (0..n)
        .map(|_| 0.05 + 0.45 * rand::random::<f64>())
        .collect();
    v.sort_by(f64::total_cmp);
    v
}

/// Send `signal` to a random worker each time the render passes one of `at`; returns how
/// many were sent.
/// The first signal goes to the Accum host when `accum_first` (its film must be rebuilt
/// from the sample bags).
fn disturb(c: &Cluster, at: &[f64], signal: i32) -> usize {
    disturb_with(c, at, signal, false)
}

fn disturb_with(c: &Cluster, at: &[f64], signal: i32, accum_first: bool) -> usize {
    let mut sent = 0;
    // A signalled worker may still look alive for a while (to the orchestrator until its
    // death is noticed, to the cluster until it is reaped): never pick it twice.
    let mut signalled: Vec<u32> = Vec::new();
    let start = Instant::now();
    while sent < at.len() && start.elapsed() < Duration::from_secs(120) {
        let p = c.handle().progress();
        if p.phase == "succeeded" || p.error.is_some() {
            break;
        }
        if p.phase == "rendering"
            && p.paths_total > 0
            && p.paths_done as f64 >= at[sent] * p.paths_total as f64
        {
            let pids = c.handle().worker_pids();
            let live: Vec<u32> = c
                .worker_pids()
                .into_iter()
                .filter(|p| pids.contains(p) && !signalled.contains(p))
                .collect();
            if live.len() > 1 {
                let accum = c.handle().pids_hosting("accum");
                let pid = match accum.first() {
                    Some(&a) if accum_first && sent == 0 => {
                        if c.handle().accumulated_by(a) == 0 {
                            // Wait until its film holds something to lose.
                            std::thread::sleep(Duration::from_millis(2));
                            continue;
                        }
                        a
                    }
                    _ => live[rand::random_range(0..live.len())],
                };
                eprintln!(
                    "signal {signal} to worker pid {pid} at {}/{} paths",
                    p.paths_done, p.paths_total
                );
                // SAFETY: kill(2) on a child of this process.
                unsafe { libc::kill(pid as i32, signal) };
                signalled.push(pid);
                sent += 1;
                // Let the orchestrator notice before the next one.
                std::thread::sleep(Duration::from_millis(100));
                continue;
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    sent
}

fn kill_three_times(replace: bool) {
    let p = gallery((128, 80), 16);
    let mut opts = options(8, 2);
    opts.replace_dead = replace;
    let c = cluster(&p, opts.clone());
    let at = points(3);
    let out = std::thread::scope(|s| {
        // With replacements the Accum host dies first; otherwise all three are random.
        let k = s.spawn(|| disturb_with(&c, &at, libc::SIGKILL, replace));
        let sent = k.join().unwrap();
        (sent, ())
    });
    assert_eq!(out.0, 3, "three workers were killed during the render");
    let out = finish(c, &opts);
    let r = &out.result;
    assert_close(&r.image, &p.single);
    assert_counts(&r.sample_counts, 16);
    assert!(r.render.deaths >= 3, "{} deaths", r.render.deaths);
    let killed = out
        .workers
        .iter()
        .filter(|e| e.exit.contains("signal 9"))
        .count();
    assert_eq!(killed, 3, "{:?}", out.workers);
    if replace {
        assert_eq!(out.cpu.workers.len(), 11, "3 replacements were started");
    } else {
        assert_eq!(out.cpu.workers.len(), 8);
        assert_eq!(r.render.run.workers.len(), 5, "5 survivors reported");
    }
    if replace {
        assert!(
            r.events.iter().any(|e| e.contains("sample bags of worker")),
            "the Accum host's samples were replayed: {:#?}",
            r.events
        );
    }
    std::fs::remove_dir_all(&p.dir).ok();
}

#[test]
fn three_sigkills_with_replacements_keep_the_image() {
    kill_three_times(true);
}

#[test]
fn three_sigkills_without_replacements_keep_the_image() {
    kill_three_times(false);
}

#[test]
fn a_sigtermed_worker_drains_and_the_job_continues() {
    let p = gallery((128, 80), 16);
    let opts = options(6, 1);
    let c = cluster(&p, opts.clone());
    let sent = disturb(&c, &points(1), libc::SIGTERM);
    assert_eq!(sent, 1);
    let out = finish(c, &opts);
    let r = &out.result;
    assert_close(&r.image, &p.single);
    assert_counts(&r.sample_counts, 16);
    assert_eq!(r.render.deaths, 0, "a drained worker is not a death");
    assert!(
        r.events.iter().any(|e| e.contains("left (SIGTERM)")),
        "{:?}",
        r.events
    );
    assert!(
        out.workers
            .iter()
            .all(|e| e.exit.ends_with("exited with 0")),
        "{:?}",
        out.workers
    );
    std::fs::remove_dir_all(&p.dir).ok();
}

#[test]
fn a_paging_worker_killed_mid_render_is_replaced_and_the_image_is_kept() {
    use rayfarm_render::distributed::job::services_of;
    use rayfarm_render::distributed::memory::{RESERVE_BYTES, paged_peak_bytes, services_bytes};
    let p = gallery_cut((128, 80), 16, true, 256 << 10);
    let m = &p.manifest;
    let services = services_of(m);
    // As in tests/memory.rs: two such budgets cannot hold the scene, so workers page.
    let whole = services_bytes(m, &services);
    let budget = RESERVE_BYTES + paged_peak_bytes(m, &services) + whole / 8;
    let mut opts = options(2, 1);
    opts.worker_memory = Some(budget);
    opts.replace_dead = true;
    let c = cluster(&p, opts.clone());
    // Rays parked for treelets not loaded are traced before their batch is acknowledged:
    // a worker killed with rays parked loses nothing the replayed bags do not carry.
    let sent = disturb(&c, &points(1), libc::SIGKILL);
    assert_eq!(sent, 1);
    let out = finish(c, &opts);
    let r = &out.result;
    assert_close(&r.image, &p.single);
    assert_counts(&r.sample_counts, 16);
    assert!(r.render.deaths >= 1, "{} deaths", r.render.deaths);
    let paged: u64 = r
        .render
        .run
        .workers
        .iter()
        .map(|w| w.stats.treelets_paged_in)
        .sum();
    assert!(paged > 0, "the workers did not page");
    std::fs::remove_dir_all(&p.dir).ok();
}
