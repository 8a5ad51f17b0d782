//! The embedded runtime: every worker is a thread of this process, bags wait in a
//! [`RayQueue`], and one [`BagScheduler`] behind a mutex schedules them. The same worker
//! and orchestrator code runs in the process and Kubernetes modes.

use super::allocate::{
    Allocation, CostModel, Fit, ServiceLoad, Sharing, allocate_with_everywhere, allocate_within,
};
use super::bag::{Codec, SealedBag};
use super::job::{
    ProfilePass, RunStats, WorkerReport, apply_overrides, camera_bags_for, loads_of,
    profile_overrides, services_of, trial_overrides,
};
use super::memory::{data_budget, fit_bytes, load_within, needs_paging};
use super::queue::RayQueue;
use super::scheduler::{BagMeta, BagScheduler, JobStatus};
use super::service::Service;
use super::treelet::SceneIndex;
use super::worker::{Kept, Worker, thread_cpu_seconds};
use super::{DistError, Fetch};
use crate::film::PixelBuffer;
use crate::prepared::spec::Manifest;
use crate::progressive::{BatchNoise, Budget, Passes, Stopped, run_passes};
use crate::render::Image;
use std::sync::{Arc, Condvar, Mutex};
use std::time::Instant;

/// How to run a distributed render.
#[derive(Clone, Debug)]
pub struct DistOptions {
    /// Worker budget.
    pub workers: u32,
    /// Bags are sealed at this many uncompressed bytes.
    pub bag_bytes: usize,
    /// Bag compression.
    pub codec: Codec,
    /// Run the profiling pass to size the allocation (else: even split).
    pub profile: bool,
    /// Profiling film width (height follows the scene's aspect).
    pub profile_width: u32,
    /// Profiling path depth.
    pub profile_depth: u32,
    /// Bags assigned ahead to one worker.
    pub inbox_depth: usize,
    /// Cost model of the allocation.
    pub cost: CostModel,
    /// Workers processing bags at the same time (0: one per core). Threads beyond the
    /// cores only time-slice and evict each other's treelets from the caches.
    pub concurrency: usize,
    /// Every worker also hosts the root treelet (the top of the scene's BVH) when the
    /// memory budget allows, so rays spawned anywhere start tracing where they are
    /// ([`allocate_with_everywhere`]); on by default.
    pub replicate_root: bool,
    /// Memory budget of one worker in bytes (`--worker-memory`): the allocation keeps
    /// every worker's scene data within it and a worker refuses more.
    pub worker_memory: Option<u64>,
}

impl Default for DistOptions {
    fn default() -> Self {
        DistOptions {
            workers: 8,
            bag_bytes: 1 << 20,
            codec: Codec::Lz4,
            profile: true,
            profile_width: 960,
            profile_depth: 5,
            inbox_depth: 2,
            cost: CostModel::default(),
            concurrency: 0,
            replicate_root: true,
            worker_memory: None,
        }
    }
}

/// The result of a distributed render.
pub struct DistOutput {
    /// The image.
    pub image: Image,
    /// The film sums it was resolved from.
    pub film: PixelBuffer,
    /// Samples counted per pixel of the crop window.
    pub sample_counts: Vec<u32>,
    /// The allocation used.
    pub allocation: Allocation,
    /// The profiling run, if any, and the loads it measured.
    pub profile: Option<Profiled>,
    /// The final run.
    pub run: RunStats,
}

/// What a profiling pass measured: the run, and the per-service loads the allocation is
/// made from.
pub type Profiled = (RunStats, Vec<ServiceLoad>);

/// Render `m` with the embedded runtime.
pub fn render_embedded(
    m: &Manifest,
    fetch: &Fetch<'_>,
    opts: &DistOptions,
    queue: &dyn RayQueue,
) -> Result<DistOutput, DistError> {
    let kept = Kept::default();
    let (idx, profile, allocation) = profile_and_allocate(m, fetch, opts, queue, &kept)?;
    let (film, run, counts) = run_job(
        m,
        &idx,
        fetch,
        &allocation.workers,
        opts,
        (queue, &kept),
        0..m.settings.spp,
    )?;
    let size = m.film.bounds.size();
    let image = Image {
        width: size.x,
        height: size.y,
        rgb: film.resolve(m.film.imaging_ratio),
    };
    Ok(DistOutput {
        image,
        film,
        sample_counts: counts,
        allocation,
        profile,
        run,
    })
}

