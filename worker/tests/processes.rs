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
    // The render phase's workers took the allocation's workers whose treelets they held
    // from profiling and kept them resident.
    let kept: u32 = r.render.run.workers.iter().map(|w| w.kept_treelets).sum();
    assert!(
        kept > 0,
        "every treelet was loaded again: {}",
        r.allocation.summary()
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

/// A job's orchestrator stops serving when its owner shuts it down (the operator does
/// when it drops a finished, failed, deleted or suspended job): its gRPC port is free
/// again in the same process, so the next job on that port (a resume, a re-created
/// RenderJob) can start. Before, the server ran on until the process exited.
#[test]
fn a_shut_down_orchestrator_releases_its_port_for_the_next_job() {
    use rayfarm_orchestrator::plan::JobPlan;
    use std::net::SocketAddr;
    use std::time::Duration;
    let p = gallery_with((24, 16), 1, false);
    let redis = rayfarm_orchestrator::cluster::RedisServer::start("pw").unwrap();
    let plan = JobPlan {
        name: String::new(),
        token: "t".into(),
        store_url: p.dir.display().to_string(),
        manifest: p.manifest.clone(),
        manifest_hash: p.hash.clone(),
        shards: vec![redis.url.clone()],
        workers: 1,
        bag_bytes: 1 << 20,
        codec: "lz4".into(),
        profile: None,
        cost: Default::default(),
        heartbeat: Duration::from_millis(200),
        dead_after: Duration::from_secs(5),
        in_hand: 16,
        stall_after: Duration::from_secs(60),
        worker_memory: None,
        adopt: true,
        replicate_root: true,
        durable: false,
        plan_only: false,
        chunks: None,
    };
    let rt = tokio::runtime::Runtime::new().unwrap();
    let any: SocketAddr = "127.0.0.1:0".parse().unwrap();
    let first = rt
        .block_on(rayfarm_orchestrator::start(plan.clone(), any, any))
        .unwrap();
    let addr = first.addr;
    // While it serves, the port is taken.
    assert!(rt.block_on(tokio::net::TcpListener::bind(addr)).is_err());
    first.shutdown();
    drop(first);
    // The runtime lives on (as the operator's does); the next job gets the same port.
    let deadline = std::time::Instant::now() + Duration::from_secs(5);
    let second = loop {
        match rt.block_on(rayfarm_orchestrator::start(plan.clone(), addr, any)) {
            Ok(h) => break h,
            Err(e) if std::time::Instant::now() > deadline => {
                panic!("port {addr} still bound after shutdown: {e}")
            }
            Err(_) => std::thread::sleep(Duration::from_millis(50)),
        }
    };
    assert_eq!(second.addr, addr);
    second.shutdown();
    std::fs::remove_dir_all(&p.dir).ok();
}
