//! The `rayfarm-s3` binary as the e2e cluster runs it: serves a directory over S3 to
//! requests signed with its key pair, refuses a wrong secret, rejects bad settings with
//! messages that name them, and exits 0 on SIGTERM.
#![cfg(feature = "test-server")]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use rayfarm_store::{BlobStore, S3Config, S3Store, StaticCredentials, StoreError};

const BIN: &str = env!("CARGO_BIN_EXE_rayfarm-s3");
const ACCESS: &str = "rayfarm-s3-test-access";
const SECRET: &str = "rayfarm-s3-test-secret-0123456789";

/// A fresh directory for one test.
fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("rayfarm-s3-bin-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A port nobody listened on a moment ago.
fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    l.local_addr().unwrap().port()
}

/// The binary with the test's credentials and its stderr in `log`.
fn command(log: &Path) -> Command {
    let mut cmd = Command::new(BIN);
    cmd.env("AWS_ACCESS_KEY_ID", ACCESS)
        .env("AWS_SECRET_ACCESS_KEY", SECRET)
        .env("RUST_LOG", "info")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(log).unwrap());
    cmd
}

/// Waits up to `limit` for the child to exit.
fn wait_timeout(child: &mut Child, limit: Duration) -> Option<ExitStatus> {
    let t = Instant::now();
    while t.elapsed() < limit {
        if let Some(status) = child.try_wait().unwrap() {
            return Some(status);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    None
}

/// A running server; killed on drop if a test failed before stopping it.
struct Server {
    child: Child,
    endpoint: String,
    log: PathBuf,
}

impl Server {
    fn start(dir: &Path, buckets: &[&str]) -> Server {
        let port = free_port();
        let log = dir.join("server.log");
        let mut cmd = command(&log);
        cmd.arg("--listen")
            .arg(format!("127.0.0.1:{port}"))
            .arg("--root")
            .arg(dir.join("data"));
        for b in buckets {
            cmd.arg("--bucket").arg(b);
        }
        let mut child = cmd.spawn().unwrap();
        let t = Instant::now();
        while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
            if let Some(status) = child.try_wait().unwrap() {
                panic!(
                    "rayfarm-s3 exited with {status} before listening:\n{}",
                    std::fs::read_to_string(&log).unwrap_or_default()
                );
            }
            assert!(
                t.elapsed() < Duration::from_secs(30),
                "rayfarm-s3 never listened"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        Server {
            child,
            endpoint: format!("http://127.0.0.1:{port}"),
            log,
        }
    }

    fn store(&self, bucket: &str, prefix: &str, secret: &str) -> S3Store {
        let config = S3Config {
            endpoint: Some(self.endpoint.clone()),
            path_style: true,
            credentials: Some(StaticCredentials {
                access_key_id: ACCESS.to_string(),
                secret_access_key: secret.to_string(),
                session_token: None,
            }),
            ..S3Config::default()
        };
        S3Store::with_config(bucket, prefix, &config).unwrap()
    }

    fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

#[test]
fn serves_signed_requests_refuses_a_wrong_secret_and_stops_on_sigterm() {
    let dir = temp_dir("serve");
    let mut server = Server::start(&dir, &["scenes", "renders"]);
    let log = server.log();
    assert!(
        log.contains("rayfarm-s3 serving") && log.contains("scenes,renders"),
        "start line: {log}"
    );
    // Both buckets exist before any request.
    assert!(dir.join("data/scenes").is_dir() && dir.join("data/renders").is_dir());

    let store = server.store("scenes", "gallery", SECRET);
    store.put("blobs/a.bin", b"hello from the test").unwrap();
    assert_eq!(
        store.get("blobs/a.bin").unwrap().as_slice(),
        b"hello from the test"
    );
    assert!(!store.exists("blobs/missing.bin").unwrap());
    // Objects are plain files under root/bucket/prefix.
    assert_eq!(
        std::fs::read(dir.join("data/scenes/gallery/blobs/a.bin")).unwrap(),
        b"hello from the test"
    );
    // A listing: every object under the prefix, named relative to it, with its size
    // and an ETag that changes with the bytes.
    store.put("scene.pbrt", b"WorldBegin").unwrap();
    let listed = store.list().unwrap();
    let names: Vec<&str> = listed.iter().map(|l| l.name.as_str()).collect();
    assert_eq!(names, ["blobs/a.bin", "scene.pbrt"]);
    assert_eq!(listed[0].size, 19);
    assert!(!listed[0].tag.is_empty());
    store.put("scene.pbrt", b"WorldBegin # changed").unwrap();
    let again = store.list().unwrap();
    assert_eq!(again[0], listed[0]);
    assert_ne!(again[1].tag, listed[1].tag, "the ETag follows the content");
    let renders = server.store("renders", "", SECRET);
    renders.put("out.exr", b"exr").unwrap();
    assert_eq!(renders.get("out.exr").unwrap().as_slice(), b"exr");

    // Same access key, wrong secret: every request is refused, nothing is written.
    let wrong = server.store("scenes", "gallery", "not-the-secret");
    // (A PUT's answer carries the error code; a GET starts with a HEAD, whose 403 has
    // no body.)
    for (err, expect) in [
        (
            wrong.put("blobs/a.bin", b"overwritten").unwrap_err(),
            "SignatureDoesNotMatch",
        ),
        (wrong.get("blobs/a.bin").unwrap_err(), "HTTP 403"),
    ] {
        match &err {
            StoreError::S3 { msg, .. } => assert!(msg.contains(expect), "{err}"),
            other => panic!("expected an S3 error, got {other}"),
        }
    }
    assert_eq!(
        store.get("blobs/a.bin").unwrap().as_slice(),
        b"hello from the test"
    );
    drop((store, renders, wrong));

    let pid = server.child.id().to_string();
    let killed = Command::new("kill").args(["-TERM", &pid]).status().unwrap();
    assert!(killed.success());
    let status = wait_timeout(&mut server.child, Duration::from_secs(20))
        .expect("rayfarm-s3 did not exit within 20 s of SIGTERM");
    assert!(status.success(), "exit status {status}:\n{}", server.log());
    drop(server);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Runs the binary with `args` and environment changes; it must fail at once with a
/// message containing every one of `expect`.
fn fails_with(dir: &Path, args: &[&str], unset: &[&str], expect: &[&str]) {
    let log = dir.join("fail.log");
    let mut cmd = command(&log);
    cmd.args(args);
    for k in unset {
        cmd.env_remove(k);
    }
    let mut child = cmd.spawn().unwrap();
    let status = wait_timeout(&mut child, Duration::from_secs(20)).unwrap_or_else(|| {
        let _ = child.kill();
        panic!("rayfarm-s3 {args:?} kept running");
    });
    let err = std::fs::read_to_string(&log).unwrap();
    assert!(!status.success(), "rayfarm-s3 {args:?} succeeded: {err}");
    for e in expect {
        assert!(
            err.contains(e),
            "rayfarm-s3 {args:?}: expected '{e}' in:\n{err}"
        );
    }
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn bad_settings_fail_with_messages_that_name_them() {
    let dir = temp_dir("bad");
    let root = dir.join("data");
    let root = root.to_str().unwrap();
    let free = format!("127.0.0.1:{}", free_port());
    for var in ["AWS_ACCESS_KEY_ID", "AWS_SECRET_ACCESS_KEY"] {
        fails_with(
            &dir,
            &["--listen", &free, "--root", root],
            &[var],
            &[var, "is not set"],
        );
    }
    fails_with(
        &dir,
        &["--listen", &free, "--root", root, "--bucket", "Bad_Bucket"],
        &[],
        &["invalid bucket name 'Bad_Bucket'"],
    );
    fails_with(
        &dir,
        &["--listen", "localhost:9000", "--root", root],
        &[],
        &["--listen"],
    );
    fails_with(&dir, &["--listen", &free], &[], &["--root"]);
    // A root that is a file.
    std::fs::write(dir.join("file"), b"").unwrap();
    fails_with(
        &dir,
        &[
            "--listen",
            &free,
            "--root",
            dir.join("file").to_str().unwrap(),
        ],
        &[],
        &["setting up the store in", "file"],
    );
    // A port already taken.
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let taken = listener.local_addr().unwrap().to_string();
    fails_with(
        &dir,
        &["--listen", &taken, "--root", root],
        &[],
        &["cannot listen on", &taken],
    );
    drop(listener);
    std::fs::remove_dir_all(&dir).unwrap();
}
