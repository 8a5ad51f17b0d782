//! Real processes: 8 worker processes and 2 Redis shards render the gallery (cut into 12
//! treelets) to the single-process image.

mod common;
use common::*;

#[test]
fn eight_processes_and_two_shards_render_the_single_process_image() {
    let p = gallery((64, 40), 4);
    let opts = options(8, 2);
    let c = cluster(&p, opts.clone());
    let out = finish(c, &opts);
    let r = &out.result;
    assert_close(&r.image, &p.single);
    assert_counts(&r.sample_counts, 4);
    assert_eq!(r.render.run.paths, 64 * 40 * 4);
    assert_eq!(r.render.run.film_samples, 64 * 40 * 4);
    assert!(r.render.run.ray_transfers > 0);
    assert_eq!(r.render.run.workers.len(), 8, "every worker reported");
    assert!(r.profile.is_some(), "the profiling phase ran");
    let per: Vec<u32> = r.allocation.per_service.iter().map(|x| x.1).collect();
    assert!(
        per.iter().all(|&n| n >= 1),
        "{:?}",
        r.allocation.per_service
    );
    assert_eq!(out.cpu.workers.len(), 8);
    assert_eq!(out.cpu.redis.len(), 2);
    assert!(out.cpu.workers.iter().all(|&s| s > 0.0));
    assert!(out.redis_bytes > 0);
    assert!(
        out.workers
            .iter()
            .all(|e| e.exit.ends_with("exited with 0")),
        "{:?}",
        out.workers
    );
    std::fs::remove_dir_all(&p.dir).ok();
}
