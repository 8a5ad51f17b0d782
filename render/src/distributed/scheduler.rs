//! The bag scheduler: decides which worker processes each ray bag, and when a job is done.
//!
//! Only bag *metadata* lives here (payloads are stored elsewhere), so the scheduler stays
//! small and every call is cheap: per-service FIFO queues feed bounded per-worker inboxes,
//! and each bag goes to the least-loaded worker hosting its service. Completion is decided
//! exactly (no timeouts): everything drained, every worker idle, and path counts balanced.
//!
//! A worker that pages its treelets reports which of its services it does not hold loaded
//! ([`BagScheduler::set_cold`]). Their bags wait while it has others to do, and go to it
//! together, one service at a time, when it runs out of work: each load then serves a
//! whole queue, where handing bags over in arrival order would load a treelet for almost
//! every bag.

use std::collections::{BTreeMap, BTreeSet, HashMap, HashSet, VecDeque};

use serde::Serialize;

use super::bag::SealedBag;
use super::service::Service;

/// Identifies a worker for the lifetime of an [`BagScheduler`] (never reused).
pub type WorkerId = u32;
/// Identifies a ray bag; unique among the bags currently in the system.
pub type BagId = u64;

/// What the scheduler needs to know about a bag: where it goes and how heavy it is.
#[derive(Clone, Debug, PartialEq)]
pub struct BagMeta {
    /// Unique bag id.
    pub id: BagId,
    /// The service that must process the bag.
    pub dest: Service,
    /// Number of records in the bag.
    pub records: u32,
    /// Number of rays carried by those records.
    pub rays: u32,
    /// Uncompressed payload size.
    pub raw_bytes: u64,
    /// Payload size as transferred; this is the load measure used for balancing.
    pub bytes: u64,
}

impl From<&SealedBag> for BagMeta {
    /// What the scheduler keeps of a sealed bag (every runtime submits bags this way).
    fn from(b: &SealedBag) -> Self {
        BagMeta {
            id: b.id,
            dest: b.dest,
            records: b.count,
            rays: b.rays,
            raw_bytes: b.raw_bytes,
            bytes: b.bytes.len() as u64,
        }
    }
}

/// Where a job stands, so the driver knows when to stop (or why it must).
#[derive(Clone, Debug, PartialEq)]
pub enum JobStatus {
    /// Work remains (queued, assigned, in hand) or some worker is not idle yet.
    Running,
    /// Everything drained, all workers idle, and every generated path finished.
    Complete,
    /// The job cannot complete correctly; the message says why.
    Failed(String),
}

/// Misuse of the scheduler API; returned instead of panicking so a bad peer cannot crash it.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum SchedulerError {
    /// The worker id is not (or no longer) registered.
    #[error("unknown worker {0}")]
    UnknownWorker(WorkerId),
    /// The worker acked/failed a bag it does not hold.
    #[error("bag {bag:016x} is not in the hand of worker {worker}")]
    NotInHand {
        /// The calling worker.
        worker: WorkerId,
        /// The bag it claimed to hold.
        bag: BagId,
    },
    /// No registered worker hosts the bag's destination service.
    #[error("no worker hosts service {0}")]
    NoWorkerFor(Service),
    /// A bag with this id is already queued, assigned or in hand.
    #[error("bag {0:016x} is already in the system")]
    DuplicateBag(BagId),
    /// The worker declared itself idle while still holding bags.
    #[error("worker {worker} cannot be idle while holding {bags} bag(s)")]
    StillHolding {
        /// The calling worker.
        worker: WorkerId,
        /// How many bags it still holds.
        bags: usize,
    },
}

/// Traffic counters of one service, for profiling (feeds worker allocation) and reports.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct ServiceStats {
    /// Bags submitted to the service.
    pub bags_submitted: u64,
    /// Bags acked by a worker of the service.
    pub bags_processed: u64,
    /// Bags reported failed.
    pub bags_failed: u64,
    /// Records in submitted bags.
    pub records: u64,
    /// Rays in submitted bags.
    pub rays: u64,
    /// Uncompressed bytes of submitted bags.
    pub raw_bytes: u64,
    /// Transferred bytes of submitted bags.
    pub bytes: u64,
}

