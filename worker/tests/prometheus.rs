//! A real Prometheus server scrapes the orchestrator and a worker during a render; the
//! rate of completed paths is read back through its HTTP query API.

mod common;
use common::*;
use std::io::{Read, Write};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn http_get(addr: &str, path: &str) -> Option<String> {
    let mut s = std::net::TcpStream::connect(addr).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    write!(s, "GET {path} HTTP/1.0\r\nHost: {addr}\r\n\r\n").ok()?;
    let mut out = String::new();
    s.read_to_string(&mut out).ok()?;
    out.split_once("\r\n\r\n").map(|(_, b)| b.to_string())
}

/// The value of the first sample of an instant query's JSON answer.
fn first_value(body: &str) -> Option<f64> {
    let v: serde_json::Value = serde_json::from_str(body).ok()?;
    let r = v["data"]["result"].as_array()?;
    r.iter()
        .filter_map(|s| s["value"][1].as_str()?.parse::<f64>().ok())
        .reduce(f64::max)
}

fn encode(q: &str) -> String {
    q.bytes()
        .map(|b| match b {
            b'a'..=b'z' | b'A'..=b'Z' | b'0'..=b'9' | b'_' => (b as char).to_string(),
            _ => format!("%{b:02X}"),
        })
        .collect()
}

#[test]
fn prometheus_scrapes_the_rate_of_completed_paths() {
    // Long enough (tens of scrape intervals) that Prometheus, started once the workers
    // have registered, sees the counters move on a quiet machine as on a busy one.
    let p = gallery_with((640, 400), 48, false);
    let opts = options(4, 1);
    let c = cluster(&p, opts.clone());
    while c.handle().worker_metrics().len() < 4 {
        std::thread::sleep(Duration::from_millis(10));
    }
    let orch = c.handle().metrics_addr.to_string();
    let workers = c.handle().worker_metrics();
    let worker = workers[0].clone();
    let targets = workers
        .iter()
        .map(|w| format!("'{w}'"))
        .collect::<Vec<_>>()
        .join(", ");
    let text = http_get(&worker, "/metrics").unwrap_or_default();
    assert!(
        text.contains("# TYPE rayfarm_paths_completed counter"),
        "{text}"
    );
    let dir = tmpdir("prometheus");
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let prom = format!("127.0.0.1:{port}");
    std::fs::write(
        dir.join("prometheus.yml"),
        format!(
            "global:\n  scrape_interval: 250ms\n  evaluation_interval: 250ms\nscrape_configs:\n  - job_name: orchestrator\n    static_configs:\n      - targets: ['{orch}']\n  - job_name: worker\n    static_configs:\n      - targets: [{targets}]\n"
        ),
    )
    .unwrap();
    let mut server = Command::new("prometheus")
        .arg(format!(
            "--config.file={}",
            dir.join("prometheus.yml").display()
        ))
        .arg(format!(
            "--storage.tsdb.path={}",
            dir.join("data").display()
        ))
        .arg(format!("--web.listen-address={prom}"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("prometheus is installed (apt-get install prometheus)");
    let mut seen = [None, None];
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(120) && seen.iter().any(Option::is_none) {
        for (i, job) in ["orchestrator", "worker"].iter().enumerate() {
            let q = format!("rate(rayfarm_paths_completed_total{{job=\"{job}\"}}[2s])");
            if let Some(v) = http_get(&prom, &format!("/api/v1/query?query={}", encode(&q)))
                .and_then(|b| first_value(&b))
                .filter(|&v| v > 0.0)
            {
                seen[i].get_or_insert(v);
            }
        }
        if c.handle().progress().phase == "succeeded" {
            break;
        }
        std::thread::sleep(Duration::from_millis(250));
    }
    let _ = server.kill();
    let _ = server.wait();
    let out = c.wait(|_| {});
    std::fs::remove_dir_all(&dir).ok();
    std::fs::remove_dir_all(&p.dir).ok();
    out.unwrap_or_else(|e| panic!("{e}"));
    eprintln!(
        "paths/s seen by Prometheus: orchestrator {:?}, worker {:?}",
        seen[0], seen[1]
    );
    assert!(
        seen[0].is_some(),
        "Prometheus saw no paths/s from the orchestrator"
    );
    assert!(
        seen[1].is_some(),
        "Prometheus saw no paths/s from the worker"
    );
}
