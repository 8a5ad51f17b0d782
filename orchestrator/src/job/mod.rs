//! The orchestrator's job state: registered workers, the current phase's scheduler, and
//! the rules for deaths, departures, film commits and phase changes. Every method runs
//! under one lock and does no I/O; messages to workers go into their unbounded channels.
//!
//! Exactly-once accounting: a bag's outputs enter the scheduler only with the accepted
//! acknowledgement of the bag, and an acknowledgement is accepted only from the worker
//! the bag is in the hand of. Sample bags stay on their shards after Accum processed them;
//! if that Accum worker dies, its film is dropped and they are queued again.
//!
//! The state is one [`State`]; its methods are grouped by what they decide:
//! `workers` (registry and streams), `phase` (phase start and end, assignment, the
//! watchdog), `ledger` (acknowledgements), `faults` (deaths, departures, adoption,
//! failure), `film` (commits) and `chunks` (a render in chunks of samples: previews, a
//! time limit). `tests` drives it with simulated workers.

use crate::assemble::{AssembleError, Assembled, Assembly};
use crate::journal::{self, EPOCH_SHIFT, Record, Resume};
use crate::plan::{Departure, JobPlan, JobResult, PhaseResult, Preview, Progress};
pub use film::FilmRef;
use rayfarm_proto::v1::{AckRequest, Assignment, Bag, CommitFilm, FilmPart, Job, Stop, assignment};
use rayfarm_render::distributed::allocate::{
    AllocError, Allocation, Fit, ServiceLoad, Sharing, allocate_with_everywhere, allocate_within,
    keep_resident,
};
use rayfarm_render::distributed::forecast::Plan;
use rayfarm_render::distributed::job::{
    RunStats, WorkerReport, apply_overrides, camera_bags, camera_bags_for, loads_of,
    profile_overrides, services_of,
};
use rayfarm_render::distributed::memory::{data_budget, fit_bytes, needs_paging};
use rayfarm_render::distributed::scheduler::{BagMeta, BagScheduler, JobStatus};
use rayfarm_render::distributed::service::Service;
use rayfarm_render::prepared::Manifest;
use rayfarm_telemetry::metrics::Scope;
use std::collections::{BTreeMap, HashMap, HashSet};
use std::time::Instant;
use tokio::sync::mpsc::UnboundedSender;
use tonic::Status;

/// The channel of a worker's assignment stream.
pub type Outbox = UnboundedSender<Result<Assignment, Status>>;

/// One registered worker.
pub struct Conn {
    /// Name in messages.
    pub name: String,
    /// Process id it reported.
    pub pid: u32,
    /// Its `/metrics` address.
    pub metrics_addr: String,
    /// Its assignment stream, once opened.
    pub tx: Option<Outbox>,
    /// Last heartbeat (or any call).
    pub last_seen: Instant,
    /// Services it was started for (`RAYFARM_SERVICES`); empty: the orchestrator
    /// chooses (the operator's pods, `--processes`).
    fixed: Vec<Service>,
    /// Its id in the current phase's scheduler.
    core: Option<u32>,
    services: Vec<Service>,
    /// Sample bags it accumulated this phase.
    accum: Vec<BagMeta>,
    /// Its latest committed film.
    film: Option<FilmRef>,
    report: Option<WorkerReport>,
    reported: bool,
}

#[derive(Clone, Copy, PartialEq, Debug)]
enum Kind {
    Profile,
    /// A plan-only job's trial of the render's allocation on the profile's paths (the
    /// traffic the forecast takes).
    Trial,
    Render,
}

impl Kind {
    /// The phase's name in events and in the workers' jobs.
    fn name(self) -> &'static str {
        match self {
            Kind::Profile => "profiling",
            Kind::Trial => "trial",
            Kind::Render => "render",
        }
    }
}

struct Phase {
    kind: Kind,
    job_id: u64,
    manifest: Manifest,
    orch: BagScheduler,
    core_to_reg: HashMap<u32, u32>,
    inline: HashMap<u64, Vec<u8>>,
    /// Metadata of bags in the system (sample bags stay after their acknowledgement).
    metas: HashMap<u64, BagMeta>,
    paths_total: u64,
    paths_generated: u64,
    paths_done: u64,
    /// Whether the commit round of the phase's work (or a chunk's) is out.
    committing: bool,
    /// Bags to queue again once their service has a host.
    pending: Vec<BagMeta>,
    /// Films of Accum workers that left cleanly.
    retired: Vec<Vec<FilmPart>>,
    /// Reports of workers that left or died before the phase ended.
    departed: Vec<WorkerReport>,
    start: Instant,
    deaths: u32,
    /// Acknowledgements journaled since the last snapshot.
    since_snapshot: usize,
}