impl ServiceStats {
    fn add(&mut self, o: &ServiceStats) {
        self.bags_submitted += o.bags_submitted;
        self.bags_processed += o.bags_processed;
        self.bags_failed += o.bags_failed;
        self.records += o.records;
        self.rays += o.rays;
        self.raw_bytes += o.raw_bytes;
        self.bytes += o.bytes;
    }
}

/// Counters of one worker (kept after it is removed), to spot stragglers and imbalance.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct WorkerStats {
    /// Bags the worker submitted (its output).
    pub bags_submitted: u64,
    /// Bags the worker acked.
    pub bags_processed: u64,
    /// Records in the bags it acked.
    pub records: u64,
}

/// A serializable snapshot of the scheduler's counters for logs and job reports.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct SchedulerStats {
    /// Per service, keyed by the service's `Display` form (e.g. `trace[3]`).
    pub services: BTreeMap<String, ServiceStats>,
    /// Per worker id.
    pub workers: BTreeMap<WorkerId, WorkerStats>,
    /// Sum over all services.
    pub total: ServiceStats,
    /// Ids of bags reported failed, in report order.
    pub failed_bags: Vec<BagId>,
}

/// A read-only view of one worker's scheduling state, for monitoring and tests.
#[derive(Clone, Debug, PartialEq)]
pub struct WorkerInfo {
    /// Services the worker hosts (sorted).
    pub services: Vec<Service>,
    /// Ids of bags assigned but not yet taken, oldest first.
    pub inbox: Vec<BagId>,
    /// Number of bags taken but not yet acked/failed.
    pub in_hand: usize,
    /// Bytes of inbox plus in-hand bags (the balancing load).
    pub load_bytes: u64,
    /// Whether the worker has declared itself idle since its last successful take.
    pub idle: bool,
}

struct Worker {
    services: Vec<Service>,
    inbox: VecDeque<BagMeta>,
    /// Bag id -> (take sequence number, bag); the sequence restores take order on requeue.
    in_hand: HashMap<BagId, (u64, BagMeta)>,
    load_bytes: u64,
    idle: bool,
    /// Services it hosts but does not hold loaded now (a paging worker), as it last said.
    cold: BTreeSet<Service>,
}

impl Worker {
    fn load_bags(&self) -> usize {
        self.inbox.len() + self.in_hand.len()
    }
}

/// The scheduler state of one job; see the module docs.
pub struct BagScheduler {
    inbox_depth: usize,
    next_worker: WorkerId,
    take_seq: u64,
    workers: BTreeMap<WorkerId, Worker>,
    hosts: BTreeMap<Service, BTreeSet<WorkerId>>,
    queues: BTreeMap<Service, VecDeque<BagMeta>>,
    live: HashSet<BagId>,
    paths_generated: u64,
    paths_finished: u64,
    failure: Option<String>,
    service_stats: BTreeMap<Service, ServiceStats>,
    worker_stats: BTreeMap<WorkerId, WorkerStats>,
    failed_bags: Vec<BagId>,
}

impl BagScheduler {
    /// Creates an empty scheduler; `inbox_depth` (clamped to at least 1) bounds how many
    /// bags may be assigned to a worker ahead of it taking them (prefetch depth).
    pub fn new(inbox_depth: usize) -> Self {
        BagScheduler {
            inbox_depth: inbox_depth.max(1),
            next_worker: 0,
            take_seq: 0,
            workers: BTreeMap::new(),
            hosts: BTreeMap::new(),
            queues: BTreeMap::new(),
            live: HashSet::new(),
            paths_generated: 0,
            paths_finished: 0,
            failure: None,
            service_stats: BTreeMap::new(),
            worker_stats: BTreeMap::new(),
            failed_bags: Vec::new(),
        }
    }

    /// Registers a worker hosting `services` and returns its new id. A new worker is not
    /// idle: it must call [`BagScheduler::idle`] once it has nothing to do, so a job cannot
    /// be declared complete before every worker has confirmed it flushed its output.
    pub fn add_worker(&mut self, mut services: Vec<Service>) -> WorkerId {
        services.sort();
        services.dedup();
        let id = self.next_worker;
        self.next_worker = self.next_worker.wrapping_add(1);
        for &s in &services {
            self.hosts.entry(s).or_default().insert(id);
            self.queues.entry(s).or_default();
        }
        self.workers.insert(
            id,
            Worker {
                services,
                inbox: VecDeque::new(),
                in_hand: HashMap::new(),
                load_bytes: 0,
                idle: false,
                cold: BTreeSet::new(),
            },
        );
        self.worker_stats.entry(id).or_default();
        self.assign();
        id
    }

