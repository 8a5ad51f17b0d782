//! S3 servers for tests and for the e2e cluster (feature `test-server`).
//!
//! Tests of this crate and of programs that use it (e.g. `rayfarm prepare --out
//! s3://...` run as a child process) need a real S3 API with real SigV4 checking, without
//! Docker or network access. [`TestS3`] serves `s3s-fs` (objects stored as files under a
//! directory) on `127.0.0.1:<free port>` from a background thread with its own runtime.
//! It records every authenticated request ([`TestS3::requests`]) and can fail chosen
//! ones ([`TestS3::fail_requests`]), so tests can check how a client splits large blobs
//! and how it handles a failure in the middle of an upload.
//!
//! [`FsServer`] is the same server without the test hooks, for callers that bring their
//! own runtime and listener: the `rayfarm-s3` binary serves a directory with it in the
//! e2e cluster, where it stands in for MinIO.

use std::future::Future;
use std::io;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::pin::Pin;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use hyper_util::rt::{TokioExecutor, TokioIo};
use hyper_util::server::conn::auto::Builder as ConnBuilder;
use s3s::S3Result;
use s3s::access::{S3Access, S3AccessContext};
use s3s::auth::SimpleAuth;
use s3s::service::{S3Service, S3ServiceBuilder};

use super::s3::{S3Config, S3Store, StaticCredentials};

/// Why an [`FsServer`] could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    /// A bucket name that S3 does not allow (3-63 characters of lowercase letters,
    /// digits, `.` and `-`, starting and ending with a letter or digit, not an IP
    /// address): it would not be a safe directory name either.
    #[error(
        "invalid bucket name '{0}': S3 bucket names are 3-63 characters of lowercase \
         letters, digits, '.' and '-', starting and ending with a letter or digit"
    )]
    InvalidBucket(String),
    /// The root or a bucket directory cannot be created or opened.
    #[error("{path}: {source}")]
    Io {
        /// The directory.
        path: PathBuf,
        /// The file-system error.
        #[source]
        source: io::Error,
    },
}

/// An S3-compatible server for a directory: each bucket is a subdirectory of the root
/// and each object a file (`s3s-fs`), and only requests signed (SigV4) with the one
/// access key and secret it was built with are served.
pub struct FsServer {
    service: S3Service,
}

impl FsServer {
    /// A server for the buckets under `root`, creating `root` and each of `buckets` that
    /// is missing (existing buckets and their objects are kept; buckets created later
    /// through the API are served too).
    pub fn new<'a>(
        root: &Path,
        buckets: impl IntoIterator<Item = &'a str>,
        access_key: &str,
        secret_key: &str,
    ) -> Result<FsServer, ServerError> {
        Self::build(root, buckets, access_key, secret_key, None)
    }

    /// [`FsServer::new`] with an optional access hook replacing s3s's default rule.
    fn build<'a>(
        root: &Path,
        buckets: impl IntoIterator<Item = &'a str>,
        access_key: &str,
        secret_key: &str,
        access: Option<Recorder>,
    ) -> Result<FsServer, ServerError> {
        let io_err = |path: &Path| {
            let path = path.to_path_buf();
            move |source| ServerError::Io { path, source }
        };
        std::fs::create_dir_all(root).map_err(io_err(root))?;
        for bucket in buckets {
            if !s3s::path::check_bucket_name(bucket) {
                return Err(ServerError::InvalidBucket(bucket.to_string()));
            }
            let dir = root.join(bucket);
            std::fs::create_dir_all(&dir).map_err(io_err(&dir))?;
        }
        let fs = s3s_fs::FileSystem::new(root).map_err(|e| ServerError::Io {
            path: root.to_path_buf(),
            source: io::Error::other(format!("{e:?}")),
        })?;
        let mut b = S3ServiceBuilder::new(fs);
        b.set_auth(SimpleAuth::from_single(access_key, secret_key));
        if let Some(access) = access {
            b.set_access(access);
        }
        Ok(FsServer { service: b.build() })
    }

    /// Accepts connections on `listener` until `shutdown` completes, serving each on its
    /// own task (HTTP/1.1 or HTTP/2). Connections still open when it returns keep being
    /// served until the runtime drops their tasks.
    pub async fn serve(
        self,
        listener: tokio::net::TcpListener,
        shutdown: impl Future<Output = ()>,
    ) {
        let http = ConnBuilder::new(TokioExecutor::new());
        let mut shutdown = std::pin::pin!(shutdown);
        loop {
            tokio::select! {
                accepted = listener.accept() => match accepted {
                    Ok((socket, _)) => {
                        let conn = http
                            .serve_connection(TokioIo::new(socket), self.service.clone())
                            .into_owned();
                        tokio::spawn(async move {
                            let _ = conn.await;
                        });
                    }
                    Err(e) => {
                        // Out of file descriptors and the like: wait instead of spinning.
                        tracing::warn!("S3 server: accept failed: {e}");
                        tokio::time::sleep(Duration::from_millis(10)).await;
                    }
                },
                () = &mut shutdown => break,
            }
        }
    }
}

