//! The worker process: register with the orchestrator, load the services it is given,
//! then process the bags assigned to it until told to stop.
//!
//! Each batch of bags is processed to completion before it is acknowledged: its output
//! bags are sealed and stored on their shards first, so an acknowledged bag never leaves
//! records behind in this process. The acknowledgement is all-or-nothing; when the
//! orchestrator refuses it (the bags were reassigned because this worker was declared
//! dead), the outputs are deleted again and the worker exits.

use crate::scene::{JobScene, list, load_worker, open_scene, parse_services};
use anyhow::{Context, Result, anyhow, bail};
use rayfarm_proto::TOKEN_HEADER;
use rayfarm_proto::shards::{Shards, shard_of};
use rayfarm_proto::v1::orchestrator_client::OrchestratorClient;
use rayfarm_proto::v1::{
    AckRequest, Assignment, AssignmentsRequest, Bag, BagMeta, FilmPart, HeartbeatRequest, Job,
    LeaveRequest, RegisterRequest, ReportRequest, WorkerCounters, assignment,
};
use rayfarm_render::distributed::bag::SealedBag;
use rayfarm_render::distributed::film_bytes::{band_rows, bands, encode_band};
use rayfarm_render::distributed::job::{WorkerReport, camera_paths};
use rayfarm_render::distributed::service::Service;
use rayfarm_render::distributed::worker::{Kept, Worker, thread_cpu_seconds};
use rayfarm_telemetry::metrics::{Metrics, Scope};
use std::collections::{BTreeSet, HashSet};
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};
use tokio::sync::mpsc;
use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::Interceptor;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Channel, Endpoint};
use xxhash_rust::xxh3::xxh3_64;

/// How a worker process is configured (flags and `RAYFARM_*` variables).
#[derive(Clone, Debug)]
pub struct Config {
    /// The orchestrator's gRPC address (`http://host:port`).
    pub orchestrator: String,
    /// The job token.
    pub token: String,
    /// Services to host; empty lets the orchestrator choose.
    pub services: Vec<String>,
    /// Blob store URL (overrides the job's).
    pub store: Option<String>,
    /// Ray-queue shard URLs (override the job's).
    pub shards: Vec<String>,
    /// Name in messages.
    pub name: String,
    /// Where to serve `/metrics`.
    pub metrics_addr: SocketAddr,
    /// How long to keep serving `/metrics` (with the final counts) after the work ends.
    pub metrics_linger: Duration,
    /// How long to keep trying to reach the orchestrator or a shard.
    pub connect_timeout: Duration,
    /// Memory the worker may use (reported at registration).
    pub memory_bytes: u64,
}

/// Adds the job token to every call.
#[derive(Clone)]
struct Auth(MetadataValue<Ascii>);

impl Interceptor for Auth {
    fn call(&mut self, mut r: tonic::Request<()>) -> Result<tonic::Request<()>, tonic::Status> {
        r.metadata_mut().insert(TOKEN_HEADER, self.0.clone());
        Ok(r)
    }
}

type Client = OrchestratorClient<InterceptedService<Channel, Auth>>;

/// Deadline of a unary call.
const CALL_TIMEOUT: Duration = Duration::from_secs(30);
/// Bags processed together (one acknowledgement).
const BATCH_BAGS: usize = 256;
/// Camera paths processed together, at least (a batch takes camera bags until it holds
/// this many paths, or [`BATCH_CAMERA`] bags if those hold more). This bounds the work
/// of one batch (what a crash of this worker or of the orchestrator costs) and hands the
/// tiles out in small steps; counted in paths, a render in one-sample chunks batches as
/// many paths as a whole render does (its camera bags are a tile × one sample, and
/// batches of four of them spent 85 % of a chunk's time on acknowledgements and output
/// bags on the e2e cluster).
const BATCH_CAMERA_PATHS: u64 = 4 * 16 * 16 * 64;
/// Camera bags processed together, at least: each starts a tile's paths at every sample
/// of a render (16×16 pixels × spp), or of a chunk.
const BATCH_CAMERA: usize = 4;
/// Payload bytes processed together.
const BATCH_BYTES: u64 = 16 << 20;
/// A batch smaller than this waits up to [`LINGER`] for more bags.
const LINGER_BYTES: u64 = 256 << 10;
/// How long a small batch waits.
const LINGER: Duration = Duration::from_millis(3);