    /// Adds services to a live worker (it took over those of a worker that died) and
    /// assigns their queued bags. Unknown ids are an error.
    pub fn add_services(
        &mut self,
        w: WorkerId,
        services: &[Service],
    ) -> Result<(), SchedulerError> {
        let worker = self.worker_mut(w)?;
        for &s in services {
            if !worker.services.contains(&s) {
                worker.services.push(s);
            }
        }
        worker.services.sort();
        for &s in services {
            self.hosts.entry(s).or_default().insert(w);
            self.queues.entry(s).or_default();
        }
        self.assign();
        Ok(())
    }

    /// Services that have queued bags, or are known, but no live host.
    pub fn unhosted(&self) -> Vec<Service> {
        self.queues
            .keys()
            .filter(|s| !self.hosts.contains_key(s))
            .copied()
            .collect()
    }

    /// Whether `bag` is in the hand of worker `w` (taken, not yet acked or failed).
    pub fn holds(&self, w: WorkerId, bag: BagId) -> bool {
        self.workers
            .get(&w)
            .is_some_and(|wk| wk.in_hand.contains_key(&bag))
    }

    /// Ids of the registered workers.
    pub fn worker_ids(&self) -> Vec<WorkerId> {
        self.workers.keys().copied().collect()
    }

    /// Forgets a dead worker. Its in-hand bags (in take order) then its inbox bags go back
    /// to the front of their service queues, so they are redone first; returns their ids.
    /// Bags of a service nobody hosts any more stay queued until a host is added.
    /// Unknown ids return an empty list.
    pub fn remove_worker(&mut self, w: WorkerId) -> Vec<BagId> {
        let Some(worker) = self.workers.remove(&w) else {
            return Vec::new();
        };
        self.hosts.retain(|_, set| {
            set.remove(&w);
            !set.is_empty()
        });
        let mut held: Vec<(u64, BagMeta)> = worker.in_hand.into_values().collect();
        held.sort_by_key(|(seq, _)| *seq);
        let bags: Vec<BagMeta> = held
            .into_iter()
            .map(|(_, b)| b)
            .chain(worker.inbox)
            .collect();
        let ids = bags.iter().map(|b| b.id).collect();
        for bag in bags.into_iter().rev() {
            self.queues.entry(bag.dest).or_default().push_front(bag);
        }
        self.assign();
        ids
    }

    /// Enters a bag produced by worker `from` (or job input when `None`) into its service
    /// queue. Fails if `from` is unknown, nobody hosts `bag.dest`, or the id is in use.
    pub fn submit(&mut self, from: Option<WorkerId>, bag: BagMeta) -> Result<(), SchedulerError> {
        if let Some(f) = from.filter(|f| !self.workers.contains_key(f)) {
            return Err(SchedulerError::UnknownWorker(f));
        }
        if !self.hosts.contains_key(&bag.dest) {
            return Err(SchedulerError::NoWorkerFor(bag.dest));
        }
        if !self.live.insert(bag.id) {
            return Err(SchedulerError::DuplicateBag(bag.id));
        }
        if let Some(f) = from {
            self.worker_stats.entry(f).or_default().bags_submitted += 1;
        }
        let st = self.service_stats.entry(bag.dest).or_default();
        st.bags_submitted += 1;
        st.records += u64::from(bag.records);
        st.rays += u64::from(bag.rays);
        st.raw_bytes += bag.raw_bytes;
        st.bytes += bag.bytes;
        self.queues.entry(bag.dest).or_default().push_back(bag);
        self.assign();
        Ok(())
    }

