//! Measures put/get throughput of one large blob (default 256 MiB) against the
//! in-process S3 test server and a local directory.
//!
//! `cargo run --release --example throughput --features test-server -- [MiB] [rounds]`

use std::time::Instant;

use rayfarm_store::testserver::TestS3;
use rayfarm_store::{BlobStore, LocalStore};

fn pattern(len: usize) -> Vec<u8> {
    let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut v = Vec::with_capacity(len + 8);
    while v.len() < len {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        v.extend_from_slice(&x.to_le_bytes());
    }
    v.truncate(len);
    v
}

/// CPU seconds used so far by this process's threads, summed by thread-name prefix
/// (Linux /proc; empty elsewhere), to see whether the client or the test server is busy.
fn cpu_by_thread() -> Vec<(String, f64)> {
    let mut out: Vec<(String, f64)> = Vec::new();
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else {
        return out;
    };
    for t in tasks.flatten() {
        let comm = std::fs::read_to_string(t.path().join("comm")).unwrap_or_default();
        let stat = std::fs::read_to_string(t.path().join("stat")).unwrap_or_default();
        // Fields after the parenthesised name: utime and stime are the 12th and 13th.
        let Some(rest) = stat.rsplit_once(')').map(|(_, r)| r) else {
            continue;
        };
        let f: Vec<&str> = rest.split_whitespace().collect();
        let ticks: f64 = f.get(11..13).map_or(0.0, |v| {
            v.iter().filter_map(|x| x.parse::<f64>().ok()).sum()
        });
        // The kernel keeps 15 characters: the server's threads show as `rayfarm-test-s3`,
        // the store's as `rayfarm-store-s`.
        let name = comm.trim().to_string();
        match out.iter_mut().find(|(n, _)| *n == name) {
            Some((_, s)) => *s += ticks / 100.0,
            None => out.push((name, ticks / 100.0)),
        }
    }
    out.sort_by(|a, b| b.1.total_cmp(&a.1));
    out
}

fn bench(label: &str, store: &dyn BlobStore, data: &[u8], rounds: usize) {
    let mib = data.len() as f64 / (1024.0 * 1024.0);
    for round in 0..rounds {
        let t = Instant::now();
        store.put("bench.bin", data).expect("put");
        let put = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let got = store.get("bench.bin").expect("get");
        let get = t.elapsed().as_secs_f64();
        assert!(got.as_slice() == data, "read back differs");
        println!(
            "{label} round {round}: put {:.0} MiB/s ({put:.2} s), get {:.0} MiB/s ({get:.2} s)",
            mib / put,
            mib / get
        );
    }
}

fn main() {
    let mut args = std::env::args().skip(1);
    let mib: usize = args.next().and_then(|a| a.parse().ok()).unwrap_or(256);
    let rounds: usize = args.next().and_then(|a| a.parse().ok()).unwrap_or(3);
    let dir = std::env::temp_dir().join(format!("rayfarm-store-bench-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let data = pattern(mib * 1024 * 1024);
    {
        let server = TestS3::start(&dir.join("s3"));
        let store = server.store("bench");
        bench(&format!("s3 (s3s-fs, {mib} MiB)"), &store, &data, rounds);
        for (name, secs) in cpu_by_thread() {
            println!("  cpu {name}: {secs:.2} s");
        }
    }
    let local = LocalStore::new(dir.join("local"));
    bench(&format!("local ({mib} MiB)"), &local, &data, rounds);
    let _ = std::fs::remove_dir_all(&dir);
}