/// The orchestrator went away (its process ended, its connection broke, it stopped
/// answering): the worker registers again with the one that takes its place.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
struct LostOrchestrator(String);

async fn call<T>(
    what: &str,
    f: impl std::future::Future<Output = Result<tonic::Response<T>, tonic::Status>>,
) -> Result<T> {
    match tokio::time::timeout(CALL_TIMEOUT, f).await {
        Ok(Ok(r)) => Ok(r.into_inner()),
        Ok(Err(s))
            if matches!(
                s.code(),
                tonic::Code::Unavailable | tonic::Code::Cancelled | tonic::Code::Unknown
            ) =>
        {
            Err(LostOrchestrator(format!("{what}: {} ({:?})", s.message(), s.code())).into())
        }
        Ok(Err(s)) if s.code() == tonic::Code::Unauthenticated => {
            bail!(
                "{what}: the orchestrator refused this worker: {}",
                s.message()
            )
        }
        Ok(Err(s)) => bail!("{what}: {} ({:?})", s.message(), s.code()),
        Err(_) => Err(LostOrchestrator(format!(
            "{what}: no answer from the orchestrator within {CALL_TIMEOUT:?}"
        ))
        .into()),
    }
}

/// Connect to the orchestrator, retrying until `cfg.connect_timeout`.
async fn connect(cfg: &Config) -> Result<Client> {
    let token: MetadataValue<Ascii> = cfg
        .token
        .parse()
        .map_err(|_| anyhow!("the job token must be printable ASCII"))?;
    let ep = Endpoint::from_shared(cfg.orchestrator.clone())
        .with_context(|| format!("orchestrator address '{}'", cfg.orchestrator))?
        .connect_timeout(Duration::from_secs(2))
        .http2_keep_alive_interval(Duration::from_secs(5))
        .keep_alive_timeout(Duration::from_secs(5));
    let start = Instant::now();
    let mut last = String::new();
    while start.elapsed() < cfg.connect_timeout {
        match ep.connect().await {
            Ok(ch) => {
                return Ok(OrchestratorClient::with_interceptor(ch, Auth(token))
                    .max_decoding_message_size(64 << 20));
            }
            Err(e) => {
                last = format!(
                    "{e}: {}",
                    std::error::Error::source(&e).map_or(String::new(), |s| s.to_string())
                );
                tokio::time::sleep(Duration::from_millis(250)).await;
            }
        }
    }
    bail!(
        "the orchestrator at {} is unreachable after {:?}: {last}",
        cfg.orchestrator,
        cfg.connect_timeout
    )
}

/// Why a session's background task ended it.
enum Gone {
    /// The orchestrator no longer knows this worker: it must exit.
    Dead(String),
    /// The orchestrator went away.
    Lost(String),
}

/// Tasks aborted when the session that started them ends.
struct Tasks(Vec<tokio::task::JoinHandle<()>>);

impl Tasks {
    fn push(&mut self, t: tokio::task::JoinHandle<()>) {
        self.0.push(t);
    }
}

impl Drop for Tasks {
    fn drop(&mut self) {
        for t in &self.0 {
            t.abort();
        }
    }
}

/// The counters a heartbeat carries, updated after every batch.
#[derive(Default)]
struct Counters {
    bags: AtomicU64,
    rays: AtomicU64,
    sent: AtomicU64,
    received: AtomicU64,
    resident: AtomicU64,
}

