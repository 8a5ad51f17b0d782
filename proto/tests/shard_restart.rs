//! A shard that restarts mid-job (a Redis process replaced at the same address, as a
//! Kubernetes StatefulSet does with a killed shard pod) has lost every bag it held, yet
//! its connection reconnects by itself and answers: `Shards::ping` must tell it from the
//! server the job started with, naming it.

use rayfarm_proto::shards::{ShardError, Shards};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn start_redis(port: u16) -> Child {
    let child = Command::new("redis-server")
        .args(["--port", &port.to_string(), "--bind", "127.0.0.1"])
        .args(["--save", "", "--appendonly", "no", "--requirepass", "pw"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("redis-server (apt-get install redis-server)");
    let t = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            t.elapsed() < Duration::from_secs(10),
            "redis-server did not start"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    child
}

#[test]
fn a_restarted_shard_is_named_by_ping() {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let mut first = start_redis(port);
    let rt = tokio::runtime::Runtime::new().unwrap();
    let url = format!("redis://:pw@127.0.0.1:{port}/");
    let shards = rt
        .block_on(Shards::connect(&[url], Duration::from_secs(2)))
        .unwrap();
    rt.block_on(shards.put_bags(7, vec![(1, b"bag".to_vec())]))
        .unwrap();
    rt.block_on(shards.ping()).unwrap();
    rt.block_on(shards.ping()).unwrap();

    first.kill().unwrap();
    first.wait().unwrap();
    let mut second = start_redis(port);
    // The connection comes back to the new server within a few attempts.
    let t = Instant::now();
    let err = loop {
        match rt.block_on(shards.clone().ping()) {
            Err(ShardError::Unreachable { .. }) if t.elapsed() < Duration::from_secs(10) => {
                std::thread::sleep(Duration::from_millis(100));
            }
            other => break other,
        }
    };
    second.kill().unwrap();
    second.wait().unwrap();
    match err {
        Err(e @ ShardError::Restarted { .. }) => {
            let msg = e.to_string();
            assert!(msg.contains(&format!("127.0.0.1:{port}")), "{msg}");
            assert!(!msg.contains("pw@"), "the password leaks: {msg}");
        }
        other => panic!("expected Restarted, got {other:?}"),
    }
}