    /// Runs assignment, then hands `w` the oldest bag in its inbox (now in hand), or `None`
    /// if its inbox is empty. A returned bag clears the worker's idle flag.
    pub fn take(&mut self, w: WorkerId) -> Result<Option<BagMeta>, SchedulerError> {
        self.worker_mut(w)?;
        self.assign();
        let seq = self.take_seq;
        let worker = self.worker_mut(w)?;
        let Some(bag) = worker.inbox.pop_front() else {
            return Ok(None);
        };
        worker.idle = false;
        worker.in_hand.insert(bag.id, (seq, bag.clone()));
        self.take_seq += 1;
        Ok(Some(bag))
    }

    /// Records that `w` finished processing `bag` (its output already submitted).
    pub fn ack(&mut self, w: WorkerId, bag: BagId) -> Result<(), SchedulerError> {
        let meta = self.release(w, bag)?;
        let st = self.service_stats.entry(meta.dest).or_default();
        st.bags_processed += 1;
        let ws = self.worker_stats.entry(w).or_default();
        ws.bags_processed += 1;
        ws.records += u64::from(meta.records);
        self.assign();
        Ok(())
    }

    /// Records that `bag` is unusable (e.g. corrupt payload); the job fails, and the first
    /// failure's message is kept.
    pub fn fail(&mut self, w: WorkerId, bag: BagId, reason: &str) -> Result<(), SchedulerError> {
        let meta = self.release(w, bag)?;
        self.service_stats.entry(meta.dest).or_default().bags_failed += 1;
        self.failed_bags.push(bag);
        if self.failure.is_none() {
            self.failure = Some(format!("bag {bag:016x} failed on worker {w}: {reason}"));
        }
        self.assign();
        Ok(())
    }

    /// Declares that `w` has flushed all partial output and holds no bag; required from
    /// every worker before the job can complete. Cleared by the next successful take.
    pub fn idle(&mut self, w: WorkerId) -> Result<(), SchedulerError> {
        let worker = self.worker_mut(w)?;
        if !worker.in_hand.is_empty() {
            return Err(SchedulerError::StillHolding {
                worker: w,
                bags: worker.in_hand.len(),
            });
        }
        worker.idle = true;
        Ok(())
    }

    /// Counts camera paths started, to check on completion that none was lost.
    pub fn paths_generated(&mut self, n: u64) {
        self.paths_generated = self.paths_generated.saturating_add(n);
    }

    /// Counts camera paths terminated (accumulated), the counterpart of `paths_generated`.
    pub fn paths_finished(&mut self, n: u64) {
        self.paths_finished = self.paths_finished.saturating_add(n);
    }

    /// The job state. Complete exactly when not failed, all queues and inboxes are empty,
    /// nothing is in hand, every worker is idle and the path counts match; quiet with
    /// mismatched path counts is a failure (paths were lost or double-counted).
    pub fn status(&self) -> JobStatus {
        if let Some(f) = &self.failure {
            return JobStatus::Failed(f.clone());
        }
        let quiet = self.queues.values().all(VecDeque::is_empty)
            && self
                .workers
                .values()
                .all(|w| w.idle && w.inbox.is_empty() && w.in_hand.is_empty());
        if !quiet {
            JobStatus::Running
        } else if self.paths_generated == self.paths_finished {
            JobStatus::Complete
        } else {
            JobStatus::Failed(format!(
                "job went quiet with {} paths generated, {} finished",
                self.paths_generated, self.paths_finished
            ))
        }
    }

    /// Whether `w` has a bag in its inbox or could be assigned one now; lets an embedded
    /// worker choose between taking and waiting. False for unknown workers.
    pub fn has_work_for(&self, w: WorkerId) -> bool {
        let Some(worker) = self.workers.get(&w) else {
            return false;
        };
        !worker.inbox.is_empty()
            || (worker.inbox.len() < self.inbox_depth
                && worker
                    .services
                    .iter()
                    .any(|s| self.queues.get(s).is_some_and(|q| !q.is_empty())))
    }

    /// Record which of its services worker `w` does not hold loaded now (it pages its
    /// treelets; empty: it holds them all). Their bags go to it only when it is out of
    /// work, one service's at a time. Unknown ids are an error.
    pub fn set_cold(&mut self, w: WorkerId, cold: BTreeSet<Service>) -> Result<(), SchedulerError> {
        self.worker_mut(w)?.cold = cold;
        self.assign();
        Ok(())
    }