/// One phase of a job as this worker runs it.
struct Phase {
    job: Job,
    scene: Arc<JobScene>,
    worker: Worker,
    services: Vec<Service>,
    shards: Shards,
    /// Sample bags accumulated into the film (kept on their shards until the job ends:
    /// they rebuild the film if this worker dies).
    accumulated: HashSet<u64>,
    accumulated_order: Vec<u64>,
    load_seconds: f64,
    cpu0: f64,
    last_work: std::collections::BTreeMap<String, u64>,
}

/// Run a worker process until it is stopped; the error says why it could not go on.
pub async fn run(cfg: Config) -> Result<()> {
    let metrics = Arc::new(Metrics::new());
    let metrics_addr = rayfarm_telemetry::metrics::serve(metrics.clone(), cfg.metrics_addr)
        .await
        .with_context(|| format!("serving /metrics on {}", cfg.metrics_addr))?;
    // A worker serves one job at a time; its pod's labels say which.
    let scope = metrics.scope(&[]);
    let linger = cfg.metrics_linger;
    let result = work(cfg, metrics_addr, &scope).await;
    // The scope (its series) lives until here: a scraper polling every `linger` or
    // more often sees the final counts.
    if !linger.is_zero() {
        tracing::info!("serving the final /metrics for {linger:?} more");
        tokio::time::sleep(linger).await;
    }
    result
}

/// How a session with one orchestrator ended, when not with an error.
enum Ended {
    /// Stopped, or left on SIGTERM: the worker's work is over.
    Done,
    /// The orchestrator went away; the phase the worker was in (its treelets are kept
    /// for the next session).
    Lost(String, Option<Box<Phase>>),
}

/// Serve the job, one session per orchestrator: when the orchestrator goes away (the
/// operator restarted, its pod was rescheduled), register again with the one that
/// takes over — it continues the job from its journal — keeping the loaded treelets.
async fn work(cfg: Config, metrics_addr: std::net::SocketAddr, scope: &Scope) -> Result<()> {
    let mut left = None;
    loop {
        match session(&cfg, metrics_addr, scope, left.take()).await? {
            Ended::Done => return Ok(()),
            Ended::Lost(why, phase) => {
                tracing::warn!("{why}: registering again (for {:?})", cfg.connect_timeout);
                // Nothing of the old session's phase is trusted (the new orchestrator
                // may redo bags whose acknowledgement the old one never recorded), only
                // its treelets: it is another job to `start_phase`.
                left = phase.map(|mut p| {
                    p.job.job_id = 0;
                    *p
                });
            }
        }
    }
}

