//! Bad input to worker processes: a wrong token, an unreachable orchestrator, the wrong
//! scene (manifest hash), an unreachable shard. Each ends with a clear message, in
//! bounded time, without a panic.

mod common;
use common::*;
use std::process::Command;
use std::time::{Duration, Instant};

fn worker(args: &[&str], token: &str) -> (bool, String) {
    let out = Command::new(worker_exe())
        .args(args)
        .env("RAYFARM_TOKEN", token)
        .output()
        .expect("run rayfarm-worker");
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!err.contains("panicked"), "{err}");
    (out.status.success(), err)
}

#[test]
fn an_unreachable_orchestrator_is_named_and_the_worker_gives_up() {
    // A port bound but never listened on: connecting is refused, and while `_held` lives
    // no server of the other tests (binding port 0) can be given it. A listener bound and
    // dropped here once let another test's gRPC server take the port (an HTTP 404, not
    // "unreachable").
    let _held = socket2::Socket::new(socket2::Domain::IPV4, socket2::Type::STREAM, None).unwrap();
    _held
        .bind(
            &"127.0.0.1:0"
                .parse::<std::net::SocketAddr>()
                .unwrap()
                .into(),
        )
        .unwrap();
    let port = _held.local_addr().unwrap().as_socket().unwrap().port();
    let url = format!("http://127.0.0.1:{port}");
    let t = Instant::now();
    let (ok, err) = worker(&["--orchestrator", &url, "--connect-timeout", "1"], "t");
    assert!(!ok);
    assert!(
        err.contains(&format!("orchestrator at {url} is unreachable")),
        "{err}"
    );
    assert!(t.elapsed() < Duration::from_secs(30));
}

#[test]
fn a_wrong_token_and_a_wrong_scene_are_refused_and_the_job_goes_on() {
    let p = gallery((64, 40), 4);
    let opts = options(2, 1);
    let c = cluster(&p, opts.clone());
    let url = format!("http://{}", c.handle().addr);
    // Wrong token: refused at registration.
    let (ok, err) = worker(&["--orchestrator", &url], "not-the-token");
    assert!(!ok);
    assert!(
        err.contains("refused this worker: wrong job token"),
        "{err}"
    );
    // Another scene's store: the manifest hash does not match the job's.
    let other = tmpdir("other");
    let json = std::fs::read(p.dir.join("manifest.json")).unwrap();
    let v: serde_json::Value = serde_json::from_slice(&json).unwrap();
    std::fs::write(other.join("manifest.json"), serde_json::to_vec(&v).unwrap()).unwrap();
    while c.handle().progress().phase == "waiting" {
        std::thread::sleep(Duration::from_millis(10));
    }
    let token = c.token().to_string();
    let (ok, err) = worker(
        &["--orchestrator", &url, "--store", other.to_str().unwrap()],
        &token,
    );
    assert!(!ok);
    assert!(err.contains("but the job expects"), "{err}");
    let out = finish(c, &opts);
    assert_close(&out.result.image, &p.single);
    std::fs::remove_dir_all(&other).ok();
    std::fs::remove_dir_all(&p.dir).ok();
}

#[test]
fn an_unreachable_shard_fails_the_job_with_a_clear_status() {
    let p = gallery((128, 80), 16);
    let opts = options(4, 2);
    let c = cluster(&p, opts);
    while c.handle().progress().phase != "rendering" {
        std::thread::sleep(Duration::from_millis(5));
    }
    let redis = c.redis_pids()[1];
    // SAFETY: kill(2) on a child of this process.
    unsafe { libc::kill(redis as i32, libc::SIGKILL) };
    let t = Instant::now();
    let err = match c.wait(|_| {}) {
        Ok(_) => panic!("the job succeeded without a shard"),
        Err(e) => e.to_string(),
    };
    eprintln!("{err}");
    assert!(err.contains("ray-queue shard redis://"), "{err}");
    assert!(err.contains("unreachable"), "{err}");
    assert!(!err.contains('@'), "no password in messages: {err}");
    assert!(t.elapsed() < Duration::from_secs(60));
    std::fs::remove_dir_all(&p.dir).ok();
}