    /// Bags waiting in `s`'s queue, not yet assigned to any worker (backlog monitoring).
    pub fn queued(&self, s: Service) -> usize {
        self.queues.get(&s).map_or(0, VecDeque::len)
    }

    /// A snapshot of `w`'s scheduling state, or `None` if unknown.
    pub fn worker(&self, w: WorkerId) -> Option<WorkerInfo> {
        self.workers.get(&w).map(|wk| WorkerInfo {
            services: wk.services.clone(),
            inbox: wk.inbox.iter().map(|b| b.id).collect(),
            in_hand: wk.in_hand.len(),
            load_bytes: wk.load_bytes,
            idle: wk.idle,
        })
    }

    /// The traffic counters so far, serializable for job reports and allocation profiling.
    pub fn stats(&self) -> SchedulerStats {
        let mut total = ServiceStats::default();
        let services = self
            .service_stats
            .iter()
            .map(|(s, st)| {
                total.add(st);
                (s.to_string(), st.clone())
            })
            .collect();
        SchedulerStats {
            services,
            workers: self.worker_stats.clone(),
            total,
            failed_bags: self.failed_bags.clone(),
        }
    }

    fn worker_mut(&mut self, w: WorkerId) -> Result<&mut Worker, SchedulerError> {
        self.workers
            .get_mut(&w)
            .ok_or(SchedulerError::UnknownWorker(w))
    }

    /// Removes `bag` from `w`'s hand and from the live set.
    fn release(&mut self, w: WorkerId, bag: BagId) -> Result<BagMeta, SchedulerError> {
        let worker = self.worker_mut(w)?;
        let (_, meta) = worker
            .in_hand
            .remove(&bag)
            .ok_or(SchedulerError::NotInHand { worker: w, bag })?;
        worker.load_bytes = worker.load_bytes.saturating_sub(meta.bytes);
        self.live.remove(&bag);
        Ok(meta)
    }

    /// Moves queued bags into inboxes: per service in order, the front bag goes to the
    /// least-loaded host with inbox room (bytes, then bag count, then id) that holds the
    /// service loaded. Then a worker out of work (nothing in its inbox or in hand) gets
    /// the bags of its cold service ([`BagScheduler::set_cold`]) with the longest queue. Costs one scan of the hosts per assigned bag plus one per non-empty queue.
    fn assign(&mut self) {
        let Self {
            queues,
            hosts,
            workers,
            inbox_depth,
            ..
        } = self;
        for (service, queue) in queues.iter_mut() {
            if queue.is_empty() {
                continue;
            }
            let Some(hs) = hosts.get(service) else {
                continue;
            };
            loop {
                let best = hs
                    .iter()
                    .filter_map(|id| workers.get(id).map(|w| (*id, w)))
                    .filter(|(_, w)| w.inbox.len() < *inbox_depth && !w.cold.contains(service))
                    .min_by_key(|(id, w)| (w.load_bytes, w.load_bags(), *id))
                    .map(|(id, _)| id);
                let Some(id) = best else { break };
                let Some(bag) = queue.pop_front() else { break };
                if let Some(w) = workers.get_mut(&id) {
                    w.load_bytes += bag.bytes;
                    w.inbox.push_back(bag);
                }
            }
        }
        // Cold services: to a worker out of work, the longest queue first.
        for w in workers.values_mut() {
            if w.cold.is_empty() || !w.inbox.is_empty() || !w.in_hand.is_empty() {
                continue;
            }
            let longest = w
                .cold
                .iter()
                .filter_map(|s| queues.get(s).map(|q| (q.len(), *s)))
                .filter(|(n, _)| *n > 0)
                .max_by_key(|(n, s)| (*n, std::cmp::Reverse(*s)));
            let Some((_, s)) = longest else { continue };
            let Some(queue) = queues.get_mut(&s) else {
                continue;
            };
            while w.inbox.len() < *inbox_depth {
                let Some(bag) = queue.pop_front() else { break };
                w.load_bytes += bag.bytes;
                w.inbox.push_back(bag);
            }
            // Its bags are coming: it holds the service loaded once it has them.
            w.cold.remove(&s);
        }
    }
}

#[cfg(test)]
mod tests;