/// Register, then serve the job's phases until it ends, this worker must stop, or the
/// orchestrator goes away.
async fn session(
    cfg: &Config,
    metrics_addr: std::net::SocketAddr,
    scope: &Scope,
    left: Option<Phase>,
) -> Result<Ended> {
    let cfg = cfg.clone();
    let mut client = connect(&cfg).await?;
    let reg = call(
        "register",
        client.register(RegisterRequest {
            token: cfg.token.clone(),
            name: cfg.name.clone(),
            services: cfg.services.clone(),
            cores: std::thread::available_parallelism().map_or(1, |n| n.get() as u32),
            memory_bytes: cfg.memory_bytes,
            pid: std::process::id(),
            metrics_addr: metrics_addr.to_string(),
        }),
    )
    .await?;
    let id = reg.worker_id;
    let job = reg
        .job
        .ok_or_else(|| anyhow!("register: the reply carries no job"))?;
    tracing::info!(
        worker = id,
        name = %cfg.name,
        "registered, metrics on http://{metrics_addr}/metrics"
    );

    // Heartbeats run beside the work (loading a large treelet takes a while).
    let counters = Arc::new(Counters::default());
    let dead = Arc::new(AtomicBool::new(false));
    let (fatal_tx, mut fatal_rx) = mpsc::unbounded_channel::<Gone>();
    // The session's tasks end with it.
    let mut tasks = Tasks(Vec::new());
    {
        let mut c = client.clone();
        let counters = counters.clone();
        let dead = dead.clone();
        let period = Duration::from_millis(reg.heartbeat_ms.max(50) as u64);
        let fatal = fatal_tx.clone();
        tasks.push(tokio::spawn(async move {
            let mut failing_since: Option<Instant> = None;
            loop {
                tokio::time::sleep(period).await;
                let req = HeartbeatRequest {
                    worker_id: id,
                    counters: Some(WorkerCounters {
                        bags_processed: counters.bags.load(Ordering::Relaxed),
                        rays_traced: counters.rays.load(Ordering::Relaxed),
                        bytes_sent: counters.sent.load(Ordering::Relaxed),
                        bytes_received: counters.received.load(Ordering::Relaxed),
                        cpu_seconds: rayfarm_telemetry::cpu::process_cpu_seconds(),
                        resident_bytes: counters.resident.load(Ordering::Relaxed),
                    }),
                };
                match tokio::time::timeout(period * 4, c.heartbeat(req)).await {
                    Ok(Ok(r)) if r.get_ref().known => failing_since = None,
                    Ok(Ok(_)) => {
                        dead.store(true, Ordering::SeqCst);
                        let _ = fatal.send(Gone::Dead(format!(
                            "worker {id}: the orchestrator declared this worker dead"
                        )));
                        return;
                    }
                    _ => {
                        let since = *failing_since.get_or_insert_with(Instant::now);
                        if since.elapsed() > period * 40 {
                            let _ = fatal.send(Gone::Lost(format!(
                                "worker {id}: lost the orchestrator (no heartbeat answered for {:?})",
                                since.elapsed()
                            )));
                            return;
                        }
                    }
                }
            }
        }));
    }

    // The assignment stream, read into a channel so batches can be gathered.
    let mut stream = call(
        "assignments",
        client.assignments(AssignmentsRequest {
            worker_id: id,
            token: cfg.token.clone(),
        }),
    )
    .await?;
    let (tx, mut rx) = mpsc::unbounded_channel::<Assignment>();
    {
        let fatal = fatal_tx.clone();
        tasks.push(tokio::spawn(async move {
            loop {
                match stream.message().await {
                    Ok(Some(a)) => {
                        if tx.send(a).is_err() {
                            return;
                        }
                    }
                    Ok(None) => {
                        let _ = fatal.send(Gone::Lost(format!(
                            "worker {id}: the orchestrator closed the assignment stream"
                        )));
                        return;
                    }
                    Err(e) => {
                        let _ = fatal.send(Gone::Lost(format!(
                            "worker {id}: assignment stream: {}",
                            e.message()
                        )));
                        return;
                    }
                }
            }
        }));
    }
    let mut sigterm = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .context("installing the SIGTERM handler")?;

    // A registering worker gets its services with the first reconfiguration (keeping
    // the treelets of the session before, if any, that it still needs).
    let mut phase = if job.job_id == 0 {
        left
    } else {
        Some(start_phase(&cfg, id, job, left, &counters).await?)
    };
    let mut pending: Option<Assignment> = None;
    // An error of a call that means the orchestrator went away ends the session.
    macro_rules! lost {
        ($e:expr) => {
            match $e {
                Ok(v) => v,
                Err(e) if e.downcast_ref::<LostOrchestrator>().is_some() => {
                    return Ok(Ended::Lost(
                        format!("worker {id}: {e}"),
                        phase.map(Box::new),
                    ));
                }
                Err(e) => return Err(e),
            }
        };
    }
    loop {
        let next = match pending.take() {
            Some(a) => a,
            None => tokio::select! {
                a = rx.recv() => match a {
                    Some(a) => a,
                    None => return Ok(Ended::Lost(format!("worker {id}: the assignment stream ended"), phase.map(Box::new))),
                },
                msg = fatal_rx.recv() => match msg {
                    Some(Gone::Lost(why)) => return Ok(Ended::Lost(why, phase.map(Box::new))),
                    Some(Gone::Dead(why)) => bail!("{why}"),
                    None => bail!("worker {id}: stopped"),
                },
                _ = sigterm.recv() => {
                    tracing::info!(worker = id, "SIGTERM: handing back and leaving");
                    if let Some(p) = phase.as_mut() {
                        commit(&mut client, id, p, "drain").await?;
                    }
                    call("leave", client.leave(LeaveRequest { worker_id: id, reason: "SIGTERM".into() })).await?;
                    return Ok(Ended::Done);
                }
            },
        };
        match next.kind {
            Some(assignment::Kind::Bag(first)) => {
                let Some(p) = phase.as_mut() else { continue };
                let width = p.scene.manifest.film.resolution.x;
                let mut cameras = Cameras::default();
                cameras.add(&first, width);
                let mut batch = vec![first];
                let mut bytes = batch[0].bytes;
                // A small batch waits a moment for more: fewer, larger output bags.
                let linger_until = tokio::time::Instant::now() + LINGER;
                while batch.len() < BATCH_BAGS && bytes < BATCH_BYTES && !cameras.full() {
                    let next = match rx.try_recv() {
                        Ok(a) => Some(a),
                        Err(_) if bytes < LINGER_BYTES => {
                            tokio::time::timeout_at(linger_until, rx.recv())
                                .await
                                .ok()
                                .flatten()
                        }
                        Err(_) => None,
                    };
                    match next {
                        Some(Assignment {
                            kind: Some(assignment::Kind::Bag(b)),
                        }) => {
                            bytes += b.bytes;
                            cameras.add(&b, width);
                            batch.push(b);
                        }
                        Some(other) => {
                            pending = Some(other);
                            break;
                        }
                        None => break,
                    }
                }
                let r = process_batch(&mut client, id, p, batch, scope, &counters).await;
                lost!(r);
                if dead.load(Ordering::SeqCst) {
                    bail!("worker {id}: declared dead by the orchestrator");
                }
            }
            Some(assignment::Kind::Reconfigure(job)) => {
                phase = Some(start_phase(&cfg, id, job, phase.take(), &counters).await?);
            }
            Some(assignment::Kind::CommitFilm(_)) => {
                if let Some(p) = phase.as_mut() {
                    let r = commit(&mut client, id, p, "commit").await;
                    lost!(r);
                }
            }
            Some(assignment::Kind::Stop(s)) => {
                tracing::info!(worker = id, reason = %s.reason, "stopping");
                return Ok(Ended::Done);
            }
            None => {}
        }
    }
}