/// A running in-process S3 server with one bucket; dropping it stops the server.
pub struct TestS3 {
    /// `http://127.0.0.1:<port>`.
    pub endpoint: String,
    /// The bucket created at start ([`TestS3::BUCKET`]).
    pub bucket: String,
    /// Access key id the server accepts.
    pub access_key: String,
    /// Secret key the server checks signatures with.
    pub secret_key: String,
    /// Directory holding the bucket's files.
    pub root: PathBuf,
    shared: Arc<Shared>,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl TestS3 {
    /// Name of the bucket every test server has.
    pub const BUCKET: &'static str = "rayfarm-test";
    /// The fixed access key id.
    pub const ACCESS_KEY: &'static str = "rayfarm-test-access";
    /// The fixed secret key.
    pub const SECRET_KEY: &'static str = "rayfarm-test-secret-0123456789abcdef";

    /// Starts a server storing objects under `root_dir` (created if missing) with the
    /// bucket [`TestS3::BUCKET`] already present.
    ///
    /// # Panics
    /// When the directory, the listening socket or the server thread cannot be set up:
    /// this is test support, and a test cannot go on without its server.
    pub fn start(root_dir: &Path) -> TestS3 {
        let bucket = Self::BUCKET.to_string();
        let shared = Arc::new(Shared::default());
        let server = FsServer::build(
            root_dir,
            [bucket.as_str()],
            Self::ACCESS_KEY,
            Self::SECRET_KEY,
            Some(Recorder(shared.clone())),
        )
        .unwrap_or_else(|e| panic!("TestS3: {e}"));
        let listener = std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.set_nonblocking(true).map(|()| l))
            .unwrap_or_else(|e| panic!("TestS3: cannot listen on 127.0.0.1: {e}"));
        let addr: SocketAddr = listener
            .local_addr()
            .unwrap_or_else(|e| panic!("TestS3: local address: {e}"));
        let (stop_tx, stop_rx) = tokio::sync::oneshot::channel();
        let thread = std::thread::Builder::new()
            .name("rayfarm-test-s3".into())
            .spawn(move || {
                let rt = tokio::runtime::Builder::new_multi_thread()
                    .worker_threads(2)
                    .thread_name("rayfarm-test-s3-worker")
                    .enable_all()
                    .build()
                    .unwrap_or_else(|e| panic!("TestS3: runtime: {e}"));
                rt.block_on(async move {
                    match tokio::net::TcpListener::from_std(listener) {
                        Ok(listener) => {
                            let stop = async move {
                                let _ = stop_rx.await;
                            };
                            server.serve(listener, stop).await;
                        }
                        Err(e) => tracing::error!("TestS3: cannot register the listener: {e}"),
                    }
                });
                // Drops open connections; waits briefly for in-flight file operations.
                rt.shutdown_timeout(Duration::from_secs(5));
            })
            .unwrap_or_else(|e| panic!("TestS3: cannot spawn the server thread: {e}"));
        TestS3 {
            endpoint: format!("http://{addr}"),
            bucket,
            access_key: Self::ACCESS_KEY.to_string(),
            secret_key: Self::SECRET_KEY.to_string(),
            root: root_dir.to_path_buf(),
            shared,
            stop: Some(stop_tx),
            thread: Some(thread),
        }
    }