/// A distributed render stopped on a budget ([`render_embedded_budgeted`]).
pub struct Budgeted {
    /// The render (its `run` sums every pass).
    pub out: DistOutput,
    /// Samples every pixel got.
    pub spp: u32,
    /// Why it stopped.
    pub stopped: Stopped,
    /// The estimated relative RMS error at the end (`None` before two passes).
    pub error: Option<f64>,
    /// Noise passes run.
    pub passes: u32,
}

/// Render `m` with the embedded runtime in passes, as the single process does with a
/// budget ([`crate::progressive`]): each chunk of samples (sized to last about
/// `chunk_seconds`, within the time limit) is a job of its own on the same workers and
/// treelets (the switch loads nothing), its film summed into the image, and `on_chunk`
/// sees the sums and the samples so far (a preview) while the workers wait for the
/// next. Noise passes are sized from the estimate as the single process's
/// ([`run_passes`]), and the estimate is the chunks' batch means ([`BatchNoise`]): the
/// Accum workers see a path's contributions, not its samples. Every pixel gets samples
/// `0..spp`, so the image is a render with `spp` set to what was reached.
pub fn render_embedded_budgeted(
    m: &Manifest,
    fetch: &Fetch<'_>,
    opts: &DistOptions,
    queue: &dyn RayQueue,
    budget: &Budget,
    chunk_seconds: f64,
    on_chunk: &mut dyn FnMut(&PixelBuffer, u32),
) -> Result<Budgeted, DistError> {
    let start = Instant::now();
    let kept = Kept::default();
    let (idx, profile, allocation) = profile_and_allocate(m, fetch, opts, queue, &kept)?;
    let size = m.film.bounds.size();
    let mut r = JobPasses {
        m,
        idx: &idx,
        fetch,
        opts,
        queue,
        kept: &kept,
        allocation: &allocation,
        film: PixelBuffer::new(size),
        counts: vec![0u32; m.film.bounds.area() as usize],
        noise: BatchNoise::new(size),
        run: None,
        on_chunk,
    };
    let sched = run_passes(&mut r, m.settings.spp, budget, chunk_seconds, start)?;
    let (film, counts, run) = (r.film, r.counts, r.run);
    let ratio = m.film.imaging_ratio;
    let done = sched.spp;
    let mut run = run.ok_or_else(|| DistError::Job("no samples were rendered".into()))?;
    run.spp = done;
    let image = Image {
        width: size.x,
        height: size.y,
        rgb: film.resolve(ratio),
    };
    Ok(Budgeted {
        out: DistOutput {
            image,
            film,
            sample_counts: counts,
            allocation,
            profile,
            run,
        },
        spp: done,
        stopped: sched.stopped,
        error: sched.error,
        passes: sched.passes,
    })
}

/// A distributed render in passes: each chunk a job of its samples on the same
/// allocation and treelets, its film summed into the image.
struct JobPasses<'a, 'f> {
    m: &'a Manifest,
    idx: &'a Arc<SceneIndex>,
    fetch: &'a Fetch<'f>,
    opts: &'a DistOptions,
    queue: &'a dyn RayQueue,
    kept: &'a Kept,
    allocation: &'a Allocation,
    film: PixelBuffer,
    counts: Vec<u32>,
    noise: BatchNoise,
    run: Option<RunStats>,
    on_chunk: &'a mut dyn FnMut(&PixelBuffer, u32),
}

impl Passes for JobPasses<'_, '_> {
    type Error = DistError;

