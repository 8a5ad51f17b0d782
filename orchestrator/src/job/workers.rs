//! The worker registry: registration, assignment streams, the job each worker is
//! configured for, late joiners, and the per-service worker gauges.

use super::*;

impl State {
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
                    // A render phase continued from its journal is not profiled again.
                    self.start_phase(if self.plan.profile.is_some() && self.resume.is_none() {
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

    pub(super) fn job_for(&self, services: &[Service]) -> Job {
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
                Some(Kind::Trial) => "trial".into(),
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

    /// Put worker `id` into the current phase hosting `services`.
    pub(super) fn join_phase(&mut self, id: u32, services: Vec<Service>) {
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

    pub(super) fn update_worker_gauges(&self) {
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
}