    /// Environment variables that make a child process's [`crate::open_store`] (via
    /// [`S3Config::from_env`]) talk to this server.
    pub fn env(&self) -> Vec<(String, String)> {
        [
            ("AWS_ENDPOINT_URL", self.endpoint.as_str()),
            ("AWS_ACCESS_KEY_ID", self.access_key.as_str()),
            ("AWS_SECRET_ACCESS_KEY", self.secret_key.as_str()),
            ("AWS_REGION", "us-east-1"),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect()
    }

    /// The configuration [`TestS3::env`] describes, for in-process stores.
    pub fn config(&self) -> S3Config {
        S3Config {
            endpoint: Some(self.endpoint.clone()),
            path_style: true,
            credentials: Some(StaticCredentials {
                access_key_id: self.access_key.clone(),
                secret_access_key: self.secret_key.clone(),
                session_token: None,
            }),
            ..S3Config::default()
        }
    }

    /// The authenticated requests served so far, oldest first.
    pub fn requests(&self) -> Vec<RequestRecord> {
        lock(&self.shared.log).clone()
    }

    /// Forgets the recorded requests.
    pub fn clear_requests(&self) {
        lock(&self.shared.log).clear();
    }

    /// From now on, answers requests of operation `op` (e.g. `"UploadPart"`) whose query
    /// string contains `query_contains` (e.g. `"partNumber=2&"`, or `""` for all) with a
    /// non-retryable `InvalidRequest` error whose message says "injected fault". The
    /// answer comes before the request body is read, so a client still sending a large
    /// body may see a reset connection instead (and retry, meeting the fault again).
    pub fn fail_requests(&self, op: &str, query_contains: &str) {
        lock(&self.shared.faults).push((op.to_string(), query_contains.to_string()));
    }

    /// Removes all faults set with [`TestS3::fail_requests`].
    pub fn clear_faults(&self) {
        lock(&self.shared.faults).clear();
    }

    /// `s3://<bucket>/<prefix>`, the URL a CLI would be given.
    pub fn url(&self, prefix: &str) -> String {
        match prefix.trim_matches('/') {
            "" => format!("s3://{}", self.bucket),
            p => format!("s3://{}/{p}", self.bucket),
        }
    }

    /// An in-process store on this server under `prefix`.
    ///
    /// # Panics
    /// If the store cannot be built (only when no runtime can be created).
    pub fn store(&self, prefix: &str) -> S3Store {
        S3Store::with_config(&self.bucket, prefix, &self.config())
            .unwrap_or_else(|e| panic!("TestS3: store: {e}"))
    }
}

impl Drop for TestS3 {
    fn drop(&mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// One request as the server saw it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RequestRecord {
    /// S3 operation name, e.g. `GetObject`, `UploadPart`.
    pub op: String,
    /// Request path (`/bucket/key`).
    pub path: String,
    /// Query string, empty if none.
    pub query: String,
    /// The `Range` header, if any.
    pub range: Option<String>,
}

/// State shared between the server's access hook and the [`TestS3`] handle.
#[derive(Default)]
struct Shared {
    log: Mutex<Vec<RequestRecord>>,
    faults: Mutex<Vec<(String, String)>>,
}

/// Locks ignoring poisoning: a panicking test thread must not break the server.
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// s3s access hook: records each request, applies injected faults, and otherwise keeps
/// s3s's default rule (signed requests only).
struct Recorder(Arc<Shared>);

impl Recorder {
    fn decide(&self, cx: &S3AccessContext<'_>) -> S3Result<()> {
        if cx.credentials().is_none() {
            return Err(s3s::s3_error!(AccessDenied, "Signature is required"));
        }
        let record = RequestRecord {
            op: cx.s3_op().name().to_string(),
            path: cx.uri().path().to_string(),
            query: cx.uri().query().unwrap_or("").to_string(),
            range: cx
                .headers()
                .get("range")
                .and_then(|v| v.to_str().ok())
                .map(str::to_string),
        };
        let fail = lock(&self.0.faults)
            .iter()
            .any(|(op, q)| *op == record.op && record.query.contains(q.as_str()));
        lock(&self.0.log).push(record);
        if fail {
            return Err(s3s::s3_error!(InvalidRequest, "injected fault"));
        }
        Ok(())
    }
}

// Written out as `#[async_trait]` expands it (the macro crate is not a dependency here).
impl S3Access for Recorder {
    fn check<'life0, 'life1, 'life2, 'async_trait>(
        &'life0 self,
        cx: &'life1 mut S3AccessContext<'life2>,
    ) -> Pin<Box<dyn Future<Output = S3Result<()>> + Send + 'async_trait>>
    where
        'life0: 'async_trait,
        'life1: 'async_trait,
        'life2: 'async_trait,
        Self: 'async_trait,
    {
        let result = self.decide(cx);
        Box::pin(std::future::ready(result))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::BlobStore;

    #[test]
    fn serves_signed_requests_and_stops_on_drop() {
        let dir = std::env::temp_dir().join(format!("rayfarm-testserver-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let server = TestS3::start(&dir);
        assert!(server.endpoint.starts_with("http://127.0.0.1:"));
        let env = server.env();
        let keys: Vec<&str> = env.iter().map(|(k, _)| k.as_str()).collect();
        assert_eq!(
            keys,
            [
                "AWS_ENDPOINT_URL",
                "AWS_ACCESS_KEY_ID",
                "AWS_SECRET_ACCESS_KEY",
                "AWS_REGION"
            ]
        );
        let store = server.store("ts");
        store.put("hello.txt", b"hello").unwrap();
        // s3s-fs keeps objects as plain files: bucket/prefix/name.
        let file = dir.join(TestS3::BUCKET).join("ts/hello.txt");
        assert_eq!(std::fs::read(&file).unwrap(), b"hello");
        let addr = server.endpoint.trim_start_matches("http://").to_string();
        drop(server);
        // The port no longer accepts connections.
        assert!(std::net::TcpStream::connect(&addr).is_err());
        drop(store);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