    fn chunk(&mut self, from: u32, to: u32) -> Result<bool, DistError> {
        let (f, r, c) = run_job(
            self.m,
            self.idx,
            self.fetch,
            &self.allocation.workers,
            self.opts,
            (self.queue, self.kept),
            from..to,
        )?;
        self.noise.add(&f, to - from, self.m.film.imaging_ratio);
        self.film.merge(&f);
        for (a, b) in self.counts.iter_mut().zip(&c) {
            *a += b;
        }
        match &mut self.run {
            Some(all) => all.absorb(&r),
            None => self.run = Some(r),
        }
        (self.on_chunk)(&self.film, to);
        Ok(true)
    }

    fn error(&self, _spp: u32) -> Option<f64> {
        self.noise.error()
    }
}

/// The start of every embedded render: the scene's index, the profiling pass (its
/// treelets left in `kept` for the render's workers) and the allocation made from it.
/// Says first, before anything loads, if the memory budget cannot hold the scene.
fn profile_and_allocate(
    m: &Manifest,
    fetch: &Fetch<'_>,
    opts: &DistOptions,
    queue: &dyn RayQueue,
    kept: &Kept,
) -> Result<(Arc<SceneIndex>, Option<Profiled>, Allocation), DistError> {
    let idx = Arc::new(SceneIndex::new(m)?);
    let paging = paging(m, opts)?;
    let profile = if opts.profile {
        Some(run_profile(m, &idx, fetch, opts, (queue, kept))?)
    } else {
        None
    };
    let loads = profile.as_ref().map_or(&[][..], |p| p.1.as_slice());
    let allocation = allocate_for(m, loads, opts, opts.workers, paging)?;
    Ok((idx, profile, allocation))
}

/// Run only the profiling pass of a render of `m` with `opts` (what `rayfarm plan`
/// measures before any worker pool exists), each service on a worker of its own as in
/// [`render_embedded`]; its treelets stay in `kept` for [`trial_embedded`].
pub fn profile_embedded(
    m: &Manifest,
    fetch: &Fetch<'_>,
    opts: &DistOptions,
    queue: &dyn RayQueue,
    kept: &Kept,
) -> Result<Profiled, DistError> {
    let idx = Arc::new(SceneIndex::new(m)?);
    run_profile(m, &idx, fetch, opts, (queue, kept))
}

/// Run a trial of `allocation`: as many paths as the profiling pass traces (or four
/// camera tiles a worker, if more), but as the
/// render traces them (its samples per pixel and depth, on a smaller image in its
/// aspect), on the allocation's workers. Its traffic is what `rayfarm plan` scales the
/// render's ray transfers and bytes from: what a crossing ray carries depends on how much
/// of its traversal stayed on one worker, and how well bags compress on how many samples
/// of a pixel they hold, neither of which the profile shows. Treelets come from `kept`
/// where the profile left them.
pub fn trial_embedded(
    m: &Manifest,
    fetch: &Fetch<'_>,
    opts: &DistOptions,
    queue: &dyn RayQueue,
    kept: &Kept,
    allocation: &Allocation,
) -> Result<RunStats, DistError> {
    let idx = Arc::new(SceneIndex::new(m)?);
    let mut tm = m.clone();
    let pass = ProfilePass::new(opts.profile_width, opts.profile_depth);
    apply_overrides(
        &mut tm,
        &trial_overrides(m, &pass, allocation.workers.len()),
    );
    let samples = 0..tm.settings.spp;
    Ok(run_job(
        &tm,
        &idx,
        fetch,
        &allocation.workers,
        opts,
        (queue, kept),
        samples,
    )?
    .1)
}

/// Whether `opts.workers` workers of `opts.worker_memory` must page `m`'s treelets; an
/// error when not even paging fits.
pub fn paging(m: &Manifest, opts: &DistOptions) -> Result<bool, DistError> {
    match opts.worker_memory {
        Some(b) => Ok(needs_paging(
            m,
            &services_of(m),
            opts.workers,
            &opts.cost,
            b,
            Sharing::Balanced,
        )?),
        None => Ok(false),
    }
}

