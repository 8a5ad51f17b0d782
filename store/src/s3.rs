//! Blob store in an S3 bucket (AWS or any S3-compatible server such as MinIO).
//!
//! # Runtime
//! The AWS SDK is async; [`BlobStore`] is synchronous. Each [`S3Store`] owns a small
//! multi-thread tokio runtime (2 workers). A call spawns its request future onto that
//! runtime with `Runtime::spawn` and the calling thread waits for the result on a
//! `std::sync::mpsc` channel. Neither step uses `Runtime::block_on`, `Handle::block_on`
//! or `block_in_place`, so a call works from a plain thread and does not panic from inside
//! another tokio runtime (it blocks that thread while it waits, like any synchronous I/O;
//! async callers should use `spawn_blocking`). Dropping the store uses
//! `Runtime::shutdown_background`, which is also safe inside an async context.
//!
//! # Large blobs
//! Blobs above 64 MiB are uploaded as multipart uploads of 16 MiB parts, at most 8 in
//! flight; the calling thread copies the parts into owned buffers while earlier parts
//! upload, so memory stays bounded. Any failure aborts the upload. Blobs above 32 MiB are
//! read as parallel ranged GETs (HEAD for the size, then at most 8 concurrent 16 MiB
//! `Range` requests written straight into one [`AlignedBytes`]).

use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::mpsc as std_mpsc;
use std::task::{Context, Poll};
use std::time::Instant;

use aws_sdk_s3::Client;
use aws_sdk_s3::config::timeout::TimeoutConfig;
use aws_sdk_s3::config::{BehaviorVersion, Credentials, Region, retry::RetryConfig};
use aws_sdk_s3::error::{ProvideErrorMetadata, SdkError};
use aws_sdk_s3::primitives::ByteStream;
use aws_sdk_s3::types::{CompletedMultipartUpload, CompletedPart};
use bytes::Bytes;
use futures::{SinkExt, StreamExt};

use super::{AlignedBytes, BlobStore, Listed, StoreError, check_bucket, check_name};

mod config;
pub use config::{S3Config, StaticCredentials};

const MIB: usize = 1024 * 1024;

/// Sizes that decide how blobs are split; constants in production, smaller in tests.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Tuning {
    /// Blobs larger than this use a multipart upload.
    pub multipart_threshold: usize,
    /// Multipart part size (grown when a blob would need more than 10 000 parts).
    pub part_size: usize,
    /// Blobs larger than this are read with ranged GETs.
    pub ranged_get_threshold: u64,
    /// Bytes per ranged GET.
    pub range_size: u64,
    /// Concurrent part uploads or ranged GETs.
    pub max_in_flight: usize,
}

impl Default for Tuning {
    fn default() -> Self {
        Self {
            multipart_threshold: 64 * MIB,
            part_size: 16 * MIB,
            ranged_get_threshold: 32 * MIB as u64,
            range_size: 16 * MIB as u64,
            max_in_flight: 8,
        }
    }
}

/// What the async request code needs; shared by all requests of one store.
struct Ctx {
    client: Client,
    bucket: String,
    location: String,
    /// The configured endpoint or a description of AWS's, for transport errors.
    endpoint: String,
    tuning: Tuning,
}

impl Ctx {
    fn s3_err(&self, name: &str, msg: impl Into<String>) -> StoreError {
        StoreError::S3 {
            name: name.to_string(),
            location: self.location.clone(),
            msg: msg.into(),
        }
    }

    fn sdk_err<E>(&self, name: &str, op: &str, err: &SdkError<E>) -> StoreError
    where
        E: ProvideErrorMetadata + std::error::Error + 'static,
    {
        self.s3_err(name, sdk_msg(op, err, &self.endpoint))
    }

    fn not_found(&self, name: &str) -> StoreError {
        StoreError::NotFound {
            name: name.to_string(),
            location: self.location.clone(),
        }
    }
}