/// The camera bags of a batch: how many, and the paths they start.
#[derive(Default)]
struct Cameras {
    bags: usize,
    paths: u64,
}

impl Cameras {
    fn add(&mut self, b: &Bag, width: u32) {
        if !b.inline.is_empty() {
            self.bags += 1;
            self.paths += camera_paths(&b.inline, b.id, width);
        }
    }

    /// The batch takes no more camera bags.
    fn full(&self) -> bool {
        self.bags >= BATCH_CAMERA && self.paths >= BATCH_CAMERA_PATHS
    }
}

/// Load (or reload) for a job phase. The same job with more services keeps what the
/// worker accumulated; a new job starts afresh.
async fn start_phase(
    cfg: &Config,
    id: u32,
    job: Job,
    prev: Option<Phase>,
    counters: &Counters,
) -> Result<Phase> {
    let services = parse_services(&job.services)?;
    let t0 = Instant::now();
    let same = prev.as_ref().filter(|p| p.job.job_id == job.job_id);
    let scene = match same {
        Some(p) => p.scene.clone(),
        None => {
            let url = cfg.store.clone().unwrap_or_else(|| job.store_url.clone());
            let j = job.clone();
            Arc::new(
                tokio::task::spawn_blocking(move || open_scene(&url, &j))
                    .await
                    .map_err(|e| anyhow!("loading: {e}"))??,
            )
        }
    };
    // A new phase of the same scene (profiling, then rendering) keeps the treelets the
    // worker holds and still needs; everything else of the old phase is freed before the
    // new one loads, so the two never share the memory budget.
    let kept = Kept::default();
    let prev = match prev {
        Some(mut p) if p.job.job_id != job.job_id => {
            if p.job.manifest_hash == job.manifest_hash {
                p.worker.leave_treelets(&kept);
                let wanted: BTreeSet<&str> = services
                    .iter()
                    .filter_map(|s| match s {
                        Service::Trace(t) => scene.manifest.treelets.get(*t as usize),
                        _ => None,
                    })
                    .map(|t| t.blob.as_str())
                    .collect();
                kept.retain(&wanted);
            }
            None
        }
        p => p,
    };
    rayfarm_telemetry::cpu::release_free_memory();
    let (s2, j2, sv) = (scene.clone(), job.clone(), services.clone());
    let mut worker = tokio::task::spawn_blocking(move || load_worker(id, &s2, &sv, &j2, &kept))
        .await
        .map_err(|e| anyhow!("loading: {e}"))??;
    counters
        .resident
        .store(worker.resident_bytes, Ordering::Relaxed);
    let shard_urls = if cfg.shards.is_empty() {
        job.shards.clone()
    } else {
        cfg.shards.clone()
    };
    let shards = Shards::connect(&shard_urls, cfg.connect_timeout).await?;
    let (accumulated, accumulated_order, cpu0, last_work) = match prev {
        Some(mut p) if p.job.job_id == job.job_id => {
            worker.take_state_from(&mut p.worker);
            (p.accumulated, p.accumulated_order, p.cpu0, p.last_work)
        }
        _ => (
            HashSet::new(),
            Vec::new(),
            thread_cpu_seconds(),
            Default::default(),
        ),
    };
    tracing::info!(
        worker = id,
        "{} phase, hosting {} ({} resident), loaded in {:.2}s",
        job.phase,
        list(&services),
        worker.resident_bytes,
        t0.elapsed().as_secs_f64()
    );
    Ok(Phase {
        job,
        scene,
        worker,
        services,
        shards,
        accumulated,
        accumulated_order,
        load_seconds: t0.elapsed().as_secs_f64(),
        cpu0,
        last_work,
    })
}

