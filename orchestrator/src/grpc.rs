//! The orchestrator's gRPC server (`rayfarm.v1.Orchestrator`) over [`State`], and the
//! watchdog that declares silent workers dead, checks the shards and fails a stalled job.

use crate::assemble::Assembly;
use crate::job::{FilmRef, Stage, State};
use crate::journal::{self, Writer};
pub use crate::plan::Departure;
use crate::plan::{JobPlan, JobResult, Progress};
use rayfarm_proto::TOKEN_HEADER;
use rayfarm_proto::shards::Shards;
use rayfarm_proto::v1::orchestrator_server::{Orchestrator as Api, OrchestratorServer};
use rayfarm_proto::v1::*;
use rayfarm_render::distributed::allocate::Allocation;
use rayfarm_render::distributed::job::WorkerReport;
use rayfarm_render::distributed::service::Service;
use rayfarm_telemetry::metrics::Metrics;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::sync::{Notify, mpsc};
use tokio_stream::wrappers::UnboundedReceiverStream;
use tonic::{Request, Response, Status};

/// A running orchestrator: its address and a handle on the job.
#[derive(Clone)]
pub struct Handle {
    state: Arc<Mutex<State>>,
    changed: Arc<Notify>,
    /// Set once by [`Handle::shutdown`]: the gRPC server and the watchdog stop.
    stop: Arc<tokio::sync::watch::Sender<bool>>,
    /// The gRPC address workers connect to.
    pub addr: SocketAddr,
    /// The `/metrics` address.
    pub metrics_addr: SocketAddr,
}

struct Svc {
    state: Arc<Mutex<State>>,
    changed: Arc<Notify>,
    journal: Option<Arc<Writer>>,
}

fn lock(s: &Mutex<State>) -> Result<std::sync::MutexGuard<'_, State>, Status> {
    s.lock()
        .map_err(|_| Status::internal("orchestrator state lock poisoned"))
}

impl Svc {
    fn with<T>(&self, f: impl FnOnce(&mut State) -> T) -> Result<T, Status> {
        let r = f(&mut *lock(&self.state)?);
        self.changed.notify_waiters();
        Ok(r)
    }
}

#[tonic::async_trait]
impl Api for Svc {
    async fn register(
        &self,
        r: Request<RegisterRequest>,
    ) -> Result<Response<RegisterReply>, Status> {
        let r = r.into_inner();
        let mut fixed = Vec::new();
        for name in &r.services {
            fixed
                .push(Service::parse(name).ok_or_else(|| {
                    Status::invalid_argument(format!("unknown service '{name}'"))
                })?);
        }
        let hb = self.with(|s| s.plan.heartbeat.as_millis() as u32)?;
        let (id, job) = self.with(|s| {
            let id = s.register(r.name.clone(), r.pid, r.metrics_addr.clone(), fixed);
            (id, s.idle_job())
        })?;
        tracing::debug!(worker = id, name = %r.name, pid = r.pid, "register");
        Ok(Response::new(RegisterReply {
            worker_id: id,
            job: Some(job),
            heartbeat_ms: hb,
        }))
    }

    type AssignmentsStream = UnboundedReceiverStream<Result<Assignment, Status>>;

    async fn assignments(
        &self,
        r: Request<AssignmentsRequest>,
    ) -> Result<Response<Self::AssignmentsStream>, Status> {
        let id = r.into_inner().worker_id;
        tracing::debug!(worker = id, "assignment stream opened");
        let (tx, rx) = mpsc::unbounded_channel();
        self.with(|s| s.stream_opened(id, tx))?;
        Ok(Response::new(UnboundedReceiverStream::new(rx)))
    }