/// A blob store in `s3://bucket/prefix`: blob `a/b.bin` is the object `prefix/a/b.bin`.
/// See the module docs for how the synchronous calls run and how large blobs are moved.
pub struct S3Store {
    ctx: Arc<Ctx>,
    prefix: String,
    /// `Some` until `drop`; taken there to shut down without blocking.
    rt: Option<tokio::runtime::Runtime>,
}

impl std::fmt::Debug for S3Store {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "S3Store({})", self.ctx.location)
    }
}

impl S3Store {
    /// A store for `s3://bucket/prefix` configured from the AWS environment.
    pub fn new(bucket: &str, prefix: &str) -> Result<Self, StoreError> {
        Self::with_config(bucket, prefix, &S3Config::from_env())
    }

    /// A store for `s3://bucket/prefix` with an explicit configuration. No request is
    /// made: a wrong endpoint or credentials show up on the first operation.
    pub fn with_config(bucket: &str, prefix: &str, config: &S3Config) -> Result<Self, StoreError> {
        let prefix = prefix.trim_matches('/').to_string();
        let location = if prefix.is_empty() {
            format!("s3://{bucket}")
        } else {
            format!("s3://{bucket}/{prefix}")
        };
        check_bucket(bucket).map_err(|msg| StoreError::InvalidUrl {
            url: location.clone(),
            msg,
        })?;
        if !prefix.is_empty() {
            check_name(&prefix, &location)?;
        }
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .thread_name("rayfarm-store-s3")
            .enable_all()
            .build()
            .map_err(|source| StoreError::Io {
                name: String::new(),
                location: location.clone(),
                source,
            })?;
        let endpoint = config
            .endpoint
            .clone()
            .unwrap_or_else(|| format!("AWS S3 in {}", config.region));
        let config = config.clone();
        // Config loading may read profile files: do it on the store's runtime too.
        let (tx, rx) = std_mpsc::sync_channel(1);
        rt.spawn(async move {
            let _ = tx.send(build_client(&config).await);
        });
        let client = rx.recv().map_err(|_| StoreError::S3 {
            name: String::new(),
            location: location.clone(),
            msg: "the SDK configuration task ended without a result".into(),
        })?;
        Ok(Self {
            ctx: Arc::new(Ctx {
                client,
                bucket: bucket.to_string(),
                location,
                endpoint,
                tuning: Tuning::default(),
            }),
            prefix,
            rt: Some(rt),
        })
    }

    /// Replaces the split sizes (tests use small ones to exercise the large-blob paths).
    #[cfg(test)]
    pub(crate) fn with_tuning(mut self, tuning: Tuning) -> Self {
        let ctx = Arc::get_mut(&mut self.ctx).expect("store not shared yet");
        ctx.tuning = tuning;
        self
    }

    /// The object's ETag, to tell tests whether an upload was multipart (`"…-N"`).
    #[cfg(test)]
    pub(crate) fn etag(&self, name: &str) -> Result<String, StoreError> {
        let key = self.key(name)?;
        let ctx = self.ctx.clone();
        let owned = name.to_string();
        self.run(name, async move {
            let head = head(&ctx, &owned, &key).await?;
            head.and_then(|h| h.etag)
                .ok_or_else(|| ctx.not_found(&owned))
        })
    }

    fn key(&self, name: &str) -> Result<String, StoreError> {
        check_name(name, &self.ctx.location)?;
        Ok(if self.prefix.is_empty() {
            name.to_string()
        } else {
            format!("{}/{name}", self.prefix)
        })
    }

    fn runtime(&self) -> &tokio::runtime::Runtime {
        self.rt.as_ref().expect("runtime present until drop")
    }

