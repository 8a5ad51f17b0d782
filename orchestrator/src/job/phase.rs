//! Phases: starting the profiling and render phases (allocation, camera bags),
//! handing queued bags to workers, the watchdog's checks, and the end of a phase.

use super::*;
use rayfarm_render::distributed::DistError;
use rayfarm_render::distributed::forecast::{Forecaster, ProfileRun, Runtime};
use rayfarm_render::distributed::job::trial_overrides;

/// Whether the phase is a render phase (the one a render in chunks chunks).
fn p_kind_render(p: &Option<Phase>) -> bool {
    p.as_ref().is_some_and(|p| p.kind == Kind::Render)
}

/// A pod started for its service hosts that one; workers given their services by the
/// orchestrator may host several, heavy services replicated.
fn sharing(fixed: bool) -> Sharing {
    if fixed {
        Sharing::OnePerWorker
    } else {
        Sharing::Balanced
    }
}

impl State {
    pub(super) fn start_phase(&mut self, kind: Kind) {
        let mut manifest = self.plan.manifest.clone();
        match (kind, &self.plan.profile) {
            (Kind::Profile, Some(pass)) => {
                apply_overrides(&mut manifest, &profile_overrides(&self.plan.manifest, pass));
            }
            (Kind::Trial, Some(pass)) => {
                let n = self.plan.workers as usize;
                apply_overrides(
                    &mut manifest,
                    &trial_overrides(&self.plan.manifest, pass, n),
                );
            }
            _ => {}
        }
        let live: Vec<u32> = self
            .conns
            .iter()
            .filter(|(_, c)| c.tx.is_some())
            .map(|(&id, _)| id)
            .collect();
        let fixed = live
            .iter()
            .any(|id| self.conns.get(id).is_some_and(|c| !c.fixed.is_empty()));
        let n = self.workers_to_allocate(fixed, live.len() as u32);
        // The render, and a plan's trial of it, allocate by the profile's loads.
        let loads = match (kind, &self.profile) {
            (Kind::Render | Kind::Trial, Some((_, loads))) => loads.clone(),
            _ => Vec::new(),
        };
        // A render phase continued from its journal keeps its allocation (its bags are
        // on the shards for those services).
        let resume = match kind {
            Kind::Render => self.resume.take(),
            _ => None,
        };
        let alloc = match &resume {
            Some(r) => self
                .paging(n, fixed)
                .map(|paging| (allocation_of(r.workers()), paging)),
            None => self.allocate(n, fixed, &loads),
        };
        let (alloc, paging) = match alloc {
            Ok(a) => a,
            Err(e) => return self.fail(format!("allocation: {e}")),
        };
        if paging {
            self.event(format!(
                "{} phase: {n} workers cannot hold the scene's treelets within their budgets; \
                 they page them in as rays need them",
                kind.name()
            ));
        }
        // A render in chunks sends one chunk's camera bags at a time (continued from a
        // journal: the chunk it recorded).
        self.chunks = match (kind, &self.plan.chunks) {
            (Kind::Render, Some(plan)) => {
                let recorded = resume
                    .as_ref()
                    .map(|r| &r.snapshot)
                    .filter(|s| s.chunk_end > s.chunk_start)
                    .map(|s| (s.chunk_start..s.chunk_end, s.render_seconds));
                Some(chunks::Chunks::new(
                    plan,
                    manifest.settings.spp,
                    manifest.film.bounds.area() as usize,
                    recorded,
                ))
            }
            _ => None,
        };
        let m = &self.plan.manifest;
        let cams = match &self.chunks {
            Some(c) => camera_bags_for(&manifest, c.current()),
            None => camera_bags(&manifest),
        };
        let (bags, paths) = match &resume {
            None => (cams.iter().map(BagMeta::from).collect::<Vec<_>>(), (0, 0)),
            Some(r) => {
                let mut bags = Vec::new();
                for w in r.bags() {
                    match Service::parse(&w.service) {
                        Some(dest) => bags.push(rayfarm_proto::convert::bag_meta(&w, dest)),
                        None => {
                            return self.fail(format!(
                                "the job's journal names an unknown service '{}'",
                                w.service
                            ));
                        }
                    }
                }
                (bags, r.paths())
            }
        };
        // Camera bags travel inline: their bytes are made here, never stored.
        let mut cameras: HashMap<u64, Vec<u8>> =
            cams.into_iter().map(|b| (b.id, b.bytes)).collect();
        let paths_total = manifest.film.bounds.area() * manifest.settings.spp as u64;
        self.phase = Some(Phase {
            kind,
            job_id: resume.as_ref().map_or_else(job_id, |r| r.snapshot.job_id),
            manifest,
            orch: BagScheduler::new(4),
            core_to_reg: HashMap::new(),
            inline: HashMap::new(),
            metas: HashMap::new(),
            paths_total,
            paths_generated: paths.0,
            paths_done: paths.1,
            committing: false,
            pending: Vec::new(),
            retired: Vec::new(),
            departed: Vec::new(),
            start: Instant::now(),
            deaths: 0,
            since_snapshot: 0,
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
        // Each worker takes the allocation's worker whose treelets it already holds the
        // most of (it keeps them resident: no reload at the profiling→render switch).
        let held: Vec<Vec<Service>> = live
            .iter()
            .map(|id| {
                self.conns
                    .get(id)
                    .map(|c| c.services.clone())
                    .unwrap_or_default()
            })
            .collect();
        let treelet_bytes = |s: Service| match s {
            Service::Trace(t) => m.treelets.get(t as usize).map_or(0, |t| t.bytes),
            _ => 0,
        };
        let slots = keep_resident(&held, &alloc.workers, &treelet_bytes);
        for (id, slot) in live.iter().zip(slots) {
            let f = self
                .conns
                .get(id)
                .map(|c| c.fixed.clone())
                .unwrap_or_default();
            let s = if !f.is_empty() {
                f
            } else {
                alloc.workers.get(slot).cloned().unwrap_or_default()
            };
            self.join_phase(*id, s);
        }
        self.event(format!(
            "{} phase: {} workers, {}",
            kind.name(),
            live.len(),
            alloc.summary()
        ));
        if kind == Kind::Render {
            self.allocation = Some(alloc);
        }
        let p = self.phase.as_mut().expect("phase just set");
        p.orch.paths_generated(paths.0);
        p.orch.paths_finished(paths.1);
        for m in bags {
            if let Some(bytes) = cameras.remove(&m.id) {
                p.inline.insert(m.id, bytes);
            }
            p.metas.insert(m.id, m.clone());
            if let Err(e) = p.orch.submit(None, m) {
                return self.fail(format!("camera work: {e}"));
            }
        }
        if kind == Kind::Render {
            self.snapshot();
        }
        self.pump();
    }

    /// Workers the allocation is made for: with fixed services (pods started for one)
    /// it sizes the Deployments, the whole budget; otherwise it assigns services to the
    /// `live` workers.
    fn workers_to_allocate(&self, fixed: bool, live: u32) -> u32 {
        if fixed {
            self.plan
                .workers
                .max(services_of(&self.plan.manifest).len() as u32)
        } else {
            live
        }
    }

    /// Whether `n` workers page their treelets (load each when rays need it): their
    /// budgets cannot hold them all.
    fn paging(&self, n: u32, fixed: bool) -> Result<bool, AllocError> {
        match self.plan.worker_memory {
            Some(b) => needs_paging(
                &self.plan.manifest,
                &services_of(&self.plan.manifest),
                n,
                &self.plan.cost,
                b,
                sharing(fixed),
            ),
            None => Ok(false),
        }
    }

    /// The allocation of `n` workers from the profiled `loads` (empty: an even split),
    /// within the workers' budgets, and whether they page: what the render phase runs,
    /// and what a plan forecasts for each worker count.
    pub(super) fn allocate(
        &self,
        n: u32,
        fixed: bool,
        loads: &[ServiceLoad],
    ) -> Result<(Allocation, bool), AllocError> {
        let m = &self.plan.manifest;
        let services = services_of(m);
        let paging = self.paging(n, fixed)?;
        let bytes = |ss: &[Service]| fit_bytes(m, ss, paging);
        let fit = self.plan.worker_memory.map(|b| Fit {
            bytes: &bytes,
            budget: data_budget(b),
        });
        let cost = &self.plan.cost;
        // Workers given their services here also hold the root treelet where the budget
        // allows, so that rays start where they are made.
        let alloc = if fixed || !self.plan.replicate_root {
            allocate_within(loads, &services, n, cost, fit.as_ref(), sharing(fixed))?
        } else {
            let root = Service::Trace(m.root_treelet);
            allocate_with_everywhere(loads, &services, n, cost, fit.as_ref(), root)?
        };
        Ok((alloc, paging))
    }

    /// The plan of a plan-only job from its profiling pass `run` and its trial: the
    /// render as the render phase would allocate it, on a cluster (a core for every
    /// worker), at the job's workers (its traffic and work from the trial, scaled) and at
    /// the count that would be fastest for no more CPU-hours (the model's alone: the
    /// trial ran on the job's workers; `asked` when the trial says no count is faster).
    fn plan_of(
        &self,
        run: &RunStats,
        loads: &[ServiceLoad],
        trial: &RunStats,
    ) -> Result<Plan, DistError> {
        let m = &self.plan.manifest;
        let depth = self
            .plan
            .profile
            .as_ref()
            .and_then(|p| profile_overrides(m, p).max_depth)
            .unwrap_or(m.settings.max_depth);
        // Pods started for one service each size the Deployments; otherwise the job's
        // workers are given their services.
        let fixed = self.conns.values().any(|c| !c.fixed.is_empty());
        let n = self.workers_to_allocate(fixed, self.plan.workers);
        let profile = ProfileRun {
            run,
            loads,
            depth,
            // Each profiling worker ran on a core of its own.
            cores: run.workers.len().max(1) as u32,
        };
        let paging = self.paging(n, fixed)?;
        let fc = Forecaster::new(m, &profile, Runtime::Cluster, paging);
        let mut plan = fc.plan(n, &|k| Ok(self.allocate(k, fixed, loads)?.0))?;
        fc.with_trial(&mut plan.asked, trial);
        let (a, f) = (&plan.asked, &plan.fastest_at_same_cost);
        if f.workers == a.workers
            || f.cpu_hours > a.cpu_hours * (1.0 + 1e-9)
            || f.render_seconds >= a.render_seconds
        {
            plan.fastest_at_same_cost = plan.asked.clone();
        }
        Ok(plan)
    }

    /// Journal the render phase's whole state (it replaces the journal): at its start,
    /// and then every [`SNAPSHOT_EVERY`] acknowledgements or a quarter of the bags in
    /// the system, whichever is more, so that replaying stays proportional to the state.
    pub(super) fn snapshot(&mut self) {
        let (Some(p), Some(j)) = (self.phase.as_mut(), self.journal.as_mut()) else {
            return;
        };
        let mut bags: Vec<rayfarm_proto::v1::BagMeta> = p
            .metas
            .values()
            .map(rayfarm_proto::v1::BagMeta::from)
            .collect();
        bags.sort_by_key(|b| b.id);
        let workers = self
            .allocation
            .as_ref()
            .map(|a| {
                a.workers
                    .iter()
                    .map(|w| {
                        let names: Vec<String> = w.iter().map(Service::to_string).collect();
                        names.join("+")
                    })
                    .collect()
            })
            .unwrap_or_default();
        p.since_snapshot = 0;
        j.send(Record::Snapshot(rayfarm_proto::v1::JournalSnapshot {
            job_id: p.job_id,
            fingerprint: self.fingerprint,
            workers,
            bags,
            paths_generated: p.paths_generated,
            paths_finished: p.paths_done,
            chunk_start: self.chunks.as_ref().map_or(0, |c| c.current().start),
            chunk_end: self.chunks.as_ref().map_or(0, |c| c.current().end),
            render_seconds: self.chunks.as_ref().map_or(0.0, |c| c.seconds()),
        }));
    }

    /// Send every worker the bags it may hold, one bag per worker in turn: a worker
    /// taking all it may hold at once would leave the others only their few
    /// pre-assigned bags (the 240 camera bags of a render all went to the first of two
    /// workers, which then worked while the other waited for its output).
    pub fn pump(&mut self) {
        let Some(p) = self.phase.as_mut() else { return };
        let limit = self.plan.in_hand.max(1);
        let mut open: Vec<(u32, u32)> = self
            .conns
            .iter()
            .filter(|(_, c)| c.tx.is_some())
            .filter_map(|(&id, c)| c.core.map(|core| (id, core)))
            .collect();
        while !open.is_empty() {
            open.retain(|&(id, core)| {
                let Some(tx) = self.conns.get(&id).and_then(|c| c.tx.as_ref()) else {
                    return false;
                };
                if p.orch.worker(core).is_none_or(|w| w.in_hand >= limit) {
                    return false;
                }
                let Ok(Some(b)) = p.orch.take(core) else {
                    return false;
                };
                let bag = Bag {
                    id: b.id,
                    service: b.dest.to_string(),
                    bytes: b.bytes,
                    inline: p.inline.get(&b.id).cloned().unwrap_or_default(),
                };
                // A closed stream: the reaper will find it.
                tx.send(Ok(Assignment {
                    kind: Some(assignment::Kind::Bag(bag)),
                }))
                .is_ok()
            });
        }
        let mut by_service: BTreeMap<String, i64> = BTreeMap::new();
        for s in services_of(&self.plan.manifest) {
            by_service.insert(s.to_string(), p.orch.queued(s) as i64);
        }
        for (s, n) in by_service {
            self.metrics.queue_bags(&s).set(n);
        }
    }

    /// Advance the job: commit when the phase's work is done, end the phase when every
    /// worker reported.
    pub fn check(&mut self) {
        self.check_round();
        let render = p_kind_render(&self.phase);
        let Some(p) = self.phase.as_ref() else { return };
        let status = p.orch.status();
        if matches!(status, JobStatus::Complete) && p.pending.is_empty() && render {
            // A render in chunks goes on with the next chunk where it can.
            if self.chunk_work_done() {
                return;
            }
        }
        let Some(p) = self.phase.as_mut() else { return };
        match status {
            JobStatus::Failed(msg) => self.fail(msg),
            JobStatus::Running => p.committing = false,
            JobStatus::Complete if !p.pending.is_empty() => p.committing = false,
            JobStatus::Complete => {
                if !p.committing {
                    p.committing = true;
                    self.commit_round();
                    return;
                }
                let all = self.conns.values().filter(|c| c.core.is_some()).all(|c| {
                    c.reported
                        && (c.accum.is_empty()
                            || c.film.as_ref().is_some_and(|f| f.bags == c.accum.len()))
                });
                // A render in chunks that waited for this chunk's image assembles it
                // first, unless its schedule said stop.
                if all && !(render && self.chunk_done()) {
                    self.end_phase();
                }
            }
        }
    }

    /// Ask every worker to commit its film of the phase so far (each reports again);
    /// the workers of the phase and the sample bags each commit must cover.
    pub(super) fn commit_round(&mut self) -> Vec<(u32, usize)> {
        let Some(job_id) = self.phase.as_ref().map(|p| p.job_id) else {
            return Vec::new();
        };
        let mut targets = Vec::new();
        let ids: Vec<u32> = self.conns.keys().copied().collect();
        for id in ids {
            if let Some(c) = self.conns.get_mut(&id) {
                c.reported = false;
                if c.core.is_some() {
                    targets.push((id, c.accum.len()));
                }
            }
            self.send(id, assignment::Kind::CommitFilm(CommitFilm { job_id }));
        }
        targets
    }

    pub(super) fn end_phase(&mut self) {
        let Some(p) = self.phase.take() else { return };
        let mut reports = p.departed;
        let mut films = p.retired;
        for c in self.conns.values_mut() {
            if c.core.is_none() {
                continue;
            }
            if let Some(r) = c.report.take() {
                reports.push(r);
            }
            if let Some(f) = c.film.take() {
                films.push(f.parts);
            }
        }
        let seconds = p.start.elapsed().as_secs_f64();
        let mut run = RunStats::from_reports(&p.manifest, seconds, reports, p.orch.stats());
        if let (Kind::Render, Some(c)) = (p.kind, &self.chunks) {
            run.spp = c.outcome().0;
        }
        let result = PhaseResult {
            run,
            deaths: p.deaths,
        };
        if p.kind != Kind::Render {
            // Its films are not read (its image is not output).
            let parts = films.drain(..).flatten().map(|p| (p.shard, p.key));
            self.stale.extend(parts);
        }
        match p.kind {
            Kind::Profile => {
                // Profiling measures loads.
                let loads = loads_of(&result.run);
                self.event(format!("profiling done in {seconds:.2}s"));
                self.profile = Some((result, loads));
                // A plan measures the render's allocation on a trial first.
                self.start_phase(if self.plan.plan_only {
                    Kind::Trial
                } else {
                    Kind::Render
                });
            }
            Kind::Trial => {
                self.event(format!("trial done in {seconds:.2}s"));
                let forecast = match &self.profile {
                    Some((profile, loads)) => self.plan_of(&profile.run, loads, &result.run),
                    None => return self.fail("a plan's trial ran without a profile".into()),
                };
                match forecast {
                    Ok(plan) => {
                        let a = &plan.asked;
                        self.event(format!(
                            "planned: {} workers ({}), {:.1} s, {:.4} CPU-hours, {:.0} ray transfers, {:.0} bytes on the wire",
                            a.workers,
                            a.allocation_summary,
                            a.render_seconds,
                            a.cpu_hours,
                            a.ray_transfers,
                            a.wire_bytes
                        ));
                        self.forecast = Some(plan);
                        self.stage = Stage::Succeeded;
                        self.stop_all("the job was a plan: nothing is rendered");
                    }
                    Err(e) => self.fail(format!("forecasting the render: {e}")),
                }
            }
            Kind::Render => {
                let size = p.manifest.film.bounds.size();
                self.event(format!("render done in {seconds:.2}s"));
                // Every sample counted once is checked as the films are read: a film that
                // says otherwise is never output.
                let spp = self
                    .chunks
                    .as_ref()
                    .map_or(p.manifest.settings.spp, |c| c.outcome().0);
                let assembly = Assembly {
                    size: (size.x, size.y),
                    spp,
                    imaging_ratio: p.manifest.film.imaging_ratio,
                    films,
                    weights: false,
                };
                self.finishing = Some(Finishing {
                    render: result,
                    assembly: Some(assembly),
                    paths: p.paths_total,
                });
            }
        }
    }
}