    async fn ack(&self, r: Request<AckRequest>) -> Result<Response<AckReply>, Status> {
        let r = r.into_inner();
        let (worker, bags, produced) = (r.worker_id, r.bags.len(), r.produced.len());
        let (accepted, durable_at) = self.with(|s| {
            let a = s.ack(r);
            (a, s.durable_at.take())
        })?;
        // Answered once the journal holds it: the worker deletes the bags it consumed.
        if let (true, Some(seq), Some(j)) = (accepted, durable_at, &self.journal)
            && let Err(e) = j.written(seq).await
        {
            self.with(|s| s.fail(e.clone()))?;
            return Err(Status::unavailable(e));
        }
        tracing::debug!(worker, bags, produced, accepted, "ack");
        Ok(Response::new(AckReply { accepted }))
    }

    async fn heartbeat(
        &self,
        r: Request<HeartbeatRequest>,
    ) -> Result<Response<HeartbeatReply>, Status> {
        let r = r.into_inner();
        let known = self.with(|s| match s.conns.get_mut(&r.worker_id) {
            Some(c) => {
                c.last_seen = Instant::now();
                true
            }
            None => false,
        })?;
        Ok(Response::new(HeartbeatReply { known }))
    }

    async fn report(&self, r: Request<ReportRequest>) -> Result<Response<ReportReply>, Status> {
        let r = r.into_inner();
        let report: WorkerReport = serde_json::from_str(&r.report_json)
            .map_err(|e| Status::invalid_argument(format!("report_json: {e}")))?;
        // The bands stay on the shards: they are read once, band by band, when the image
        // is assembled.
        let film = if !r.film_parts.is_empty() {
            Some(FilmRef {
                parts: r.film_parts,
                bags: r.film_bags.len(),
            })
        } else if !r.film_key.is_empty() {
            // A worker of the version before row bands: its whole film is one band.
            let height = self.with(|s| s.plan.manifest.film.bounds.size().y)?;
            Some(FilmRef {
                parts: vec![FilmPart {
                    shard: r.film_shard,
                    key: r.film_key.clone(),
                    hash: r.film_hash,
                    y0: 0,
                    rows: height,
                }],
                bags: r.film_bags.len(),
            })
        } else {
            None
        };
        tracing::debug!(
            worker = r.worker_id,
            job = r.job_id,
            film = film.as_ref().map_or(0, |f| f.parts.len()),
            "report"
        );
        self.with(|s| s.report(r.worker_id, r.job_id, report, film))?;
        Ok(Response::new(ReportReply {}))
    }

    async fn leave(&self, r: Request<LeaveRequest>) -> Result<Response<LeaveReply>, Status> {
        let r = r.into_inner();
        self.with(|s| s.remove(r.worker_id, &format!("{LEFT}{})", r.reason), true))?;
        Ok(Response::new(LeaveReply {}))
    }
}