    /// Runs `fut` on the store's runtime and waits for it on this thread (see the module
    /// docs: no `block_on`, so this is allowed inside another runtime).
    fn run<T: Send + 'static>(
        &self,
        name: &str,
        fut: impl Future<Output = Result<T, StoreError>> + Send + 'static,
    ) -> Result<T, StoreError> {
        let (tx, rx) = std_mpsc::sync_channel(1);
        self.runtime().spawn(async move {
            let _ = tx.send(fut.await);
        });
        self.wait(name, rx)
    }

    fn wait<T>(
        &self,
        name: &str,
        rx: std_mpsc::Receiver<Result<T, StoreError>>,
    ) -> Result<T, StoreError> {
        rx.recv().unwrap_or_else(|_| {
            Err(self.ctx.s3_err(
                name,
                "the request task ended without a result (it panicked or the runtime stopped)",
            ))
        })
    }

    /// Multipart upload: the async side creates the upload and uploads parts as they
    /// arrive; this thread copies parts into owned buffers, at most a few ahead.
    fn put_multipart(&self, name: &str, key: String, data: &[u8]) -> Result<(), StoreError> {
        let tuning = self.ctx.tuning;
        // S3 allows at most 10 000 parts.
        let part_size = tuning.part_size.max(data.len().div_ceil(10_000));
        let n_parts = data.len().div_ceil(part_size);
        let (mut part_tx, part_rx) = futures::channel::mpsc::channel::<(i32, Bytes)>(1);
        let (done_tx, done_rx) = std_mpsc::sync_channel(1);
        let ctx = self.ctx.clone();
        let owned_name = name.to_string();
        let total = data.len() as u64;
        self.runtime().spawn(async move {
            let r = multipart_upload(ctx, owned_name, key, part_rx, n_parts, total).await;
            let _ = done_tx.send(r);
        });
        for (i, chunk) in data.chunks(part_size).enumerate() {
            let part = (i as i32 + 1, Bytes::copy_from_slice(chunk));
            // `futures`' executor, not tokio's: no nested-runtime panic. An error means
            // the upload already failed; its result explains why.
            if futures::executor::block_on(part_tx.send(part)).is_err() {
                break;
            }
        }
        drop(part_tx);
        self.wait(name, done_rx)
    }
}

impl Drop for S3Store {
    fn drop(&mut self) {
        if let Some(rt) = self.rt.take() {
            rt.shutdown_background();
        }
    }
}

impl BlobStore for S3Store {
    fn put(&self, name: &str, data: &[u8]) -> Result<(), StoreError> {
        let key = self.key(name)?;
        let start = Instant::now();
        if data.len() > self.ctx.tuning.multipart_threshold {
            self.put_multipart(name, key, data)?;
        } else {
            let ctx = self.ctx.clone();
            let body = Bytes::copy_from_slice(data);
            let owned = name.to_string();
            self.run(
                name,
                async move { put_single(&ctx, &owned, &key, body).await },
            )?;
        }
        tracing::debug!(name, bytes = data.len(), location = %self.ctx.location,
            secs = start.elapsed().as_secs_f64(), "s3 put");
        Ok(())
    }

    fn get(&self, name: &str) -> Result<AlignedBytes, StoreError> {
        let key = self.key(name)?;
        let ctx = self.ctx.clone();
        let owned = name.to_string();
        let start = Instant::now();
        let buf = self.run(name, async move { get_object(&ctx, &owned, &key).await })?;
        tracing::debug!(name, bytes = buf.len(), location = %self.ctx.location,
            secs = start.elapsed().as_secs_f64(), "s3 get");
        Ok(buf)
    }

    fn exists(&self, name: &str) -> Result<bool, StoreError> {
        let key = self.key(name)?;
        let ctx = self.ctx.clone();
        let owned = name.to_string();
        self.run(name, async move {
            Ok(head(&ctx, &owned, &key).await?.is_some())
        })
    }

    fn size(&self, name: &str) -> Result<u64, StoreError> {
        let key = self.key(name)?;
        let ctx = self.ctx.clone();
        let owned = name.to_string();
        self.run(name, async move {
            match head(&ctx, &owned, &key).await? {
                Some(h) => Ok(h.size),
                None => Err(ctx.not_found(&owned)),
            }
        })
    }

    fn location(&self) -> String {
        self.ctx.location.clone()
    }