/// A render phase over, its films being assembled: what the result will hold besides
/// the image, and the assembly until the server takes it.
struct Finishing {
    render: PhaseResult,
    assembly: Option<Assembly>,
    /// The phase's paths (all done).
    paths: u64,
}

/// Where the job is.
#[derive(Clone, Debug, PartialEq)]
pub enum Stage {
    /// Waiting for workers.
    Waiting,
    /// A phase runs.
    Running,
    /// Done.
    Succeeded,
    /// Failed with a message.
    Failed(String),
}

/// The whole orchestrator state.
pub struct State {
    /// The job.
    pub plan: JobPlan,
    /// The orchestrator's metrics.
    pub metrics: Scope,
    /// Registered workers by id.
    pub conns: BTreeMap<u32, Conn>,
    next_id: u32,
    phase: Option<Phase>,
    /// Where the job is.
    pub stage: Stage,
    vacant: Vec<Vec<Service>>,
    allocation: Option<Allocation>,
    profile: Option<(PhaseResult, Vec<ServiceLoad>)>,
    result: Option<JobResult>,
    /// A plan-only job's forecast of the render, once profiling made it.
    forecast: Option<Plan>,
    /// A render phase in chunks: where its schedule stands ([`JobPlan::chunks`]).
    chunks: Option<chunks::Chunks>,
    /// The latest preview of a render in chunks.
    preview: Option<Preview>,
    /// A preview's films to assemble (taken by the watchdog), and whether one is being
    /// assembled.
    previewing: Option<Assembly>,
    preview_pending: bool,
    /// The render phase is over and its films are being assembled.
    finishing: Option<Finishing>,
    /// Film parts no assembly will read: superseded by a later commit, of a worker that
    /// died or of a phase whose films are not read, or read into the image. Deleted from
    /// the shards once no assembly runs ([`State::take_garbage`]).
    stale: Vec<(u32, String)>,
    /// What happened.
    pub events: Vec<String>,
    /// The workers removed so far, in order.
    pub departures: Vec<Departure>,
    /// Last time a bag was acknowledged (or the job started).
    pub last_progress: Instant,
    deaths: u32,
    /// Where the render phase's durable state goes (none: it is not kept).
    journal: Option<journal::Outbox>,
    /// The render phase a journal left, to continue when the workers are here.
    resume: Option<Resume>,
    /// What the render manifest is ([`journal::fingerprint`]), computed once.
    fingerprint: u64,
    /// The journal record the last accepted acknowledgement must wait for before it is
    /// answered (taken by the gRPC handler).
    pub durable_at: Option<u64>,
}

/// Acknowledgements between two snapshots of the render phase, at least.
const SNAPSHOT_EVERY: usize = 512;

fn job_id() -> u64 {
    rand::random::<u64>() | 1
}

impl State {
    /// A job waiting for its workers.
    pub fn new(plan: JobPlan, metrics: Scope) -> State {
        State {
            plan,
            metrics,
            conns: BTreeMap::new(),
            next_id: 1,
            phase: None,
            stage: Stage::Waiting,
            vacant: Vec::new(),
            allocation: None,
            profile: None,
            result: None,
            forecast: None,
            chunks: None,
            preview: None,
            previewing: None,
            preview_pending: false,
            finishing: None,
            stale: Vec::new(),
            events: Vec::new(),
            departures: Vec::new(),
            last_progress: Instant::now(),
            deaths: 0,
            journal: None,
            resume: None,
            fingerprint: 0,
            durable_at: None,
        }
    }

    /// Keep the render phase's state durable through `outbox`; worker ids of this
    /// orchestrator start at `epoch << EPOCH_SHIFT`; `resume` is what a journal left:
    /// the render phase continues from it (its allocation, its bags) instead of
    /// profiling again.
    pub fn set_journal(&mut self, outbox: journal::Outbox, epoch: u64, resume: Option<Resume>) {
        self.journal = Some(outbox);
        self.fingerprint = journal::fingerprint(&self.plan.manifest);
        // Bag ids hold 23 bits of the worker id: epochs wrap after 511 restarts.
        self.next_id = ((((epoch - 1) % 511) + 1) << EPOCH_SHIFT) as u32;
        if let Some(r) = &resume {
            let workers = r.workers();
            self.allocation = Some(allocation_of(workers));
            let (_, done) = r.paths();
            self.event(format!(
                "continuing the render phase from its journal: {} bags in the system, {done} paths done",
                r.bags().len()
            ));
        }
        self.resume = resume;
    }