/// Why the orchestrator could not start, or why its job did not succeed.
#[derive(Debug, thiserror::Error)]
pub enum OrchestratorError {
    /// The `/metrics` endpoint could not be bound.
    #[error("serving /metrics on {addr}: {source}")]
    Metrics {
        /// The address asked for.
        addr: SocketAddr,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The ray-queue shards could not be reached.
    #[error("connecting to the ray-queue shards: {0}")]
    Shards(#[from] rayfarm_proto::shards::ShardError),
    /// The job's journal on the shards could not be read.
    #[error(transparent)]
    Journal(#[from] crate::journal::JournalError),
    /// The gRPC port could not be bound (another job, or a leftover server, holds it).
    #[error("binding the orchestrator to {addr}: {source}")]
    Bind {
        /// The address asked for.
        addr: SocketAddr,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The job was a plan ([`crate::plan::JobPlan::plan_only`]): it ended after
    /// profiling with a forecast ([`Handle::forecast`]) and no image.
    #[error("the job was a plan: it ended after profiling with a forecast, and rendered nothing")]
    Planned,
    /// The job failed; the message says why (a worker's error, a stall, a lost shard).
    #[error("{0}")]
    JobFailed(String),
    /// A thread panicked while holding the job's state.
    #[error("the job's state lock is poisoned")]
    Poisoned,
    /// [`Handle::wait`] was called again after it returned the result.
    #[error("the job's result was already taken")]
    ResultTaken,
}

/// Start the orchestrator for `plan` on `addr` (port 0: a free port) and its `/metrics`
/// on `metrics_addr`. Must be called inside a tokio runtime.
pub async fn start(
    plan: JobPlan,
    addr: SocketAddr,
    metrics_addr: SocketAddr,
) -> Result<Handle, OrchestratorError> {
    let metrics = Arc::new(Metrics::new());
    let metrics_addr = rayfarm_telemetry::metrics::serve(metrics.clone(), metrics_addr)
        .await
        .map_err(|source| OrchestratorError::Metrics {
            addr: metrics_addr,
            source,
        })?;
    start_with_metrics(plan, addr, &metrics, metrics_addr).await
}

/// As [`start`], counting into `metrics` that are served elsewhere (the operator's own
/// `/metrics` at `metrics_addr`), so one scrape target covers every job; the job's series
/// carry `renderjob="<plan.name>"` unless the name is empty.
pub async fn start_with_metrics(
    plan: JobPlan,
    addr: SocketAddr,
    metrics: &Arc<Metrics>,
    metrics_addr: SocketAddr,
) -> Result<Handle, OrchestratorError> {
    let metrics = if plan.name.is_empty() {
        metrics.scope(&[])
    } else {
        metrics.scope(&[("renderjob", &plan.name)])
    };
    let shards = Shards::connect(&plan.shards, Duration::from_secs(5)).await?;
    let token = plan.token.clone();
    let durable = plan.durable;
    let fingerprint = journal::fingerprint(&plan.manifest);
    let mut state = State::new(plan, metrics);
    let journal = if durable {
        let (resume, epoch) = journal::load(&shards, fingerprint).await?;
        let (writer, outbox) = Writer::spawn(shards.clone(), epoch);
        state.set_journal(outbox, epoch, resume);
        Some(Arc::new(writer))
    } else {
        None
    };
    let state = Arc::new(Mutex::new(state));
    let changed = Arc::new(Notify::new());
    let svc = Svc {
        state: state.clone(),
        changed: changed.clone(),
        journal: journal.clone(),
    };
    let check = move |r: Request<()>| -> Result<Request<()>, Status> {
        match r.metadata().get(TOKEN_HEADER).and_then(|v| v.to_str().ok()) {
            Some(t) if t == token => Ok(r),
            Some(_) => Err(Status::unauthenticated("wrong job token")),
            None => Err(Status::unauthenticated("no job token")),
        }
    };
    let bind_err = |source| OrchestratorError::Bind { addr, source };
    let listener = tokio::net::TcpListener::bind(addr)
        .await
        .map_err(bind_err)?;
    let bound = listener.local_addr().map_err(bind_err)?;
    let server = tonic::transport::Server::builder()
        .http2_keepalive_interval(Some(Duration::from_secs(2)))
        .http2_keepalive_timeout(Some(Duration::from_secs(5)))
        .add_service(tonic::service::interceptor::InterceptedService::new(
            OrchestratorServer::new(svc).max_decoding_message_size(64 << 20),
            check,
        ));
    let (stop, mut stopped) = tokio::sync::watch::channel(false);
    tokio::spawn(async move {
        let incoming = tokio_stream::wrappers::TcpListenerStream::new(listener);
        let shutdown = async move {
            let _ = stopped.wait_for(|s| *s).await;
        };
        if let Err(e) = server
            .serve_with_incoming_shutdown(incoming, shutdown)
            .await
        {
            tracing::warn!(error = %e, "the orchestrator's gRPC server failed");
        }
        tracing::debug!(%bound, "the orchestrator's gRPC server stopped");
    });
    let h = Handle {
        state,
        changed,
        stop: Arc::new(stop),
        addr: bound,
        metrics_addr,
    };
    tokio::spawn(watchdog(h.clone(), shards, journal));
    Ok(h)
}

/// Declare silent workers dead, fail the job when a shard stops answering or nothing
/// moves for too long.
async fn watchdog(h: Handle, shards: Shards, journal: Option<Arc<Writer>>) {
    let mut last_ping = Instant::now();
    loop {
        tokio::time::sleep(Duration::from_millis(100)).await;
        if *h.stop.borrow() {
            return;
        }
        let ping_due = last_ping.elapsed() > Duration::from_secs(1);
        {
            let Ok(mut s) = h.state.lock() else { return };
            if matches!(s.stage, Stage::Succeeded | Stage::Failed(_)) {
                h.changed.notify_waiters();
                return;
            }
            if let Some(a) = s.take_assembly() {
                tokio::spawn(assemble(h.clone(), shards.clone(), a));
            }
            let garbage = s.take_garbage();
            if !garbage.is_empty() {
                tokio::spawn(delete_parts(shards.clone(), garbage));
            }
            let dead_after = s.plan.dead_after;
            let dead: Vec<(u32, String)> = s
                .conns
                .iter()
                .filter_map(|(&id, c)| {
                    if c.tx.as_ref().is_some_and(|t| t.is_closed()) {
                        Some((id, "disconnected".to_string()))
                    } else if c.last_seen.elapsed() > dead_after {
                        Some((id, format!("stopped heartbeating ({dead_after:?})")))
                    } else {
                        None
                    }
                })
                .collect();
            for (id, why) in dead {
                s.remove(id, &format!("{DECLARED_DEAD}{why}"), false);
            }
            if let Some(e) = journal.as_ref().and_then(|j| j.failure()) {
                s.fail(e);
            }
            let stall = s.plan.stall_after;
            if s.last_progress.elapsed() > stall && !s.assembling() {
                let msg = match s.stage {
                    Stage::Waiting => format!(
                        "only {} of {} workers registered within {stall:?}",
                        s.conns.values().filter(|c| c.tx.is_some()).count(),
                        s.plan.workers
                    ),
                    _ => format!("no bag was acknowledged for {stall:?}"),
                };
                s.fail(msg);
            }
        }
        h.changed.notify_waiters();
        if ping_due {
            last_ping = Instant::now();
            if let Err(e) = shards.ping().await
                && let Ok(mut s) = h.state.lock()
            {
                s.fail(e.to_string());
            }
        }
    }
}

/// Read films into an image (outside the lock: this reads every band from the shards):
/// the finished render's, which ends the job, or a preview's. Then delete the parts no
/// assembly will read again (the image's, once it is made; those its commits replaced).
async fn assemble(h: Handle, shards: Shards, a: Assembly) {
    let t = Instant::now();
    let r = a.run(&shards).await;
    if r.is_ok() {
        tracing::info!(
            films = a.films.len(),
            seconds = t.elapsed().as_secs_f64(),
            "film assembled"
        );
    }
    let garbage = match h.state.lock() {
        Ok(mut s) => {
            s.assembled(r);
            s.take_garbage()
        }
        Err(_) => Vec::new(),
    };
    h.changed.notify_waiters();
    delete_parts(shards, garbage).await;
}

/// Delete film parts from their shards.
async fn delete_parts(shards: Shards, parts: Vec<(u32, String)>) {
    for (shard, key) in parts {
        if let Err(e) = shards.delete_keys(shard as usize, &[key.as_str()]).await {
            tracing::warn!(key, "deleting a film part: {e}");
        }
    }
}

/// How the event of a worker's death reads (`worker 3 (NAME, pid P) declared dead: ...`).
const DECLARED_DEAD: &str = "declared dead: ";
/// How the event of a worker's clean leave reads (`worker 3 (NAME, pid P) left (SIGTERM)`).
const LEFT: &str = "left (";

impl Handle {
    /// Stop serving: the gRPC server closes its port (so the next job, a resume or a
    /// re-created job can bind it) and the watchdog ends; once the last handle is
    /// dropped, the job's state and its metric scope (its series) go too. Call it when
    /// the job is over for its owner; a job still running fails for its workers.
    pub fn shutdown(&self) {
        let _ = self.stop.send(true);
        self.changed.notify_waiters();
    }

    /// The job's progress.
    pub fn progress(&self) -> Progress {
        match self.state.lock() {
            Ok(s) => s.progress(),
            Err(_) => Progress {
                phase: "failed".into(),
                paths_done: 0,
                paths_total: 0,
                workers: 0,
                deaths: 0,
                error: Some("state lock poisoned".into()),
            },
        }
    }

    /// The workers gone so far, skipping the first `seen`: each declared dead (its
    /// stream closed, or its heartbeats stopped) or left (SIGTERM: a pod deleted or
    /// scaled away), with a line naming the worker (its pod on Kubernetes) and what it
    /// hosted: what an operator reports as they happen.
    pub fn departures(&self, seen: usize) -> Vec<Departure> {
        self.state
            .lock()
            .map(|s| s.departures.iter().skip(seen).cloned().collect())
            .unwrap_or_default()
    }

    /// Pids of the registered workers.
    pub fn worker_pids(&self) -> Vec<u32> {
        self.state
            .lock()
            .map(|s| s.conns.values().map(|c| c.pid).collect())
            .unwrap_or_default()
    }

    /// Pids of the workers hosting `service` (for fault tests and operators' tools).
    pub fn pids_hosting(&self, service: &str) -> Vec<u32> {
        self.state
            .lock()
            .map(|s| s.pids_hosting(service))
            .unwrap_or_default()
    }

    /// The result, once, after the job succeeded.
    pub fn take_result(&self) -> Option<JobResult> {
        self.state.lock().ok()?.take_result()
    }

    /// The render phase's allocation, once profiling chose it.
    pub fn allocation(&self) -> Option<Allocation> {
        self.state.lock().ok().and_then(|s| s.allocation())
    }

    /// The latest preview of a render in chunks ([`crate::plan::JobPlan::chunks`]).
    pub fn preview(&self) -> Option<crate::plan::Preview> {
        self.state.lock().ok().and_then(|s| s.preview())
    }

    /// A plan-only job's forecast, once its profiling pass ended (phase `planned`).
    pub fn forecast(&self) -> Option<rayfarm_render::distributed::forecast::Plan> {
        self.state.lock().ok().and_then(|s| s.forecast())
    }

    /// The `/metrics` addresses of the registered workers.
    pub fn worker_metrics(&self) -> Vec<String> {
        self.state
            .lock()
            .map(|s| s.conns.values().map(|c| c.metrics_addr.clone()).collect())
            .unwrap_or_default()
    }

    /// Sample bags accumulated this phase by the worker with `pid`.
    pub fn accumulated_by(&self, pid: u32) -> usize {
        self.state
            .lock()
            .map(|s| {
                s.conns
                    .iter()
                    .filter(|(_, c)| c.pid == pid)
                    .map(|(&id, _)| s.accumulated(id))
                    .sum()
            })
            .unwrap_or(0)
    }

    /// The current phase's job id (keys on the shards carry it).
    pub fn job_id(&self) -> u64 {
        self.state.lock().map_or(0, |s| s.job_id())
    }

    /// Fail the job from outside (the runner saw something fatal).
    pub fn fail(&self, msg: String) {
        if let Ok(mut s) = self.state.lock() {
            s.fail(msg);
        }
        self.changed.notify_waiters();
    }

    /// Wait until the job ends, calling `tick` with the progress about every 100 ms.
    pub async fn wait(
        &self,
        mut tick: impl FnMut(&Progress),
    ) -> Result<JobResult, OrchestratorError> {
        loop {
            let p = self.progress();
            tick(&p);
            if p.phase == "planned" {
                return Err(OrchestratorError::Planned);
            }
            if p.phase == "succeeded" {
                let mut s = self.state.lock().map_err(|_| OrchestratorError::Poisoned)?;
                return s.take_result().ok_or(OrchestratorError::ResultTaken);
            }
            if let Some(e) = p.error {
                return Err(OrchestratorError::JobFailed(e));
            }
            let _ = tokio::time::timeout(Duration::from_millis(100), self.changed.notified()).await;
        }
    }
}
