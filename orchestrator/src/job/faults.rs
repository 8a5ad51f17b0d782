//! Deaths and departures: a worker removed (dead or leaving) gives back its bags, its
//! services are adopted or wait for a replacement, and a failed job stops everyone.

use super::*;

impl State {
    /// A worker is gone: `clean` when it left after committing (its film is kept).
    pub fn remove(&mut self, id: u32, why: &str, clean: bool) {
        let Some(c) = self.conns.remove(&id) else {
            return;
        };
        self.leaves_round(id);
        if !clean {
            self.deaths += 1;
        }
        let what = format!(
            "worker {id} ({}, pid {}) {why}; it hosted {}",
            c.name,
            c.pid,
            names(&c.services)
        );
        self.departures.push(Departure {
            worker: c.name.clone(),
            what: what.clone(),
            dead: !clean,
        });
        self.event(what);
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
            Some(f) if clean && f.bags == c.accum.len() => p.retired.push(f.parts),
            f => {
                // Its samples are rendered again: its film is read by no assembly.
                self.stale.extend(
                    f.into_iter()
                        .flat_map(|f| f.parts)
                        .map(|p| (p.shard, p.key)),
                );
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
    pub(super) fn resubmit(&mut self) {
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
    pub(super) fn adopt_orphans(&mut self) {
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

    /// Fail the job: every worker is told to stop.
    pub fn fail(&mut self, msg: String) {
        if matches!(self.stage, Stage::Failed(_) | Stage::Succeeded) {
            return;
        }
        self.event(format!("job failed: {msg}"));
        self.stage = Stage::Failed(msg);
        self.stop_all("the job failed");
    }

    pub(super) fn stop_all(&mut self, why: &str) {
        let ids: Vec<u32> = self.conns.keys().copied().collect();
        for id in ids {
            self.send(id, stop(why));
        }
    }
}