    /// Whether the job continues a render phase from a journal (no profiling).
    pub fn resuming(&self) -> bool {
        self.resume.is_some()
    }

    fn event(&mut self, e: String) {
        tracing::info!(target: "rayfarm_orchestrator", "{e}");
        self.events.push(e);
    }

    fn send(&self, id: u32, a: assignment::Kind) {
        if let Some(tx) = self.conns.get(&id).and_then(|c| c.tx.as_ref()) {
            let _ = tx.send(Ok(Assignment { kind: Some(a) }));
        }
    }

    /// A plan-only job's forecast ([`JobPlan::plan_only`]), once its profiling pass
    /// ended: the job is then over (`planned`), nothing rendered.
    pub fn forecast(&self) -> Option<Plan> {
        self.forecast.clone()
    }

    /// Take the result once the job succeeded.
    pub fn take_result(&mut self) -> Option<JobResult> {
        self.result.take()
    }

    /// The job's progress.
    pub fn progress(&self) -> Progress {
        let (phase, done, total) = match (&self.stage, &self.phase) {
            // A render continued from its journal shows how far it had got.
            (Stage::Waiting, _) if self.resume.is_some() => (
                "waiting",
                self.resume.as_ref().map_or(0, |r| r.paths().1),
                self.plan.manifest.film.bounds.area() * self.plan.manifest.settings.spp as u64,
            ),
            (Stage::Waiting, _) => ("waiting", 0, 0),
            (Stage::Running, Some(p)) => (
                // A plan's trial is part of planning: the job never renders.
                if p.kind == Kind::Render {
                    "rendering"
                } else {
                    "profiling"
                },
                p.paths_done,
                p.paths_total,
            ),
            // Assembling the image.
            (Stage::Running, None) if let Some(f) = &self.finishing => {
                ("rendering", f.paths, f.paths)
            }
            (Stage::Running, None) => ("rendering", 0, 0),
            (Stage::Succeeded, _) if self.forecast.is_some() => ("planned", 1, 1),
            (Stage::Succeeded, _) => ("succeeded", 1, 1),
            (Stage::Failed(_), _) => ("failed", 0, 0),
        };
        Progress {
            phase: phase.into(),
            paths_done: done,
            paths_total: total,
            workers: self.conns.len() as u32,
            deaths: self.deaths,
            error: match &self.stage {
                Stage::Failed(m) => Some(m.clone()),
                _ => None,
            },
        }
    }

    /// The allocation of the render phase, once profiling chose it.
    pub fn allocation(&self) -> Option<Allocation> {
        self.allocation.clone()
    }

    /// Pids of the workers hosting `service` in the current phase.
    pub fn pids_hosting(&self, service: &str) -> Vec<u32> {
        self.conns
            .values()
            .filter(|c| c.core.is_some() && c.services.iter().any(|s| s.to_string() == service))
            .map(|c| c.pid)
            .collect()
    }

    /// The current phase's job id (0: none).
    pub fn job_id(&self) -> u64 {
        self.phase.as_ref().map_or(0, |p| p.job_id)
    }

    /// Bags that must be on shards for the phase to finish: used by the film reader to
    /// check a committed film's coverage.
    pub fn accumulated(&self, id: u32) -> usize {
        self.conns.get(&id).map_or(0, |c| c.accum.len())
    }
}

/// An allocation as a journal recorded it: its workers (no measured work).
fn allocation_of(workers: Vec<Vec<Service>>) -> Allocation {
    let mut per: BTreeMap<Service, u32> = BTreeMap::new();
    for w in &workers {
        for s in w {
            *per.entry(*s).or_default() += 1;
        }
    }
    Allocation {
        workers,
        per_service: per.into_iter().collect(),
        work: Vec::new(),
    }
}

fn stop(reason: &str) -> assignment::Kind {
    assignment::Kind::Stop(Stop {
        reason: reason.into(),
    })
}

fn names(s: &[Service]) -> String {
    s.iter()
        .map(|s| s.to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

mod chunks;
mod faults;
mod film;
mod ledger;
mod phase;
mod workers;

#[cfg(test)]
mod tests;