/// The allocation of `workers` workers a render of `m` with `opts` makes from the
/// profiled `loads` (empty: an even split), within the workers' memory budget.
pub fn allocate_for(
    m: &Manifest,
    loads: &[ServiceLoad],
    opts: &DistOptions,
    workers: u32,
    paging: bool,
) -> Result<Allocation, DistError> {
    let services = services_of(m);
    let bytes = |ss: &[Service]| fit_bytes(m, ss, paging);
    let fit = opts.worker_memory.map(|b| Fit {
        bytes: &bytes,
        budget: data_budget(b),
    });
    Ok(if opts.replicate_root {
        allocate_with_everywhere(
            loads,
            &services,
            workers,
            &opts.cost,
            fit.as_ref(),
            Service::Trace(m.root_treelet),
        )?
    } else {
        allocate_within(
            loads,
            &services,
            workers,
            &opts.cost,
            fit.as_ref(),
            Sharing::Balanced,
        )?
    })
}

fn run_profile(
    m: &Manifest,
    idx: &Arc<SceneIndex>,
    fetch: &Fetch<'_>,
    opts: &DistOptions,
    (queue, kept): (&dyn RayQueue, &Kept),
) -> Result<Profiled, DistError> {
    let pm = profile_manifest(m, opts);
    let one: Vec<Vec<Service>> = services_of(m).iter().map(|s| vec![*s]).collect();
    let run = run_job(
        &pm,
        idx,
        fetch,
        &one,
        opts,
        (queue, kept),
        0..pm.settings.spp,
    )?;
    let loads = loads_of(&run.1);
    Ok((run.1, loads))
}

/// The profiling job: low resolution in the scene's aspect, 1 spp, limited depth.
fn profile_manifest(m: &Manifest, opts: &DistOptions) -> Manifest {
    let mut pm = m.clone();
    apply_overrides(
        &mut pm,
        &profile_overrides(m, &ProfilePass::new(opts.profile_width, opts.profile_depth)),
    );
    pm
}

/// What the scheduler lock guards: the orchestrator and which workers are waiting.
struct Sched {
    orch: BagScheduler,
    waiting: Vec<bool>,
}

/// Shared state of a run. Each worker waits on its own condition variable and is woken
/// only when work is assigned to it (or the job ends): no thundering herd.
struct Shared<'a> {
    sched: Mutex<Sched>,
    permits: Mutex<usize>,
    permit_freed: Condvar,
    wakes: Vec<Condvar>,
    queue: &'a dyn RayQueue,
    /// Treelets the previous phase left resident, for this phase's workers to take.
    kept: &'a Kept,
    abort: Mutex<Option<String>>,
}

/// How long a worker with partial bags waits for more work before sealing them.
const LINGER: std::time::Duration = std::time::Duration::from_millis(2);

impl Shared<'_> {
    fn submit(&self, from: Option<u32>, b: SealedBag) {
        let m = BagMeta::from(&b);
        self.queue.put(b.id, b.bytes);
        let r = self.sched.lock().map(|mut s| {
            let r = s.orch.submit(from, m);
            self.wake_ready(&s);
            r
        });
        match r {
            Ok(Ok(())) => {}
            Ok(Err(e)) => self.abort(e.to_string()),
            Err(_) => self.abort("scheduler lock poisoned".into()),
        }
    }

    /// Wake the waiting workers that have work, or all of them if the job is over.
    fn wake_ready(&self, s: &Sched) {
        let over = s.orch.status() != JobStatus::Running;
        for (w, &waiting) in s.waiting.iter().enumerate() {
            if waiting && (over || s.orch.has_work_for(w as u32)) {
                self.wakes[w].notify_one();
            }
        }
    }

    fn abort(&self, msg: String) {
        if let Ok(mut a) = self.abort.lock()
            && a.is_none()
        {
            *a = Some(msg);
        }
        for c in &self.wakes {
            c.notify_all();
        }
    }

    /// Wait for a turn to process (bounded concurrency).
    fn acquire(&self) {
        if let Ok(mut p) = self.permits.lock() {
            while *p == 0 {
                match self.permit_freed.wait(p) {
                    Ok(g) => p = g,
                    Err(_) => return,
                }
            }
            *p -= 1;
        }
    }

    fn release(&self) {
        if let Ok(mut p) = self.permits.lock() {
            *p += 1;
        }
        self.permit_freed.notify_one();
    }

    fn aborted(&self) -> bool {
        self.abort.lock().map(|a| a.is_some()).unwrap_or(true)
    }
}

