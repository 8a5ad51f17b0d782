//! The orchestrator's job state: registered workers, the current phase's scheduler, and
//! the rules for deaths, departures, film commits and phase changes. Every method runs
//! under one lock and does no I/O; messages to workers go into their unbounded channels.
//!
//! Exactly-once accounting: a bag's outputs enter the scheduler only with the accepted
//! acknowledgement of the bag, and an acknowledgement is accepted only from the worker
//! the bag is in the hand of. Sample bags stay on their shards after Accum processed them;
//! if that Accum worker dies, its film is dropped and they are queued again.

use crate::plan::{JobPlan, JobResult, PhaseResult, Progress};
use rayfarm_proto::v1::{AckRequest, Assignment, Bag, CommitFilm, Job, Stop, assignment};
use rayfarm_render::distributed::allocate::{Allocation, Fit, ServiceLoad, allocate_within};
use rayfarm_render::distributed::job::{
    RunStats, WorkerReport, apply_overrides, camera_bags, loads_of, profile_overrides, services_of,
};
use rayfarm_render::distributed::memory::{data_budget, load_peak_bytes};
use rayfarm_render::distributed::scheduler::{BagMeta, BagScheduler, JobStatus};
use rayfarm_render::distributed::service::Service;
use rayfarm_render::film::PixelBuffer;
use rayfarm_render::prepared::Manifest;
use rayfarm_render::render::Image;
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
    /// Services it was started for (a Kubernetes Deployment per service); empty: the
    /// orchestrator chooses.
    fixed: Vec<Service>,
    /// Its id in the current phase's scheduler.
    core: Option<u32>,
    services: Vec<Service>,
    /// Sample bags it accumulated this phase.
    accum: Vec<BagMeta>,
    /// Its latest committed film: (sums, counts, bags covered).
    film: Option<(PixelBuffer, Vec<u32>, usize)>,
    report: Option<WorkerReport>,
    reported: bool,
}

