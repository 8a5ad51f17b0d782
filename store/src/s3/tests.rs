//! S3 store tests against the in-process s3s-fs server (real HTTP, real SigV4).

use std::path::PathBuf;
use std::sync::mpsc;
use std::time::Duration;

use super::*;
use crate::testserver::{RequestRecord, TestS3};
use crate::{open_store, split_url};

/// A server on a fresh directory; the directory is removed when the guard drops.
struct Server {
    s3: Option<TestS3>,
    dir: PathBuf,
}

impl Server {
    fn new(tag: &str) -> Self {
        let dir =
            std::env::temp_dir().join(format!("rayfarm-store-s3-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        Self {
            s3: Some(TestS3::start(&dir)),
            dir,
        }
    }
    fn s3(&self) -> &TestS3 {
        self.s3.as_ref().unwrap()
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        drop(self.s3.take());
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// Deterministic pseudo-random bytes (xorshift64), so shifted or swapped ranges differ.
fn pattern(len: usize, seed: u64) -> Vec<u8> {
    let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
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

/// Runs `f` on its own thread and fails the test if it has not returned after `secs`
/// (a guard against hangs, far above the expected time).
fn within<T: Send + 'static>(secs: u64, f: impl FnOnce() -> T + Send + 'static) -> T {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(f());
    });
    rx.recv_timeout(Duration::from_secs(secs))
        .expect("store call hung past the guard time")
}

fn assert_same(got: &AlignedBytes, want: &[u8], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    assert!(
        (got.as_slice().as_ptr() as usize).is_multiple_of(64),
        "{what}: alignment"
    );
    if let Some(i) = got.iter().zip(want).position(|(a, b)| a != b) {
        panic!("{what}: first difference at byte {i}");
    }
}

fn count(reqs: &[RequestRecord], op: &str) -> usize {
    reqs.iter().filter(|r| r.op == op).count()
}

/// The `Range` headers of the GETs in `reqs`, checked to tile `0..len` exactly.
fn assert_ranges_tile(reqs: &[RequestRecord], len: u64, range_size: u64) {
    let mut ranges: Vec<(u64, u64)> = reqs
        .iter()
        .filter(|r| r.op == "GetObject")
        .map(|r| {
            let h = r.range.as_deref().expect("ranged GET");
            let (a, b) = h.strip_prefix("bytes=").unwrap().split_once('-').unwrap();
            (a.parse().unwrap(), b.parse().unwrap())
        })
        .collect();
    ranges.sort();
    assert_eq!(ranges.len() as u64, len.div_ceil(range_size));
    let mut next = 0;
    for (a, b) in ranges {
        assert_eq!(a, next);
        assert!(b - a < range_size);
        next = b + 1;
    }
    assert_eq!(next, len);
}

#[test]
fn round_trips_empty_small_and_large_blobs() {
    let server = Server::new("rt");
    let store = server.s3().store("scenes/a");
    assert_eq!(store.location(), "s3://rayfarm-test/scenes/a");
    // 100 MiB + odd tail: 7 multipart parts of 16 MiB (last 4 MiB + tail) and 7 ranged GETs.
    let big_len = 100 * MIB + 12_345;
    for (name, len) in [
        ("empty.bin", 0),
        ("manifest.json", 17),
        ("treelets/big.bin", big_len),
    ] {
        let data = pattern(len, len as u64);
        server.s3().clear_requests();
        store.put(name, &data).unwrap();
        let puts = server.s3().requests();
        assert!(store.exists(name).unwrap(), "{name}");
        assert_eq!(store.size(name).unwrap(), len as u64, "{name}");
        server.s3().clear_requests();
        assert_same(&store.get(name).unwrap(), &data, name);
        let gets = server.s3().requests();
        if len == big_len {
            assert_eq!(count(&puts, "CreateMultipartUpload"), 1);
            assert_eq!(count(&puts, "UploadPart"), 7);
            assert_eq!(count(&puts, "CompleteMultipartUpload"), 1);
            assert_eq!(count(&gets, "HeadObject"), 1);
            assert_ranges_tile(&gets, len as u64, 16 * MIB as u64);
        } else {
            assert_eq!(count(&puts, "PutObject"), 1);
            // An empty blob needs only the HEAD; a small one a single whole GET.
            let whole = gets
                .iter()
                .filter(|r| r.op == "GetObject" && r.range.is_none())
                .count();
            assert_eq!(
                (count(&gets, "GetObject"), whole),
                if len == 0 { (0, 0) } else { (1, 1) }
            );
        }
    }
    // The server holds plain files: what it stored is what we sent.
    let on_disk = std::fs::read(server.dir.join("rayfarm-test/scenes/a/treelets/big.bin")).unwrap();
    assert!(on_disk == pattern(big_len, big_len as u64));
    assert!(store.etag("treelets/big.bin").unwrap().ends_with("-7\""));
    assert!(!store.etag("manifest.json").unwrap().contains('-'));
}

#[test]
fn small_split_sizes_exercise_parts_and_ranges_exactly() {
    let server = Server::new("tuning");
    let store = server.s3().store("t").with_tuning(Tuning {
        multipart_threshold: 5 * MIB,
        part_size: 5 * MIB, // S3's minimum part size
        ranged_get_threshold: 64 * 1024,
        range_size: 100_000,
        max_in_flight: 3,
    });
    let data = pattern(12 * MIB + 7, 1);
    store.put("mp.bin", &data).unwrap();
    assert!(store.etag("mp.bin").unwrap().ends_with("-3\""));
    assert_same(&store.get("mp.bin").unwrap(), &data, "mp.bin");
    // Sizes around range boundaries, below and above the ranged threshold.
    for len in [1, 64 * 1024, 64 * 1024 + 1, 200_000, 200_001, 1_000_003] {
        let data = pattern(len, len as u64 + 3);
        store.put("r.bin", &data).unwrap();
        server.s3().clear_requests();
        assert_same(&store.get("r.bin").unwrap(), &data, &format!("len {len}"));
        let gets = server.s3().requests();
        if len > 64 * 1024 {
            assert_ranges_tile(&gets, len as u64, 100_000);
        } else {
            assert_eq!(count(&gets, "GetObject"), 1);
            assert_eq!(
                gets.iter().find(|r| r.op == "GetObject").unwrap().range,
                None
            );
        }
    }
    // No multipart leftovers on the server.
    let leftovers: Vec<String> = std::fs::read_dir(&server.dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(".upload"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

#[test]
fn a_failed_part_aborts_the_multipart_upload() {
    let server = Server::new("abort");
    let s3 = server.s3();
    let store = s3.store("ab").with_tuning(Tuning {
        multipart_threshold: 5 * MIB,
        part_size: 5 * MIB,
        max_in_flight: 1, // deterministic: part 3 is never sent
        ..Tuning::default()
    });
    s3.fail_requests("UploadPart", "partNumber=2&");
    let err = store.put("big.bin", &pattern(12 * MIB, 5)).unwrap_err();
    let text = err.to_string();
    assert!(matches!(err, StoreError::S3 { .. }), "{err:?}");
    // The server rejects the part before reading its body, so the client sees either the
    // error response or a reset connection (then retried by the SDK), depending on timing.
    assert!(
        text.contains("UploadPart 2")
            && (text.contains("injected fault") || text.contains("dispatch failure")),
        "{text}"
    );
    let reqs = s3.requests();
    let ops: Vec<&str> = reqs.iter().map(|r| r.op.as_str()).collect();
    assert_eq!(ops.first(), Some(&"CreateMultipartUpload"), "{ops:?}");
    assert_eq!(ops.last(), Some(&"AbortMultipartUpload"), "{ops:?}");
    assert_eq!(count(&reqs, "CompleteMultipartUpload"), 0);
    let parts: Vec<&str> = reqs
        .iter()
        .filter(|r| r.op == "UploadPart")
        .map(|r| r.query.as_str())
        .collect();
    assert!(parts[0].contains("partNumber=1&"), "{parts:?}");
    assert!(
        parts.len() >= 2 && parts[1..].iter().all(|q| q.contains("partNumber=2&")),
        "{parts:?}"
    );
    assert!(!store.exists("big.bin").unwrap());
    let leftovers: Vec<String> = std::fs::read_dir(&server.dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(".upload"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
    // Once the fault is gone the same store uploads fine.
    s3.clear_faults();
    let data = pattern(12 * MIB, 6);
    store.put("big.bin", &data).unwrap();
    assert_same(&store.get("big.bin").unwrap(), &data, "big.bin");
}

#[test]
fn put_replaces_an_object() {
    let server = Server::new("replace");
    let store = server.s3().store("");
    assert_eq!(store.location(), "s3://rayfarm-test");
    store
        .put("manifest.json", b"{\"v\":1, \"long\": true}")
        .unwrap();
    store.put("manifest.json", b"{\"v\":2}").unwrap();
    assert_eq!(store.get("manifest.json").unwrap().as_slice(), b"{\"v\":2}");
    assert_eq!(store.size("manifest.json").unwrap(), 7);
}

#[test]
fn missing_blob_is_not_found_with_name_and_location() {
    let server = Server::new("missing");
    let store = server.s3().store("pfx");
    assert!(!store.exists("missing.bin").unwrap());
    for err in [
        store.get("missing.bin").unwrap_err(),
        store.size("missing.bin").unwrap_err(),
    ] {
        assert!(
            matches!(&err, StoreError::NotFound { name, location }
                if name == "missing.bin" && location == "s3://rayfarm-test/pfx"),
            "{err:?}"
        );
        assert_eq!(
            err.to_string(),
            "blob 'missing.bin' not found in s3://rayfarm-test/pfx"
        );
    }
    // Unsafe names are refused before any request.
    assert!(matches!(
        store.put("../x", b"x"),
        Err(StoreError::Io { .. })
    ));
}

#[test]
fn wrong_secret_key_is_an_s3_error_without_secrets() {
    let server = Server::new("badkey");
    let s3 = server.s3();
    let good = s3.store("k");
    good.put("a.bin", b"abc").unwrap();
    let mut config = s3.config();
    let wrong_secret = "definitely-not-the-secret-key";
    config.credentials.as_mut().unwrap().secret_access_key = wrong_secret.into();
    let bad = S3Store::with_config(&s3.bucket, "k", &config).unwrap();
    let errs = within(120, move || {
        [
            bad.put("b.bin", b"xyz").unwrap_err(),
            bad.get("a.bin").unwrap_err(),
            bad.exists("a.bin").unwrap_err(),
        ]
    });
    for err in &errs {
        let text = err.to_string();
        eprintln!("wrong secret: {text}");
        assert!(matches!(err, StoreError::S3 { .. }), "{err:?}");
        assert!(text.contains("HTTP 403"), "{text}");
        assert!(
            !text.contains(wrong_secret) && !text.contains(TestS3::SECRET_KEY),
            "{text}"
        );
    }
    // The PUT's XML error body carries the service's code.
    assert!(
        errs[0].to_string().contains("SignatureDoesNotMatch"),
        "{}",
        errs[0]
    );
    assert!(!good.exists("b.bin").unwrap());
}

/// Port of a listener that was bound and closed again: nothing listens there.
fn closed_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    l.local_addr().unwrap().port()
}

#[test]
fn unreachable_endpoint_fails_with_a_clear_error() {
    let config = S3Config {
        endpoint: Some(format!("http://127.0.0.1:{}", closed_port())),
        path_style: true,
        credentials: TestS3Creds::get(),
        connect_timeout: Duration::from_secs(2),
        attempt_timeout: Duration::from_secs(5),
        operation_timeout: Duration::from_secs(20),
        ..S3Config::default()
    };
    let store = S3Store::with_config("rayfarm-test", "x", &config).unwrap();
    let (put, exists) = within(120, move || {
        (
            store.put("a.bin", b"abc").unwrap_err(),
            store.exists("a.bin").unwrap_err(),
        )
    });
    for err in [put, exists] {
        let text = err.to_string();
        eprintln!("unreachable: {text}");
        assert!(matches!(err, StoreError::S3 { .. }), "{err:?}");
        assert!(
            text.contains("dispatch failure") && text.contains("onnect"),
            "{text}"
        );
    }
}

#[test]
fn silent_server_hits_the_operation_timeout() {
    // Accepts connections and never answers.
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    listener.set_nonblocking(true).unwrap();
    let (stop_tx, stop_rx) = mpsc::channel::<()>();
    let holder = std::thread::spawn(move || {
        let mut held = Vec::new();
        // Bounded: at most 60 s, or until the test says stop.
        for _ in 0..6000 {
            if stop_rx.try_recv().is_ok() {
                break;
            }
            if let Ok((s, _)) = listener.accept() {
                held.push(s);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    });
    let config = S3Config {
        endpoint: Some(format!("http://127.0.0.1:{port}")),
        path_style: true,
        credentials: TestS3Creds::get(),
        connect_timeout: Duration::from_secs(2),
        attempt_timeout: Duration::from_millis(300),
        operation_timeout: Duration::from_secs(2),
        ..S3Config::default()
    };
    let store = S3Store::with_config("rayfarm-test", "x", &config).unwrap();
    let err = within(60, move || store.get("a.bin").unwrap_err());
    let _ = stop_tx.send(());
    holder.join().unwrap();
    let text = err.to_string();
    eprintln!("silent server: {text}");
    assert!(matches!(err, StoreError::S3 { .. }), "{err:?}");
    assert!(
        text.contains("HeadObject") && text.contains("timeout"),
        "{text}"
    );
}

/// Credentials for stores that never reach the test server.
struct TestS3Creds;
impl TestS3Creds {
    fn get() -> Option<StaticCredentials> {
        Some(StaticCredentials {
            access_key_id: TestS3::ACCESS_KEY.into(),
            secret_access_key: TestS3::SECRET_KEY.into(),
            session_token: None,
        })
    }
}

#[tokio::test]
async fn works_inside_a_current_thread_runtime() {
    let server = Server::new("in-rt");
    let store = server.s3().store("rt");
    let data = pattern(40 * MIB, 9); // ranged GET path
    store.put("x.bin", &data).unwrap();
    assert_same(&store.get("x.bin").unwrap(), &data, "x.bin");
    // Dropping the store inside an async context must not panic either.
    drop(store);
}

#[test]
fn works_on_a_multi_thread_runtime_worker() {
    let server = Server::new("in-mt");
    let store = Arc::new(server.s3().store("mt"));
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let s = store.clone();
    let got = rt.block_on(async move {
        tokio::spawn(async move {
            s.put("y.bin", b"from a worker").unwrap();
            s.get("y.bin").unwrap()
        })
        .await
        .unwrap()
    });
    assert_eq!(got.as_slice(), b"from a worker");
    // Last reference dropped on a worker thread.
    rt.block_on(async move { tokio::spawn(async move { drop(store) }).await.unwrap() });
}

#[test]
fn threads_share_one_store() {
    let server = Server::new("threads");
    let store = server.s3().store("th");
    std::thread::scope(|s| {
        for t in 0..4u64 {
            let store = &store;
            s.spawn(move || {
                for i in 0..5u64 {
                    let name = format!("t{t}/b{i}.bin");
                    let data = pattern(1000 + (t * 5 + i) as usize * 777, t * 100 + i);
                    store.put(&name, &data).unwrap();
                    assert_same(&store.get(&name).unwrap(), &data, &name);
                }
            });
        }
    });
    assert_eq!(store.size("t3/b4.bin").unwrap(), 1000 + 19 * 777);
}

#[test]
fn config_from_lookup_reads_the_aws_variables() {
    let server = Server::new("lookup");
    let env = server.s3().env();
    let lookup = |extra: &'static [(&'static str, &'static str)]| {
        let env = env.clone();
        move |k: &str| {
            extra
                .iter()
                .find(|(n, _)| *n == k)
                .map(|(_, v)| v.to_string())
                .or_else(|| env.iter().find(|(n, _)| n == k).map(|(_, v)| v.clone()))
        }
    };
    let c = S3Config::from_lookup(lookup(&[]));
    assert_eq!(c.endpoint.as_deref(), Some(server.s3().endpoint.as_str()));
    assert!(c.path_style);
    assert_eq!(c.region, "us-east-1");
    let creds = c.credentials.as_ref().unwrap();
    assert_eq!(creds.access_key_id, TestS3::ACCESS_KEY);
    assert!(!format!("{c:?}").contains(TestS3::SECRET_KEY));
    // The looked-up configuration reaches the server.
    let store = S3Store::with_config(&server.s3().bucket, "lk", &c).unwrap();
    store.put("m.json", b"{}").unwrap();
    assert_eq!(
        server.s3().store("lk").get("m.json").unwrap().as_slice(),
        b"{}"
    );

    let c = S3Config::from_lookup(lookup(&[
        ("RAYFARM_S3_PATH_STYLE", "0"),
        ("AWS_ENDPOINT_URL_S3", "http://other:9000"),
        ("AWS_REGION", "eu-west-3"),
    ]));
    assert!(!c.path_style);
    assert_eq!(c.endpoint.as_deref(), Some("http://other:9000"));
    assert_eq!(c.region, "eu-west-3");

    let c = S3Config::from_lookup(|_| None);
    assert_eq!(
        (c.region.as_str(), c.endpoint.is_none(), c.path_style),
        ("us-east-1", true, false)
    );
    assert!(c.credentials.is_none());
    let c = S3Config::from_lookup(|k| (k == "RAYFARM_S3_PATH_STYLE").then(|| "1".to_string()));
    assert!(c.path_style);
}

const CHILD_URL_VAR: &str = "RAYFARM_STORE_TEST_CHILD_URL";

#[test]
fn a_child_process_reaches_the_server_through_its_environment() {
    let server = Server::new("child");
    let s3 = server.s3();
    let exe = std::env::current_exe().unwrap();
    let out = std::process::Command::new(exe)
        .args([
            "--exact",
            "s3::tests::child_writes_through_open_store",
            "--ignored",
            "--test-threads=1",
        ])
        .env_remove("AWS_ENDPOINT_URL_S3")
        .env_remove("AWS_SESSION_TOKEN")
        .env_remove("AWS_PROFILE")
        .env_remove("RAYFARM_S3_PATH_STYLE")
        .envs(s3.env())
        .env(CHILD_URL_VAR, s3.url("from-child/manifest.json"))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && stdout.contains("1 passed"),
        "child failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let got = s3.store("from-child").get("manifest.json").unwrap();
    assert_eq!(got.as_slice(), b"written by the child");
}

/// The child half of the test above: configures itself from the process environment only.
#[test]
#[ignore = "run as a child process by a_child_process_reaches_the_server_through_its_environment"]
fn child_writes_through_open_store() {
    let url = std::env::var(CHILD_URL_VAR).expect("run by the parent test");
    let (store_url, name) = split_url(&url).unwrap();
    let store = open_store(&store_url).unwrap();
    store.put(&name, b"written by the child").unwrap();
    assert_eq!(store.size(&name).unwrap(), 20);
}