type JobResult = (PixelBuffer, RunStats, Vec<u32>);

/// Run one job with workers hosting `workers[i]`, taking the treelets they need from
/// `kept` where they are and leaving theirs there when done.
fn run_job(
    m: &Manifest,
    idx: &Arc<SceneIndex>,
    fetch: &Fetch<'_>,
    workers: &[Vec<Service>],
    opts: &DistOptions,
    (queue, kept): (&dyn RayQueue, &Kept),
    samples: std::ops::Range<u32>,
) -> Result<JobResult, DistError> {
    let start = Instant::now();
    let mut orch = BagScheduler::new(opts.inbox_depth.max(1));
    let ids: Vec<u32> = workers.iter().map(|s| orch.add_worker(s.clone())).collect();
    let shared = Shared {
        sched: Mutex::new(Sched {
            orch,
            waiting: vec![false; ids.len()],
        }),
        wakes: ids.iter().map(|_| Condvar::new()).collect(),
        permits: Mutex::new(if opts.concurrency == 0 {
            std::thread::available_parallelism().map_or(1, |n| n.get())
        } else {
            opts.concurrency
        }),
        permit_freed: Condvar::new(),
        queue,
        kept,
        abort: Mutex::new(None),
    };
    for bag in camera_bags_for(m, samples) {
        shared.submit(None, bag);
    }
    let b = m.film.bounds;
    let results: Vec<Result<(Worker, f64, f64), DistError>> = std::thread::scope(|scope| {
        let handles: Vec<_> = ids
            .iter()
            .zip(workers)
            .map(|(&id, services)| {
                let shared = &shared;
                let idx = idx.clone();
                std::thread::Builder::new()
                    .name(format!("rayfarm-worker-{id}"))
                    .spawn_scoped(scope, move || {
                        worker_loop(id, services, m, idx, fetch, opts, shared)
                    })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| match h {
                Ok(h) => h
                    .join()
                    .unwrap_or_else(|_| Err(DistError::Worker("a worker thread panicked".into()))),
                Err(e) => Err(DistError::Worker(format!(
                    "cannot start a worker thread: {e}"
                ))),
            })
            .collect()
    });
    let mut done = Vec::new();
    for r in results {
        done.push(r?);
    }
    if let Ok(Some(msg)) = shared.abort.lock().map(|a| a.clone()) {
        return Err(DistError::Job(msg));
    }
    let orch = shared
        .sched
        .into_inner()
        .map_err(|_| DistError::Worker("scheduler lock poisoned".into()))?
        .orch;
    match orch.status() {
        JobStatus::Complete => {}
        JobStatus::Failed(msg) => return Err(DistError::Job(msg)),
        JobStatus::Running => {
            return Err(DistError::Job(
                "workers stopped before the job completed".into(),
            ));
        }
    }
    let mut film = PixelBuffer::new(b.size());
    let mut counts = vec![0u32; b.area() as usize];
    let mut reports = Vec::new();
    for (mut w, load, cpu) in done {
        if let Some(f) = w.film() {
            film.merge(f);
            for (c, x) in counts.iter_mut().zip(w.sample_counts()) {
                *c += x;
            }
        }
        reports.push(WorkerReport {
            id: w.id,
            services: w.services().iter().map(|s| s.to_string()).collect(),
            treelets: w.treelet_ids(),
            resident_bytes: w.peak_resident_bytes.max(w.resident_bytes),
            load_seconds: load,
            cpu_seconds: cpu,
            stats: w.stats.clone(),
            peak_rss_bytes: 0,
            kept_treelets: w.kept_treelets,
        });
        w.leave_treelets(kept);
    }
    let run = RunStats::from_reports(m, start.elapsed().as_secs_f64(), reports, orch.stats());
    Ok((film, run, counts))
}

/// One worker thread: load, then take bags until the job is over.
fn worker_loop(
    id: u32,
    services: &[Service],
    m: &Manifest,
    idx: Arc<SceneIndex>,
    fetch: &Fetch<'_>,
    opts: &DistOptions,
    shared: &Shared,
) -> Result<(Worker, f64, f64), DistError> {
    let t0 = Instant::now();
    let load = |residency| {
        let from = (fetch, shared.kept);
        Worker::load(
            id,
            services,
            m,
            idx,
            from,
            residency,
            opts.bag_bytes,
            opts.codec,
        )
    };
    let mut w = match load_within(m, id, services, opts.worker_memory, load) {
        Ok(w) => w,
        Err(e) => {
            shared.abort(format!("worker {id} ({}): {e}", list(services)));
            return Err(e);
        }
    };
    let load = t0.elapsed().as_secs_f64();
    // Work is measured from here: loading is reported apart (as for the single process,
    // whose throughput counts rendering only).
    let cpu0 = thread_cpu_seconds();
    let poisoned = || DistError::Worker("scheduler lock poisoned".into());
    let me = id as usize;
    'outer: loop {
        let bag = {
            let mut s = shared.sched.lock().map_err(|_| poisoned())?;
            let mut lingered = false;
            loop {
                if shared.aborted() || s.orch.status() != JobStatus::Running {
                    break 'outer;
                }
                if let Some(b) = s.orch.take(id)? {
                    break b;
                }
                if w.has_pending() {
                    if !lingered {
                        // Low traffic: wait a moment for more work before sealing.
                        lingered = true;
                        s.waiting[me] = true;
                        s = shared.wakes[me]
                            .wait_timeout(s, LINGER)
                            .map_err(|_| poisoned())?
                            .0;
                        s.waiting[me] = false;
                        continue;
                    }
                    drop(s);
                    w.flush(&mut |b| shared.submit(Some(id), b));
                    s = shared.sched.lock().map_err(|_| poisoned())?;
                    lingered = false;
                    continue;
                }
                s.orch.idle(id)?;
                shared.wake_ready(&s);
                if s.orch.status() != JobStatus::Running {
                    break 'outer;
                }
                s.waiting[me] = true;
                s = shared.wakes[me].wait(s).map_err(|_| poisoned())?;
                s.waiting[me] = false;
            }
        };
        let Some(bytes) = shared.queue.take(bag.id) else {
            let mut s = shared.sched.lock().map_err(|_| poisoned())?;
            s.orch.fail(id, bag.id, "its payload is not in the queue")?;
            shared.wake_ready(&s);
            continue;
        };
        shared.acquire();
        let mut submit = |b| shared.submit(Some(id), b);
        let r = w
            .process_bag(bag.id, &bytes, &mut submit)
            .and_then(|mut o| {
                let parked = w.serve_parked(fetch, &mut submit)?;
                o.paths_generated += parked.paths_generated;
                o.paths_finished += parked.paths_finished;
                Ok(o)
            });
        shared.release();
        let mut s = shared.sched.lock().map_err(|_| poisoned())?;
        match r {
            Ok(out) => {
                s.orch.paths_generated(out.paths_generated);
                s.orch.paths_finished(out.paths_finished);
                let cold = w.cold_treelets();
                if !cold.is_empty() || w.pages() {
                    s.orch
                        .set_cold(id, cold.into_iter().map(Service::Trace).collect())?;
                }
                s.orch.ack(id, bag.id)?;
            }
            Err(e) => {
                // The bag is reported and the worker carries on (the job fails).
                s.orch.fail(id, bag.id, &e.to_string())?;
            }
        }
        shared.wake_ready(&s);
    }
    Ok((w, load, thread_cpu_seconds() - cpu0))
}

fn list(s: &[Service]) -> String {
    s.iter()
        .map(|s| s.to_string())
        .collect::<Vec<_>>()
        .join(", ")
}