    fn list(&self) -> Result<Vec<Listed>, StoreError> {
        let ctx = self.ctx.clone();
        let prefix = if self.prefix.is_empty() {
            String::new()
        } else {
            format!("{}/", self.prefix)
        };
        self.run("", async move { list_objects(&ctx, &prefix).await })
    }
}

/// Builds the SDK client: standard retries, the configured timeouts, and path-style
/// addressing and endpoint as configured.
async fn build_client(config: &S3Config) -> Client {
    let timeouts = TimeoutConfig::builder()
        .connect_timeout(config.connect_timeout)
        .operation_attempt_timeout(config.attempt_timeout)
        .operation_timeout(config.operation_timeout)
        .build();
    let mut loader = aws_config::defaults(BehaviorVersion::latest())
        .region(Region::new(config.region.clone()))
        .retry_config(RetryConfig::standard())
        .timeout_config(timeouts);
    if let Some(c) = &config.credentials {
        loader = loader.credentials_provider(Credentials::new(
            c.access_key_id.clone(),
            c.secret_access_key.clone(),
            c.session_token.clone(),
            None,
            "rayfarm-static",
        ));
    }
    let sdk = loader.load().await;
    let mut s3 = aws_sdk_s3::config::Builder::from(&sdk).force_path_style(config.path_style);
    if let Some(ep) = &config.endpoint {
        s3 = s3.endpoint_url(ep.clone());
    }
    Client::from_conf(s3.build())
}

/// Describes an SDK error by the service's code and message, or by the transport error
/// chain and the endpoint it tried, naming the operation. Credentials never appear in SDK
/// errors.
fn sdk_msg<E>(op: &str, err: &SdkError<E>, endpoint: &str) -> String
where
    E: ProvideErrorMetadata + std::error::Error + 'static,
{
    match err {
        SdkError::ServiceError(se) => {
            let status = se.raw().status().as_u16();
            let code = se.err().code().unwrap_or("no error code");
            let mut msg = format!("{op}: {code} (HTTP {status})");
            if let Some(m) = se.err().message().filter(|m| !m.is_empty()) {
                msg.push_str(": ");
                msg.push_str(m);
            }
            if status == 403 {
                msg.push_str(
                    " [access denied: check AWS_ACCESS_KEY_ID / AWS_SECRET_ACCESS_KEY and the bucket policy]",
                );
            }
            msg
        }
        other => format!("{op}: {} [endpoint {endpoint}]", error_chain(other)),
    }
}