#[derive(Clone, Copy, PartialEq, Debug)]
enum Kind {
    Profile,
    Render,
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
    paths_done: u64,
    committing: bool,
    /// Bags to queue again once their service has a host.
    pending: Vec<BagMeta>,
    /// Films of Accum workers that left cleanly.
    retired: Vec<(PixelBuffer, Vec<u32>)>,
    /// Reports of workers that left or died before the phase ended.
    departed: Vec<WorkerReport>,
    start: Instant,
    deaths: u32,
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
    /// What happened.
    pub events: Vec<String>,
    /// Last time a bag was acknowledged (or the job started).
    pub last_progress: Instant,
    deaths: u32,
}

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
            events: Vec::new(),
            last_progress: Instant::now(),
            deaths: 0,
        }
    }

    fn event(&mut self, e: String) {
        tracing::info!(target: "rayfarm_orchestrator", "{e}");
        self.events.push(e);
    }

    /// Register a worker; returns its id.
    pub fn register(
        &mut self,
        name: String,
        pid: u32,
        metrics_addr: String,
        fixed: Vec<Service>,
    ) -> u32 {
        let id = self.next_id;
        self.next_id += 1;
        self.conns.insert(
            id,
            Conn {
                name,
                pid,
                metrics_addr,
                fixed,
                tx: None,
                last_seen: Instant::now(),
                core: None,
                services: Vec::new(),
                accum: Vec::new(),
                film: None,
                report: None,
                reported: false,
            },
        );
        id
    }

    /// A worker opened its assignment stream: start the job when all are here, or give a
    /// replacement the services of a dead worker.
    pub fn stream_opened(&mut self, id: u32, tx: Outbox) {
        let Some(c) = self.conns.get_mut(&id) else {
            let _ = tx.send(Err(Status::not_found(format!(
                "worker {id} is not registered"
            ))));
            return;
        };
        c.tx = Some(tx);
        c.last_seen = Instant::now();
        match self.stage {
            Stage::Waiting => {
                let ready: Vec<&Conn> = self.conns.values().filter(|c| c.tx.is_some()).collect();
                let fixed = !ready.is_empty() && ready.iter().all(|c| !c.fixed.is_empty());
                let start = if fixed {
                    // Workers of fixed services: start once every service has one.
                    services_of(&self.plan.manifest)
                        .iter()
                        .all(|s| ready.iter().any(|c| c.fixed.contains(s)))
                } else {
                    ready.len() >= self.plan.workers as usize
                };
                if start {
                    self.start_phase(if self.plan.profile.is_some() {
                        Kind::Profile
                    } else {
                        Kind::Render
                    });
                }
            }
            Stage::Running => {
                let fixed = self
                    .conns
                    .get(&id)
                    .map(|c| c.fixed.clone())
                    .unwrap_or_default();
                let services = if fixed.is_empty() {
                    self.vacant
                        .pop()
                        .unwrap_or_else(|| vec![Service::Trace(self.plan.manifest.root_treelet)])
                } else {
                    // A worker started for its services (a Deployment's pod) hosts them,
                    // filling the vacancy of a dead worker of the same services.
                    if let Some(i) = self.vacant.iter().position(|v| *v == fixed) {
                        self.vacant.remove(i);
                    }
                    fixed
                };
                self.join_phase(id, services);
                self.pump();
            }
            Stage::Succeeded | Stage::Failed(_) => {
                self.send(id, stop("the job is over"));
            }
        }
    }

    fn send(&self, id: u32, a: assignment::Kind) {
        if let Some(tx) = self.conns.get(&id).and_then(|c| c.tx.as_ref()) {
            let _ = tx.send(Ok(Assignment { kind: Some(a) }));
        }
    }

    fn job_for(&self, services: &[Service]) -> Job {
        let p = self.phase.as_ref();
        let m = p.map_or(&self.plan.manifest, |p| &p.manifest);
        Job {
            job_id: p.map_or(0, |p| p.job_id),
            store_url: self.plan.store_url.clone(),
            manifest_hash: self.plan.manifest_hash.clone(),
            width: m.film.resolution.x,
            height: m.film.resolution.y,
            spp: m.settings.spp,
            max_depth: m.settings.max_depth,
            bag_bytes: self.plan.bag_bytes,
            codec: self.plan.codec.clone(),
            shards: self.plan.shards.clone(),
            services: services.iter().map(|s| s.to_string()).collect(),
            phase: match p.map(|p| p.kind) {
                Some(Kind::Profile) => "profile".into(),
                _ => "render".into(),
            },
            worker_memory: self.plan.worker_memory.unwrap_or(0),
        }
    }

    /// The job for a worker that registers (no phase: it waits for its services).
    pub fn idle_job(&self) -> Job {
        Job {
            job_id: 0,
            ..self.job_for(&[])
        }
    }

    fn start_phase(&mut self, kind: Kind) {
        let mut manifest = self.plan.manifest.clone();
        if let (Kind::Profile, Some((w, d))) = (kind, self.plan.profile) {
            apply_overrides(&mut manifest, &profile_overrides(&self.plan.manifest, w, d));
        }
        let services = services_of(&self.plan.manifest);
        let live: Vec<u32> = self
            .conns
            .iter()
            .filter(|(_, c)| c.tx.is_some())
            .map(|(&id, _)| id)
            .collect();
        let fixed = live
            .iter()
            .any(|id| self.conns.get(id).is_some_and(|c| !c.fixed.is_empty()));
        // With fixed services the allocation sizes the Deployments (the whole budget);
        // otherwise it assigns services to the live workers.
        let n = if fixed {
            self.plan.workers.max(services.len() as u32)
        } else {
            live.len() as u32
        };
        let m = &self.plan.manifest;
        let bytes = |ss: &[Service]| load_peak_bytes(m, ss);
        let fit = self.plan.worker_memory.map(|b| Fit {
            bytes: &bytes,
            budget: data_budget(b),
        });
        let loads = match (kind, &self.profile) {
            (Kind::Render, Some((_, loads))) => loads.as_slice(),
            _ => &[],
        };
        let alloc = allocate_within(loads, &services, n, &self.plan.cost, fit.as_ref());
        let alloc = match alloc {
            Ok(a) => a,
            Err(e) => return self.fail(format!("allocation: {e}")),
        };
        let bags = camera_bags(&manifest);
        let paths_total = manifest.film.bounds.area() * manifest.settings.spp as u64;
        self.phase = Some(Phase {
            kind,
            job_id: job_id(),
            manifest,
            orch: BagScheduler::new(4),
            core_to_reg: HashMap::new(),
            inline: HashMap::new(),
            metas: HashMap::new(),
            paths_total,
            paths_done: 0,
            committing: false,
            pending: Vec::new(),
            retired: Vec::new(),
            departed: Vec::new(),
            start: Instant::now(),
            deaths: 0,
        });
        self.metrics.paths_total().set(paths_total as i64);
        self.stage = Stage::Running;
        self.last_progress = Instant::now();
        for c in self.conns.values_mut() {
            c.core = None;
            c.accum.clear();
            c.film = None;
            c.report = None;
            c.reported = false;
        }
        self.vacant.clear();
        for (i, id) in live.iter().enumerate() {
            let f = self
                .conns
                .get(id)
                .map(|c| c.fixed.clone())
                .unwrap_or_default();
            let s = if !f.is_empty() {
                f
            } else {
                alloc.workers.get(i).cloned().unwrap_or_default()
            };
            self.join_phase(*id, s);
        }
        self.event(format!(
            "{} phase: {} workers, {}",
            if kind == Kind::Profile {
                "profiling"
            } else {
                "render"
            },
            live.len(),
            alloc.summary()
        ));
        if kind == Kind::Render {
            self.allocation = Some(alloc);
        }
        let p = self.phase.as_mut().expect("phase just set");
        for b in bags {
            let m = BagMeta::from(&b);
            p.inline.insert(b.id, b.bytes);
            p.metas.insert(m.id, m.clone());
            if let Err(e) = p.orch.submit(None, m) {
                return self.fail(format!("camera work: {e}"));
            }
        }
        self.pump();
    }

    /// Put worker `id` into the current phase hosting `services`.
    fn join_phase(&mut self, id: u32, services: Vec<Service>) {
        let Some(p) = self.phase.as_mut() else { return };
        let core = p.orch.add_worker(services.clone());
        // Nothing in hand and no partial output (bags are sealed per batch): idle.
        let _ = p.orch.idle(core);
        p.core_to_reg.insert(core, id);
        if let Some(c) = self.conns.get_mut(&id) {
            c.core = Some(core);
            c.services = services.clone();
        }
        let job = self.job_for(&services);
        self.send(id, assignment::Kind::Reconfigure(job));
        // A worker joining during a commit round is asked too: the phase ends only when
        // every worker in it reported.
        if let Some(p) = self.phase.as_ref().filter(|p| p.committing) {
            let job_id = p.job_id;
            self.send(id, assignment::Kind::CommitFilm(CommitFilm { job_id }));
        }
        self.resubmit();
        self.update_worker_gauges();
    }

    /// Send every worker the bags it may hold.
    pub fn pump(&mut self) {
        let Some(p) = self.phase.as_mut() else { return };
        let limit = self.plan.in_hand.max(1);
        for (&id, c) in &self.conns {
            let (Some(core), Some(tx)) = (c.core, c.tx.as_ref()) else {
                continue;
            };
            while p.orch.worker(core).is_some_and(|w| w.in_hand < limit) {
                let Ok(Some(b)) = p.orch.take(core) else {
                    break;
                };
                let bag = Bag {
                    id: b.id,
                    service: b.dest.to_string(),
                    bytes: b.bytes,
                    inline: p.inline.get(&b.id).cloned().unwrap_or_default(),
                };
                if tx
                    .send(Ok(Assignment {
                        kind: Some(assignment::Kind::Bag(bag)),
                    }))
                    .is_err()
                {
                    // The reaper will find the closed stream.
                    let _ = id;
                    break;
                }
            }
        }
        let mut by_service: BTreeMap<String, i64> = BTreeMap::new();
        for s in services_of(&self.plan.manifest) {
            by_service.insert(s.to_string(), p.orch.queued(s) as i64);
        }
        for (s, n) in by_service {
            self.metrics.queue_bags(&s).set(n);
        }
    }

    fn update_worker_gauges(&self) {
        let mut counts: BTreeMap<(String, &str), i64> = BTreeMap::new();
        for s in services_of(&self.plan.manifest) {
            counts.insert((s.to_string(), "busy"), 0);
            counts.insert((s.to_string(), "idle"), 0);
        }
        let p = self.phase.as_ref();
        for c in self.conns.values() {
            let busy = match (p, c.core) {
                (Some(p), Some(core)) => p.orch.worker(core).is_some_and(|w| w.in_hand > 0),
                _ => false,
            };
            for s in &c.services {
                *counts
                    .entry((s.to_string(), if busy { "busy" } else { "idle" }))
                    .or_default() += 1;
            }
        }
        for ((s, st), n) in counts {
            self.metrics.workers(&s, st).set(n);
        }
    }

    /// Handle an acknowledgement; true if accepted.
    pub fn ack(&mut self, r: AckRequest) -> bool {
        let Some(c) = self.conns.get_mut(&r.worker_id) else {
            return false;
        };
        c.last_seen = Instant::now();
        let (Some(core), Some(p)) = (c.core, self.phase.as_mut()) else {
            return false;
        };
        // Every bag must be in its hand, each listed once (a repeat would enter the
        // Accum ledger twice).
        let distinct = r.bags.iter().collect::<HashSet<_>>().len() == r.bags.len();
        if p.job_id != r.job_id || !distinct || !r.bags.iter().all(|&b| p.orch.holds(core, b)) {
            return false;
        }
        if !r.error.is_empty() {
            let first = r.bags.first().copied().unwrap_or(0);
            let _ = p.orch.fail(core, first, &r.error);
            for &b in r.bags.iter().skip(1) {
                let _ = p.orch.ack(core, b);
            }
            self.check();
            return true;
        }
        for w in &r.produced {
            let Some(dest) = Service::parse(&w.service) else {
                let _ = p.orch.fail(
                    core,
                    r.bags[0],
                    &format!("bag for unknown service {}", w.service),
                );
                self.check();
                return true;
            };
            let m = rayfarm_proto::convert::bag_meta(w, dest);
            p.metas.insert(m.id, m.clone());
            if let Err(e) = p.orch.submit(Some(core), m) {
                let _ = p.orch.fail(core, r.bags[0], &e.to_string());
                self.check();
                return true;
            }
        }
        for &b in &r.bags {
            let _ = p.orch.ack(core, b);
            match p.metas.get(&b) {
                Some(m) if m.dest == Service::Accum => c.accum.push(m.clone()),
                _ => {
                    p.metas.remove(&b);
                    p.inline.remove(&b);
                }
            }
        }
        p.orch.paths_generated(r.paths_generated);
        p.orch.paths_finished(r.paths_finished);
        p.paths_done += r.paths_finished;
        if p.orch.worker(core).is_some_and(|w| w.in_hand == 0) {
            let _ = p.orch.idle(core);
        }
        self.metrics.paths_completed().inc_by(r.paths_finished);
        self.metrics.bags_processed().inc_by(r.bags.len() as u64);
        self.metrics.bags_enqueued().inc_by(r.produced.len() as u64);
        self.metrics
            .bytes_received()
            .inc_by(r.produced.iter().map(|m| m.bytes).sum());
        self.last_progress = Instant::now();
        self.pump();
        self.check();
        true
    }

    /// A worker is gone: `clean` when it left after committing (its film is kept).
    pub fn remove(&mut self, id: u32, why: &str, clean: bool) {
        let Some(c) = self.conns.remove(&id) else {
            return;
        };
        if !clean {
            self.deaths += 1;
        }
        self.event(format!(
            "worker {id} ({}, pid {}) {why}; it hosted {}",
            c.name,
            c.pid,
            names(&c.services)
        ));
        let Some(p) = self.phase.as_mut() else { return };
        if !clean {
            p.deaths += 1;
        }
        let Some(core) = c.core else { return };
        p.orch.remove_worker(core);
        p.core_to_reg.remove(&core);
        if let Some(r) = c.report.clone() {
            p.departed.push(r);
        }
        match c.film {
            Some((f, n, bags)) if clean && bags == c.accum.len() => p.retired.push((f, n)),
            _ => {
                if !c.accum.is_empty() {
                    let n = c.accum.len();
                    p.pending.extend(c.accum);
                    self.events
                        .push(format!("{n} sample bags of worker {id} queued again"));
                }
            }
        }
        if !clean {
            self.vacant.push(c.services.clone());
        }
        self.adopt_orphans();
        self.resubmit();
        self.pump();
        self.update_worker_gauges();
        self.check();
    }

    /// Queue again the bags waiting for a host of their service (after a death).
    fn resubmit(&mut self) {
        let Some(p) = self.phase.as_mut() else { return };
        let mut left = Vec::new();
        for m in std::mem::take(&mut p.pending) {
            if p.orch.submit(None, m.clone()).is_err() {
                left.push(m);
            }
        }
        p.pending = left;
    }

    /// Give services nobody hosts any more to the live worker with the fewest services.
    fn adopt_orphans(&mut self) {
        if !self.plan.adopt {
            return; // a replacement of the same service will come (its Deployment restarts it)
        }
        let Some(p) = self.phase.as_ref() else { return };
        let orphans = p.orch.unhosted();
        for s in orphans {
            let best = self
                .conns
                .iter()
                .filter(|(_, c)| c.core.is_some() && c.tx.is_some())
                .min_by_key(|(id, c)| (c.services.len(), **id))
                .map(|(&id, _)| id);
            let Some(id) = best else {
                return; // a replacement will take them
            };
            let (core, services) = {
                let c = self.conns.get_mut(&id).expect("chosen above");
                c.services.push(s);
                c.services.sort();
                (c.core.expect("filtered"), c.services.clone())
            };
            if let Some(p) = self.phase.as_mut() {
                let _ = p.orch.add_services(core, &[s]);
            }
            // A replacement that shows up later takes nothing it does not need.
            self.vacant.retain(|v| !v.contains(&s) || v.len() > 1);
            self.event(format!("worker {id} takes over {s}"));
            let job = self.job_for(&services);
            self.send(id, assignment::Kind::Reconfigure(job));
        }
    }

    /// A worker's phase report (and film).
    pub fn report(
        &mut self,
        id: u32,
        job_id: u64,
        report: WorkerReport,
        film: Option<(PixelBuffer, Vec<u32>, usize)>,
    ) {
        let Some(c) = self.conns.get_mut(&id) else {
            return;
        };
        if self.phase.as_ref().is_none_or(|p| p.job_id != job_id) {
            return;
        }
        c.report = Some(report);
        if let Some(f) = film {
            c.film = Some(f);
        }
        c.reported = true;
        self.check();
    }

    /// Advance the job: commit when the phase's work is done, end the phase when every
    /// worker reported.
    pub fn check(&mut self) {
        let Some(p) = self.phase.as_mut() else { return };
        match p.orch.status() {
            JobStatus::Failed(msg) => self.fail(msg),
            JobStatus::Running => p.committing = false,
            JobStatus::Complete if !p.pending.is_empty() => p.committing = false,
            JobStatus::Complete => {
                if !p.committing {
                    p.committing = true;
                    let job_id = p.job_id;
                    let ids: Vec<u32> = self.conns.keys().copied().collect();
                    for id in ids {
                        if let Some(c) = self.conns.get_mut(&id) {
                            c.reported = false;
                        }
                        self.send(id, assignment::Kind::CommitFilm(CommitFilm { job_id }));
                    }
                    return;
                }
                let all = self.conns.values().filter(|c| c.core.is_some()).all(|c| {
                    c.reported
                        && (c.accum.is_empty()
                            || c.film.as_ref().is_some_and(|f| f.2 == c.accum.len()))
                });
                if all {
                    self.end_phase();
                }
            }
        }
    }

    fn end_phase(&mut self) {
        let Some(p) = self.phase.take() else { return };
        let mut reports = p.departed;
        let mut film = PixelBuffer::new(p.manifest.film.bounds.size());
        let mut counts = vec![0u32; p.manifest.film.bounds.area() as usize];
        let mut merge = |f: &PixelBuffer, n: &[u32]| {
            film.merge(f);
            for (c, x) in counts.iter_mut().zip(n) {
                *c += x;
            }
        };
        for (f, n) in &p.retired {
            merge(f, n);
        }
        for c in self.conns.values_mut() {
            if c.core.is_none() {
                continue;
            }
            if let Some(r) = c.report.take() {
                reports.push(r);
            }
            if let Some((f, n, _)) = c.film.take() {
                merge(&f, &n);
            }
        }
        let seconds = p.start.elapsed().as_secs_f64();
        let run = RunStats::from_reports(&p.manifest, seconds, reports, p.orch.stats());
        let result = PhaseResult {
            run,
            deaths: p.deaths,
        };
        match p.kind {
            Kind::Profile => {
                let loads = loads_of(&result.run);
                self.event(format!("profiling done in {seconds:.2}s"));
                self.profile = Some((result, loads));
                self.start_phase(Kind::Render);
            }
            Kind::Render => {
                let size = p.manifest.film.bounds.size();
                let image = Image {
                    width: size.x,
                    height: size.y,
                    rgb: film.resolve(p.manifest.film.imaging_ratio),
                };
                self.event(format!("render done in {seconds:.2}s"));
                self.result = Some(JobResult {
                    image,
                    film,
                    sample_counts: counts,
                    allocation: self.allocation.clone().unwrap_or_else(|| Allocation {
                        workers: Vec::new(),
                        per_service: Vec::new(),
                        work: Vec::new(),
                    }),
                    profile: self.profile.take(),
                    render: result,
                    events: self.events.clone(),
                });
                self.stage = Stage::Succeeded;
                self.stop_all("the job succeeded");
            }
        }
    }

    /// Fail the job: every worker is told to stop.
    pub fn fail(&mut self, msg: String) {
        if matches!(self.stage, Stage::Failed(_) | Stage::Succeeded) {
            return;
        }
        self.event(format!("job failed: {msg}"));
        self.stage = Stage::Failed(msg);
        self.stop_all("the job failed");
    }

    fn stop_all(&mut self, why: &str) {
        let ids: Vec<u32> = self.conns.keys().copied().collect();
        for id in ids {
            self.send(id, stop(why));
        }
    }

    /// Take the result once the job succeeded.
    pub fn take_result(&mut self) -> Option<JobResult> {
        self.result.take()
    }

    /// The job's progress.
    pub fn progress(&self) -> Progress {
        let (phase, done, total) = match (&self.stage, &self.phase) {
            (Stage::Waiting, _) => ("waiting", 0, 0),
            (Stage::Running, Some(p)) => (
                if p.kind == Kind::Profile {
                    "profiling"
                } else {
                    "rendering"
                },
                p.paths_done,
                p.paths_total,
            ),
            (Stage::Running, None) => ("rendering", 0, 0),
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

#[cfg(test)]
mod tests;