/// The wire form of a sealed bag's metadata.
fn meta(b: &SealedBag) -> BagMeta {
    BagMeta::from(&rayfarm_render::distributed::scheduler::BagMeta::from(b))
}

/// Fetch, process, store the outputs, acknowledge.
async fn process_batch(
    client: &mut Client,
    id: u32,
    p: &mut Phase,
    batch: Vec<Bag>,
    metrics: &Scope,
    counters: &Counters,
) -> Result<()> {
    let job_id = p.job.job_id;
    let ids: Vec<u64> = batch.iter().map(|b| b.id).collect();
    let stored: Vec<u64> = batch
        .iter()
        .filter(|b| b.inline.is_empty())
        .map(|b| b.id)
        .collect();
    let ack_error = |error: String| AckRequest {
        worker_id: id,
        job_id,
        bags: ids.clone(),
        error,
        ..Default::default()
    };
    let fetched = match p.shards.get_bags(job_id, &stored).await {
        Ok(f) => f,
        Err(e) => {
            call("ack", client.ack(ack_error(e.to_string()))).await?;
            return Ok(());
        }
    };
    let mut fetched = fetched.into_iter();
    let started = Instant::now();
    let mut outs: Vec<SealedBag> = Vec::new();
    let mut generated = 0;
    let mut finished = 0;
    let mut received = 0u64;
    let mut error = None;
    let mut accum_new = Vec::new();
    let w = &mut p.worker;
    let scene = &p.scene;
    let fetch = |name: &str| scene.fetch(name);
    tokio::task::block_in_place(|| {
        for b in &batch {
            let bytes = if b.inline.is_empty() {
                fetched.next().unwrap_or_default()
            } else {
                b.inline.clone()
            };
            received += bytes.len() as u64;
            let accum = b.service == "accum";
            if accum && p.accumulated.contains(&b.id) {
                // Redelivered: its samples are already in the film.
                continue;
            }
            match w.process_bag(b.id, &bytes, &mut |s| outs.push(s)) {
                Ok(o) => {
                    generated += o.paths_generated;
                    finished += o.paths_finished;
                    if accum {
                        accum_new.push(b.id);
                    }
                }
                Err(e) => {
                    error = Some(e.to_string());
                    break;
                }
            }
        }
        // A paging worker traces the rays its batch parked (one load per treelet they
        // wait for, for the whole batch) before the batch is acknowledged.
        if error.is_none() {
            match w.serve_parked(&fetch, &mut |s| outs.push(s)) {
                Ok(o) => {
                    generated += o.paths_generated;
                    finished += o.paths_finished;
                }
                Err(e) => error = Some(e.to_string()),
            }
        }
        w.flush(&mut |s| outs.push(s));
    });
    if let Some(e) = error {
        call("ack", client.ack(ack_error(e))).await?;
        return Ok(());
    }
    let produced: Vec<BagMeta> = outs.iter().map(meta).collect();
    let sent: u64 = produced.iter().map(|m| m.bytes).sum();
    let out_ids: Vec<u64> = outs.iter().map(|b| b.id).collect();
    let payloads: Vec<(u64, Vec<u8>)> = outs.into_iter().map(|b| (b.id, b.bytes)).collect();
    if let Err(e) = p.shards.put_bags(job_id, payloads).await {
        call("ack", client.ack(ack_error(e.to_string()))).await?;
        return Ok(());
    }
    let reply = call(
        "ack",
        client.ack(AckRequest {
            worker_id: id,
            job_id,
            bags: ids.clone(),
            produced: produced.clone(),
            paths_generated: generated,
            paths_finished: finished,
            error: String::new(),
            cold_treelets: p.worker.cold_treelets(),
        }),
    )
    .await?;
    tracing::debug!(
        worker = id,
        bags = ids.len(),
        produced = produced.len(),
        bytes_sent = sent,
        accepted = reply.accepted,
        "batch acknowledged"
    );
    if !reply.accepted {
        let _ = p.shards.delete_bags(job_id, &out_ids).await;
        bail!("worker {id}: the orchestrator refused the acknowledgement (bags were reassigned)");
    }
    for a in accum_new {
        p.accumulated.insert(a);
        p.accumulated_order.push(a);
    }
    // Processed bags leave their shards, except samples: they rebuild the film after a crash.
    let done: Vec<u64> = batch
        .iter()
        .filter(|b| b.inline.is_empty() && b.service != "accum")
        .map(|b| b.id)
        .collect();
    p.shards.delete_bags(job_id, &done).await?;

    // Metrics.
    metrics.bags_processed().inc_by(batch.len() as u64);
    metrics.bags_enqueued().inc_by(produced.len() as u64);
    metrics.bytes_sent().inc_by(sent);
    metrics.bytes_received().inc_by(received);
    metrics.paths_completed().inc_by(finished);
    metrics
        .busy_seconds()
        .inc_by(started.elapsed().as_secs_f64());
    let mut rays = 0;
    for (name, work) in &w_work(&p.worker) {
        let last = p.last_work.entry(name.clone()).or_default();
        let d = work - *last;
        *last = *work;
        if name.starts_with("trace[") {
            rays += d;
            metrics.rays_traced(name).inc_by(d);
        }
    }
    counters
        .bags
        .fetch_add(batch.len() as u64, Ordering::Relaxed);
    counters.rays.fetch_add(rays, Ordering::Relaxed);
    // A paging worker's holdings change as it pages treelets in and out.
    counters
        .resident
        .store(p.worker.resident_bytes, Ordering::Relaxed);
    counters.sent.fetch_add(sent, Ordering::Relaxed);
    counters.received.fetch_add(received, Ordering::Relaxed);
    Ok(())
}