/// An error and its sources as one line, skipping sources that repeat their parent.
fn error_chain(err: &(dyn std::error::Error + 'static)) -> String {
    let mut out = err.to_string();
    let mut last = out.clone();
    let mut source = err.source();
    while let Some(e) = source {
        let text = e.to_string();
        if !last.contains(&text) {
            out.push_str(": ");
            out.push_str(&text);
        }
        last = text;
        source = e.source();
    }
    out
}

/// HTTP status of a service error, if the server answered.
fn status_of<E>(err: &SdkError<E>) -> Option<u16> {
    err.raw_response().map(|r| r.status().as_u16())
}

/// Size and ETag from a HEAD.
struct Head {
    size: u64,
    etag: Option<String>,
}

/// Every object under `prefix` (ListObjectsV2, page by page), named relative to it. A
/// server whose listing has no ETags (s3s-fs, which stands in for MinIO in the tests) is
/// asked for each object's with a HEAD.
async fn list_objects(ctx: &Ctx, prefix: &str) -> Result<Vec<Listed>, StoreError> {
    let mut out = Vec::new();
    let mut token: Option<String> = None;
    loop {
        let page = ctx
            .client
            .list_objects_v2()
            .bucket(&ctx.bucket)
            .prefix(prefix)
            .set_continuation_token(token.take())
            .send()
            .await
            .map_err(|e| ctx.sdk_err("", "ListObjectsV2", &e))?;
        for o in page.contents() {
            let Some(key) = o.key() else { continue };
            let Some(name) = key.strip_prefix(prefix) else {
                continue;
            };
            if name.is_empty() || name.ends_with('/') {
                continue;
            }
            out.push(Listed {
                name: name.to_string(),
                size: o.size().and_then(|s| u64::try_from(s).ok()).unwrap_or(0),
                tag: o.e_tag().unwrap_or_default().trim_matches('"').to_string(),
            });
        }
        match page.next_continuation_token() {
            Some(t) if page.is_truncated() == Some(true) => token = Some(t.to_string()),
            _ => break,
        }
    }
    for l in out.iter_mut().filter(|l| l.tag.is_empty()) {
        let key = format!("{prefix}{}", l.name);
        if let Some(h) = head(ctx, &l.name, &key).await? {
            l.tag = h.etag.unwrap_or_default().trim_matches('"').to_string();
        }
    }
    out.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(out)
}

/// HEAD of an object; `Ok(None)` when it does not exist.
async fn head(ctx: &Ctx, name: &str, key: &str) -> Result<Option<Head>, StoreError> {
    let r = ctx
        .client
        .head_object()
        .bucket(&ctx.bucket)
        .key(key)
        .send()
        .await;
    match r {
        Ok(out) => {
            let size = out.content_length().ok_or_else(|| {
                ctx.s3_err(name, "HeadObject: the response has no Content-Length")
            })?;
            let size = u64::try_from(size)
                .map_err(|_| ctx.s3_err(name, format!("HeadObject: negative size {size}")))?;
            Ok(Some(Head {
                size,
                etag: out.e_tag().map(str::to_string),
            }))
        }
        Err(e)
            if e.as_service_error().is_some_and(|s| s.is_not_found())
                || status_of(&e) == Some(404) =>
        {
            Ok(None)
        }
        Err(e) => Err(ctx.sdk_err(name, "HeadObject", &e)),
    }
}

/// One PutObject.
async fn put_single(ctx: &Ctx, name: &str, key: &str, body: Bytes) -> Result<(), StoreError> {
    let len = body.len() as i64;
    ctx.client
        .put_object()
        .bucket(&ctx.bucket)
        .key(key)
        .content_length(len)
        .body(ByteStream::from(body))
        .send()
        .await
        .map_err(|e| ctx.sdk_err(name, "PutObject", &e))?;
    Ok(())
}

/// A spawned task that is cancelled when dropped, so a failed multipart upload does not
/// leave part uploads running behind the abort.
struct AbortOnDrop<T>(tokio::task::JoinHandle<T>);

impl<T> Drop for AbortOnDrop<T> {
    fn drop(&mut self) {
        self.0.abort();
    }
}

impl<T> Future for AbortOnDrop<T> {
    type Output = Result<T, tokio::task::JoinError>;
    fn poll(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Self::Output> {
        Pin::new(&mut self.0).poll(cx)
    }
}

/// Creates a multipart upload, uploads the parts arriving on `parts` (each in its own
/// task, `max_in_flight` at a time), completes it, and aborts it on any failure.
async fn multipart_upload(
    ctx: Arc<Ctx>,
    name: String,
    key: String,
    parts: futures::channel::mpsc::Receiver<(i32, Bytes)>,
    n_parts: usize,
    total: u64,
) -> Result<(), StoreError> {
    let created = ctx
        .client
        .create_multipart_upload()
        .bucket(&ctx.bucket)
        .key(&key)
        .send()
        .await
        .map_err(|e| ctx.sdk_err(&name, "CreateMultipartUpload", &e))?;
    let upload_id = created
        .upload_id()
        .ok_or_else(|| ctx.s3_err(&name, "CreateMultipartUpload returned no upload id"))?
        .to_string();
    let result = upload_and_complete(&ctx, &name, &key, &upload_id, parts, n_parts, total).await;
    if let Err(err) = result {
        let abort = ctx
            .client
            .abort_multipart_upload()
            .bucket(&ctx.bucket)
            .key(&key)
            .upload_id(&upload_id)
            .send()
            .await;
        if let Err(e) = abort {
            tracing::warn!(name, upload_id, error = %sdk_msg("AbortMultipartUpload", &e, &ctx.endpoint),
                "could not abort a failed multipart upload");
        }
        return Err(err);
    }
    Ok(())
}

async fn upload_and_complete(
    ctx: &Arc<Ctx>,
    name: &str,
    key: &str,
    upload_id: &str,
    parts: futures::channel::mpsc::Receiver<(i32, Bytes)>,
    n_parts: usize,
    total: u64,
) -> Result<(), StoreError> {
    let mut completed: Vec<CompletedPart> = Vec::with_capacity(n_parts);
    let mut uploaded: u64 = 0;
    {
        let uploads = parts
            .map(|(number, body)| {
                let (ctx, name, key, id) = (
                    ctx.clone(),
                    name.to_string(),
                    key.to_string(),
                    upload_id.to_string(),
                );
                let len = body.len() as u64;
                let task = tokio::spawn(async move {
                    let out = ctx
                        .client
                        .upload_part()
                        .bucket(&ctx.bucket)
                        .key(&key)
                        .upload_id(&id)
                        .part_number(number)
                        .content_length(len as i64)
                        .body(ByteStream::from(body))
                        .send()
                        .await
                        .map_err(|e| ctx.sdk_err(&name, &format!("UploadPart {number}"), &e))?;
                    let etag = out.e_tag().ok_or_else(|| {
                        ctx.s3_err(&name, format!("UploadPart {number} returned no ETag"))
                    })?;
                    Ok::<_, StoreError>((
                        CompletedPart::builder()
                            .part_number(number)
                            .e_tag(etag)
                            .build(),
                        len,
                    ))
                });
                AbortOnDrop(task)
            })
            .buffer_unordered(ctx.tuning.max_in_flight.max(1));
        futures::pin_mut!(uploads);
        while let Some(joined) = uploads.next().await {
            let (part, len) =
                joined.map_err(|e| ctx.s3_err(name, format!("part upload task failed: {e}")))??;
            uploaded += len;
            completed.push(part);
        }
    }
    if completed.len() != n_parts || uploaded != total {
        return Err(ctx.s3_err(
            name,
            format!(
                "multipart upload got {} of {n_parts} parts ({uploaded} of {total} bytes)",
                completed.len()
            ),
        ));
    }
    completed.sort_by_key(|p| p.part_number());
    ctx.client
        .complete_multipart_upload()
        .bucket(&ctx.bucket)
        .key(key)
        .upload_id(upload_id)
        .multipart_upload(
            CompletedMultipartUpload::builder()
                .set_parts(Some(completed))
                .build(),
        )
        .send()
        .await
        .map_err(|e| ctx.sdk_err(name, "CompleteMultipartUpload", &e))?;
    Ok(())
}

/// Reads a whole object: HEAD for size and ETag, then one GET or parallel ranged GETs,
/// all pinned to the ETag. If the object is replaced meanwhile (412), starts once more.
async fn get_object(ctx: &Ctx, name: &str, key: &str) -> Result<AlignedBytes, StoreError> {
    let mut tries_left = 2;
    loop {
        tries_left -= 1;
        let Some(h) = head(ctx, name, key).await? else {
            return Err(ctx.not_found(name));
        };
        match read_object(ctx, name, key, &h).await {
            Err(ReadError::Changed(_)) if tries_left > 0 => continue,
            Err(ReadError::Changed(e) | ReadError::Other(e)) => return Err(e),
            Ok(buf) => return Ok(buf),
        }
    }
}

/// A read failure; `Changed` when the object was replaced between HEAD and GET.
enum ReadError {
    Changed(StoreError),
    Other(StoreError),
}

async fn read_object(
    ctx: &Ctx,
    name: &str,
    key: &str,
    h: &Head,
) -> Result<AlignedBytes, ReadError> {
    let size = usize::try_from(h.size).ok();
    let mut buf = size
        .and_then(AlignedBytes::try_with_len_zeroed)
        .ok_or_else(|| {
            ReadError::Other(StoreError::Io {
                name: name.to_string(),
                location: ctx.location.clone(),
                source: std::io::Error::new(
                    std::io::ErrorKind::OutOfMemory,
                    format!("cannot allocate {} bytes for the blob", h.size),
                ),
            })
        })?;
    if buf.is_empty() {
        return Ok(buf);
    }
    let etag = h.etag.as_deref();
    if h.size <= ctx.tuning.ranged_get_threshold {
        fetch_into(ctx, name, key, None, buf.as_mut_slice(), etag).await?;
    } else {
        let range = usize::try_from(ctx.tuning.range_size.max(1)).unwrap_or(usize::MAX);
        // Collected first: a lazy `map` closure held across the awaits below makes the
        // future's `Send` check fail ("FnOnce is not general enough").
        let mut fetches = Vec::new();
        for (i, dst) in buf.as_mut_slice().chunks_mut(range).enumerate() {
            let start = i as u64 * range as u64;
            fetches.push(fetch_into(ctx, name, key, Some(start), dst, etag));
        }
        let mut fetches =
            futures::stream::iter(fetches).buffer_unordered(ctx.tuning.max_in_flight.max(1));
        while let Some(r) = fetches.next().await {
            r?;
        }
    }
    Ok(buf)
}

/// GETs `dst.len()` bytes (from `start` when ranged, else the whole object) into `dst`.
/// A body that breaks off mid-stream is requested again, up to three times in all.
async fn fetch_into(
    ctx: &Ctx,
    name: &str,
    key: &str,
    start: Option<u64>,
    dst: &mut [u8],
    etag: Option<&str>,
) -> Result<(), ReadError> {
    let op = match start {
        Some(s) => format!("GetObject bytes={s}-{}", s + dst.len() as u64 - 1),
        None => "GetObject".to_string(),
    };
    let mut attempt = 0;
    loop {
        attempt += 1;
        let mut req = ctx.client.get_object().bucket(&ctx.bucket).key(key);
        if let Some(s) = start {
            req = req.range(format!("bytes={s}-{}", s + dst.len() as u64 - 1));
        }
        if let Some(e) = etag {
            req = req.if_match(e);
        }
        let out = match req.send().await {
            Ok(out) => out,
            Err(e) => {
                let status = status_of(&e);
                let err = if e.as_service_error().is_some_and(|s| s.is_no_such_key()) {
                    ctx.not_found(name)
                } else {
                    ctx.sdk_err(name, &op, &e)
                };
                // 412: If-Match failed; 404 after a successful HEAD: deleted meanwhile.
                return Err(if matches!(status, Some(412 | 404)) {
                    ReadError::Changed(err)
                } else {
                    ReadError::Other(err)
                });
            }
        };
        match read_body(out.body, dst).await {
            Ok(()) => return Ok(()),
            Err(msg) if attempt < 3 => {
                tracing::debug!(name, op, attempt, msg, "retrying a broken GET body");
            }
            Err(msg) => return Err(ReadError::Other(ctx.s3_err(name, format!("{op}: {msg}")))),
        }
    }
}

/// Streams a response body into `dst`, which it must fill exactly.
async fn read_body(mut body: ByteStream, dst: &mut [u8]) -> Result<(), String> {
    let mut filled = 0usize;
    while let Some(chunk) = body.next().await {
        let chunk = chunk.map_err(|e| format!("reading the body: {}", error_chain(&e)))?;
        let end = filled + chunk.len();
        if end > dst.len() {
            return Err(format!("body longer than the expected {} bytes", dst.len()));
        }
        dst[filled..end].copy_from_slice(&chunk);
        filled = end;
    }
    if filled != dst.len() {
        return Err(format!("body ended after {filled} of {} bytes", dst.len()));
    }
    Ok(())
}

#[cfg(all(test, feature = "test-server"))]
mod tests;
