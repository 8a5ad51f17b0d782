//! The embedded runtime: every worker is a thread of this process, bags wait in a
//! [`RayQueue`], and one [`Orchestrator`] behind a mutex schedules them. The same worker
//! and orchestrator code runs in the process and Kubernetes modes.

use super::allocate::{Allocation, CostModel, Fit, ServiceLoad, allocate_within};
use super::bag::{BagBuilder, Codec, SealedBag};
use super::memory::{data_budget, load_peak_bytes, load_within};
use super::orchestrator::{BagMeta, JobStatus, OrchStats, Orchestrator};
use super::queue::RayQueue;
use super::records::{CameraTask, Record};
use super::service::Service;
use super::shading::{light_images, material_image_sets};
use super::treelet::SceneIndex;
use super::worker::{CAMERA_TILE, Worker, WorkerStats, thread_cpu_seconds};
use super::{DistError, Fetch};
use crate::build::Overrides;
use crate::film::PixelBuffer;
use crate::prepared::spec::{Manifest, film_from_spec, film_spec};
use crate::render::Image;
use glam::UVec2;
use serde::Serialize;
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
    /// Every worker also hosts the root treelet (the top of the scene's BVH), so rays
    /// spawned anywhere start tracing where they are.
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
            replicate_root: false,
            worker_memory: None,
        }
    }
}

/// One worker's account of a run.
#[derive(Clone, Debug, Serialize, serde::Deserialize)]
pub struct WorkerReport {
    /// Worker id.
    pub id: u32,
    /// Services hosted.
    pub services: Vec<String>,
    /// Treelets held resident.
    pub treelets: Vec<u32>,
    /// Bytes of geometry and images held.
    pub resident_bytes: u64,
    /// Seconds to load.
    pub load_seconds: f64,
    /// Thread CPU seconds of work (after loading).
    pub cpu_seconds: f64,
    /// What it did.
    pub stats: WorkerStats,
    /// Peak resident memory of the worker's process when it reported (`VmHWM`), in
    /// bytes; 0 where workers are threads of one process (the embedded runtime).
    #[serde(default)]
    pub peak_rss_bytes: u64,
}

/// One job (profiling or final) run.
#[derive(Clone, Debug, Serialize)]
pub struct RunStats {
    /// Film resolution.
    pub resolution: UVec2,
    /// Samples per pixel.
    pub spp: u32,
    /// Wall seconds from start to completion.
    pub seconds: f64,
    /// Longest worker load.
    pub load_seconds: f64,
    /// Thread CPU seconds of work over all workers (loading excluded).
    pub cpu_seconds: f64,
    /// Rays in bags that crossed services.
    pub ray_transfers: u64,
    /// Bags sent.
    pub bags: u64,
    /// Uncompressed payload bytes of all bags.
    pub bytes_uncompressed: u64,
    /// Bytes of all bags as sent.
    pub bytes_compressed: u64,
    /// Bytes of the bags that carried rays, as sent.
    pub ray_bag_bytes: u64,
    /// Their uncompressed payload bytes.
    pub ray_bag_bytes_uncompressed: u64,
    /// Closest-hit rays.
    pub closest_rays: u64,
    /// Shadow rays.
    pub shadow_rays: u64,
    /// Paths.
    pub paths: u64,
    /// Samples that reached the film.
    pub film_samples: u64,
    /// NaN / infinite contributions discarded.
    pub bad_contributions: u64,
    /// Seconds spent compressing (all workers).
    pub compress_seconds: f64,
    /// Per worker.
    pub workers: Vec<WorkerReport>,
    /// The scheduler's counts.
    pub orchestrator: OrchStats,
}