fn w_work(w: &Worker) -> Vec<(String, u64)> {
    w.stats
        .work
        .iter()
        .map(|(k, v)| (k.clone(), v.requests))
        .collect()
}

/// Report the phase's statistics and, hosting Accum, commit the film to a shard.
async fn commit(client: &mut Client, id: u32, p: &mut Phase, why: &str) -> Result<()> {
    let w = &p.worker;
    let report = WorkerReport {
        id,
        services: p.services.iter().map(|s| s.to_string()).collect(),
        treelets: w.treelet_ids(),
        resident_bytes: w.peak_resident_bytes.max(w.resident_bytes),
        load_seconds: p.load_seconds,
        cpu_seconds: thread_cpu_seconds() - p.cpu0,
        stats: w.stats.clone(),
        peak_rss_bytes: rayfarm_telemetry::cpu::peak_rss_bytes(),
        kept_treelets: w.kept_treelets,
    };
    let mut req = ReportRequest {
        worker_id: id,
        job_id: p.job.job_id,
        report_json: serde_json::to_string(&report)?,
        ..Default::default()
    };
    if let Some(film) = w.film() {
        // Row bands, spread over the shards: no value is large, and the assembler reads
        // one band at a time.
        let counts = w.sample_counts();
        let commit = p.accumulated_order.len();
        let rows = band_rows(film.size.x);
        for (i, band) in bands(film.size.y, rows).enumerate() {
            let bytes = encode_band(film, counts, band.clone());
            let key = format!("rf:{:016x}:film:{id}:{commit}:{i}", p.job.job_id);
            // Round robin from the worker's own shard: every shard takes its share.
            let shard = (shard_of(id as u64, p.shards.len()) + i) % p.shards.len().max(1);
            p.shards
                .put_raw(shard, &key, &bytes)
                .await
                .with_context(|| format!("committing the film's rows {band:?} ({why})"))?;
            req.film_parts.push(FilmPart {
                shard: shard as u32,
                key,
                hash: xxh3_64(&bytes),
                y0: band.start,
                rows: band.end - band.start,
            });
        }
        req.film_bags = p.accumulated_order.clone();
    }
    call("report", client.report(req)).await?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rayfarm_render::distributed::bag::{BagBuilder, Codec};
    use rayfarm_render::distributed::records::{CameraTask, Record};

    /// A camera bag of one 16×16 tile at samples `0..spp`, as the orchestrator sends it.
    fn camera(n: u64, spp: u32) -> Bag {
        let mut b = BagBuilder::new(Service::Trace(0), 64);
        b.push(&Record::Camera(CameraTask {
            x0: 0,
            y0: 0,
            w: 16,
            h: 16,
            s0: 0,
            s1: spp,
        }));
        let id = (1 << 63) | n;
        let sealed = b.seal(id, Codec::None);
        Bag {
            id,
            service: "trace[0]".into(),
            bytes: sealed.bytes.len() as u64,
            inline: sealed.bytes,
        }
    }

    #[test]
    fn a_batch_takes_camera_bags_by_their_paths() {
        let full_after = |spp| {
            let mut c = Cameras::default();
            (0..)
                .find(|&n| {
                    c.add(&camera(n, spp), 64);
                    c.full()
                })
                .map(|n| n + 1)
        };
        // Tiles of a whole render: four bags, as before paths were counted.
        assert_eq!(full_after(96), Some(4));
        // Tiles of a one-sample chunk: as many paths as four tiles of 64 samples.
        assert_eq!(full_after(1), Some(256));
        assert_eq!(full_after(16), Some(16));
    }
}
