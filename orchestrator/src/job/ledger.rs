//! The exactly-once acknowledgement ledger: a batch's outputs enter the scheduler only
//! with the accepted acknowledgement of every bag in it, from the worker holding them.

use super::*;

impl State {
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
        // What the journal must hold of it: everything but a batch of sample bags
        // (they stay in the system whatever Accum did with them).
        let journaled = p.kind == Kind::Render
            && (!r.produced.is_empty()
                || r.paths_generated > 0
                || r.paths_finished > 0
                || r.bags
                    .iter()
                    .any(|b| p.metas.get(b).is_none_or(|m| m.dest != Service::Accum)));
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
        // A paging worker's cold treelets wait until it is out of other work.
        let cold = r.cold_treelets.iter().map(|&t| Service::Trace(t)).collect();
        let _ = p.orch.set_cold(core, cold);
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
        p.paths_generated += r.paths_generated;
        p.paths_done += r.paths_finished;
        self.durable_at = None;
        if journaled && let Some(j) = self.journal.as_mut() {
            self.durable_at = Some(j.send(Record::Ack(AckRequest {
                worker_id: r.worker_id,
                job_id: r.job_id,
                bags: r.bags.clone(),
                produced: r.produced.clone(),
                paths_generated: r.paths_generated,
                paths_finished: r.paths_finished,
                error: String::new(),
                cold_treelets: Vec::new(),
            })));
            p.since_snapshot += 1;
        }
        if p.orch.worker(core).is_some_and(|w| w.in_hand == 0) {
            let _ = p.orch.idle(core);
        }
        if p.since_snapshot >= SNAPSHOT_EVERY.max(p.metas.len() / 4) {
            self.snapshot();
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
}