impl RunStats {
    /// Sum the workers' accounts of a run of `m` that took `seconds`.
    pub fn from_reports(
        m: &Manifest,
        seconds: f64,
        workers: Vec<WorkerReport>,
        orchestrator: OrchStats,
    ) -> RunStats {
        let mut run = RunStats {
            resolution: m.film.resolution,
            spp: m.settings.spp,
            seconds,
            load_seconds: 0.0,
            cpu_seconds: 0.0,
            ray_transfers: 0,
            bags: 0,
            bytes_uncompressed: 0,
            bytes_compressed: 0,
            ray_bag_bytes: 0,
            ray_bag_bytes_uncompressed: 0,
            closest_rays: 0,
            shadow_rays: 0,
            paths: 0,
            film_samples: 0,
            bad_contributions: 0,
            compress_seconds: 0.0,
            workers: Vec::new(),
            orchestrator,
        };
        for w in &workers {
            let s = &w.stats;
            run.load_seconds = run.load_seconds.max(w.load_seconds);
            run.cpu_seconds += w.cpu_seconds;
            run.ray_transfers += s.rays_out;
            run.bags += s.bags_out;
            run.bytes_uncompressed += s.raw_bytes_out;
            run.bytes_compressed += s.bytes_out;
            run.ray_bag_bytes += s.ray_bag_bytes_out;
            run.ray_bag_bytes_uncompressed += s.ray_bag_raw_bytes_out;
            run.closest_rays += s.closest_rays;
            run.shadow_rays += s.shadow_rays;
            run.paths += s.paths_generated;
            run.film_samples += s.film_samples;
            run.bad_contributions += s.bad_contributions;
            run.compress_seconds += s.compress_seconds;
        }
        run.workers = workers;
        run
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
    pub profile: Option<(RunStats, Vec<ServiceLoad>)>,
    /// The final run.
    pub run: RunStats,
}

/// Apply command-line overrides to a manifest (as [`crate::scene::Scene::apply_overrides`]).
pub fn apply_overrides(m: &mut Manifest, ov: &Overrides) {
    if let Some(spp) = ov.spp {
        m.settings.spp = spp;
    }
    if let Some(d) = ov.max_depth {
        m.settings.max_depth = d;
    }
    if let Some(s) = ov.seed {
        m.settings.seed = s;
    }
    if let Some(res) = ov.resolution {
        let mut f = film_from_spec(&m.film);
        f.set_resolution(res);
        m.film = film_spec(&f);
        m.camera.params.resolution = res;
    }
}

/// Every service of a prepared scene: one per treelet, Shade when some material reads an
/// image that is in no treelet, and Accum.
pub fn services_of(m: &Manifest) -> Vec<Service> {
    let mut s: Vec<Service> = (0..m.treelets.len() as u32).map(Service::Trace).collect();
    let lights = light_images(m);
    let needs_shade = material_image_sets(m).iter().flatten().any(|&i| {
        !lights.contains(&i)
            && m.images
                .get(i as usize)
                .is_some_and(|im| im.copied_into.is_empty())
    });
    if needs_shade {
        s.push(Service::Shade);
    }
    s.push(Service::Accum);
    s
}

/// Render `m` with the embedded runtime.
pub fn render_embedded(
    m: &Manifest,
    fetch: &Fetch<'_>,
    opts: &DistOptions,
    queue: &dyn RayQueue,
) -> Result<DistOutput, DistError> {
    let idx = Arc::new(SceneIndex::new(m)?);
    let services = services_of(m);
    let bytes = |ss: &[Service]| load_peak_bytes(m, ss);
    let fit = opts.worker_memory.map(|b| Fit {
        bytes: &bytes,
        budget: data_budget(b),
    });
    if let Some(f) = &fit {
        // Say now, before anything loads, if the budget cannot hold the scene.
        allocate_within(&[], &services, opts.workers, &opts.cost, Some(f))?;
    }
    let (allocation, profile) = if opts.profile {
        let pm = profile_manifest(m, opts);
        let one: Vec<Vec<Service>> = services.iter().map(|s| vec![*s]).collect();
        let run = run_job(&pm, &idx, fetch, &one, opts, queue)?;
        let loads = loads_of(&run.1);
        let a = allocate_within(&loads, &services, opts.workers, &opts.cost, fit.as_ref())?;
        (a, Some((run.1, loads)))
    } else {
        let a = allocate_within(&[], &services, opts.workers, &opts.cost, fit.as_ref())?;
        (a, None)
    };
    let mut allocation = allocation;
    if opts.replicate_root {
        let root = Service::Trace(m.root_treelet);
        for w in &mut allocation.workers {
            let mut with = w.clone();
            with.push(root);
            if !w.contains(&root) && fit.as_ref().is_none_or(|f| bytes(&with) <= f.budget) {
                w.push(root);
                w.sort();
            }
        }
    }
    let (film, run, counts) = run_job(m, &idx, fetch, &allocation.workers, opts, queue)?;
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

/// The profiling job: low resolution in the scene's aspect, 1 spp, limited depth.
fn profile_manifest(m: &Manifest, opts: &DistOptions) -> Manifest {
    let mut pm = m.clone();
    apply_overrides(
        &mut pm,
        &profile_overrides(m, opts.profile_width, opts.profile_depth),
    );
    pm
}

/// The overrides that turn a job into its profiling pass: `width` pixels wide (at most
/// the film's) in the film's aspect, 1 spp, paths of at most `depth` bounces.
pub fn profile_overrides(m: &Manifest, width: u32, depth: u32) -> Overrides {
    let res = m.film.resolution;
    let w = width.min(res.x).max(1);
    let h = ((w as f64 * res.y as f64 / res.x as f64).round() as u32).max(1);
    Overrides {
        spp: Some(1),
        resolution: Some(UVec2::new(w, h)),
        max_depth: Some(depth),
        seed: None,
    }
}

/// Per-service loads measured by a profiling run (one service per worker).
pub fn loads_of(run: &RunStats) -> Vec<ServiceLoad> {
    let mut out = Vec::new();
    for w in &run.workers {
        for (name, work) in &w.stats.work {
            if let Some(s) = Service::parse(name) {
                out.push(ServiceLoad {
                    service: s,
                    requests: work.requests,
                    compute_seconds: work.compute_seconds,
                    bytes: work.bytes,
                });
            }
        }
    }
    out
}

/// The metadata the scheduler keeps of a sealed bag.
pub fn meta(b: &SealedBag) -> BagMeta {
    BagMeta {
        id: b.id,
        dest: b.dest,
        records: b.count,
        rays: b.rays,
        raw_bytes: b.raw_bytes,
        bytes: b.bytes.len() as u64,
    }
}

/// What the scheduler lock guards: the orchestrator and which workers are waiting.
struct Sched {
    orch: Orchestrator,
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
    abort: Mutex<Option<String>>,
}

/// How long a worker with partial bags waits for more work before sealing them.
const LINGER: std::time::Duration = std::time::Duration::from_millis(2);

impl Shared<'_> {
    fn submit(&self, from: Option<u32>, b: SealedBag) {
        let m = meta(&b);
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

/// The job's input: one bag per camera tile (all of its samples) for the root treelet,
/// with ids `1 << 63 | n` (workers number their bags below that).
pub fn camera_bags(m: &Manifest) -> Vec<SealedBag> {
    let b = m.film.bounds;
    let root = Service::Trace(m.root_treelet);
    let mut out = Vec::new();
    for y0 in (b.min.y..b.max.y).step_by(CAMERA_TILE as usize) {
        for x0 in (b.min.x..b.max.x).step_by(CAMERA_TILE as usize) {
            let mut bb = BagBuilder::new(root, m.film.resolution.x);
            bb.push(&Record::Camera(CameraTask {
                x0,
                y0,
                w: CAMERA_TILE.min(b.max.x - x0),
                h: CAMERA_TILE.min(b.max.y - y0),
                s0: 0,
                s1: m.settings.spp,
            }));
            out.push(bb.seal((1 << 63) | out.len() as u64, Codec::None));
        }
    }
    out
}

/// Run one job with workers hosting `workers[i]`.
fn run_job(
    m: &Manifest,
    idx: &Arc<SceneIndex>,
    fetch: &Fetch<'_>,
    workers: &[Vec<Service>],
    opts: &DistOptions,
    queue: &dyn RayQueue,
) -> Result<JobResult, DistError> {
    let start = Instant::now();
    let mut orch = Orchestrator::new(opts.inbox_depth.max(1));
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
        abort: Mutex::new(None),
    };
    for bag in camera_bags(m) {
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
    for (w, load, cpu) in done {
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
            resident_bytes: w.resident_bytes,
            load_seconds: load,
            cpu_seconds: cpu,
            stats: w.stats.clone(),
            peak_rss_bytes: 0,
        });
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
    let load = || Worker::load(id, services, m, idx, fetch, opts.bag_bytes, opts.codec);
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
        let r = w.process_bag(bag.id, &bytes, &mut |b| shared.submit(Some(id), b));
        shared.release();
        let mut s = shared.sched.lock().map_err(|_| poisoned())?;
        match r {
            Ok(out) => {
                s.orch.paths_generated(out.paths_generated);
                s.orch.paths_finished(out.paths_finished);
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
