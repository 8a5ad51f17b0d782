//! One worker: the services it hosts, the data they need resident, and the processing of
//! a bag's records into outgoing bags. Records for a service the worker itself hosts are
//! processed on the spot (no bag, no transfer).

use super::DistError;
use super::bag::{BagBuilder, Codec, SealedBag, open_bag_reusing};
use super::records::{
    CameraTask, HitMsg, RayMsg, Record, SampleMsg, Spares, WeightTile, shadow_path,
};
use super::service::Service;
use super::shading::ShadingData;
use super::treelet::{LocalTreelet, Next, Resident, SceneIndex, Scratch, advance, begin};

mod load;
mod paging;
pub use load::Kept;

use crate::camera::Ray;
use crate::film::{PixelBounds, PixelBuffer};
use crate::geometry::SurfaceGeom;
use crate::integrator::{PathState, camera_path, on_hit, on_miss};
use glam::{UVec2, Vec3};
pub use load::thread_cpu_seconds;
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet};
use std::sync::Arc;

/// Camera tile edge in pixels (a camera task is a tile × all its samples, so a pixel's
/// filter weights are summed in the single-process order).
pub const CAMERA_TILE: u32 = 16;

/// The sender of the orchestrator's camera bags in [`WorkerStats::rays_to_from`].
pub const CAMERA_SENDER: u32 = u32::MAX;

/// The worker that sealed bag `id` (workers number their bags `worker << 40 | n`), or
/// [`CAMERA_SENDER`] for the orchestrator's (`1 << 63 | n`).
pub fn bag_sender(id: u64) -> u32 {
    if id >> 63 == 1 {
        CAMERA_SENDER
    } else {
        (id >> 40) as u32
    }
}

/// Per-service work measured by a worker (what profiling allocates by).
#[derive(Clone, Debug, Default, Serialize, serde::Deserialize)]
pub struct ServiceWork {
    /// Records processed.
    pub requests: u64,
    /// Thread CPU seconds spent on them.
    pub compute_seconds: f64,
    /// Bag bytes received for the service.
    pub bytes: u64,
}

/// What a worker did.
#[derive(Clone, Debug, Default, Serialize, serde::Deserialize)]
pub struct WorkerStats {
    /// Bags processed.
    pub bags_in: u64,
    /// Records processed (including those made and consumed here).
    pub records: u64,
    /// Closest-hit rays started (camera and bounce rays).
    pub closest_rays: u64,
    /// Shadow rays started.
    pub shadow_rays: u64,
    /// Treelet visits (one per treelet a ray advanced through).
    pub treelet_visits: u64,
    /// Subtree entries a traversal handed back to its ray (children in treelets not
    /// resident here): each is a traversal started again later, here or elsewhere.
    #[serde(default)]
    pub entries_deferred: u64,
    /// Camera paths generated.
    pub paths_generated: u64,
    /// Paths that ended.
    pub paths_finished: u64,
    /// Samples whose filter weight reached the film (Accum).
    pub film_samples: u64,
    /// Contributions that were NaN or infinite (discarded).
    pub bad_contributions: u64,
    /// Bags sent.
    pub bags_out: u64,
    /// Rays in bags sent.
    pub rays_out: u64,
    /// Records in bags sent.
    pub records_out: u64,
    /// Uncompressed payload bytes sent.
    pub raw_bytes_out: u64,
    /// Bytes sent (headers and compressed payloads).
    pub bytes_out: u64,
    /// Bytes of ray bags sent (the part of `bytes_out` that moved rays).
    pub ray_bag_bytes_out: u64,
    /// Uncompressed bytes of ray bags sent.
    pub ray_bag_raw_bytes_out: u64,
    /// Ray records sent in bags per destination treelet (index: treelet id): in
    /// profiling, where each worker hosts one treelet, the traffic between treelets that
    /// the allocation keeps on one worker where it can.
    #[serde(default)]
    pub rays_to: Vec<u64>,
    /// `rays_to` by the worker that sent the bag the rays came out of
    /// ([`CAMERA_SENDER`] for the orchestrator's camera bags): in profiling, which
    /// treelet a ray needs next given the one it left, the correlation that keeps a
    /// bounce near its hit ([`crate::distributed::forecast`]).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub rays_to_from: BTreeMap<u32, Vec<u64>>,
    /// Uncompressed bytes of the rays in `rays_to`, by destination treelet.
    #[serde(default)]
    pub ray_bytes_to: Vec<u64>,
    /// Uncompressed bytes of the records sent that are not rays (samples and weights for
    /// Accum, hits for Shade).
    #[serde(default)]
    pub other_raw_bytes_out: u64,
    /// Rays sent by kind: new (not yet started), mid-traversal, finished (to be shaded).
    pub rays_out_kind: [u64; 3],
    /// Uncompressed bytes of those rays by kind.
    pub ray_bytes_kind: [u64; 3],
    /// Seconds spent compressing.
    pub compress_seconds: f64,
    /// Paged treelets loaded when rays needed them (a worker short of memory).
    #[serde(default)]
    pub treelets_paged_in: u64,
    /// Paged treelets dropped to make room for another.
    #[serde(default)]
    pub treelets_paged_out: u64,
    /// Blob bytes of the treelets paged in.
    #[serde(default)]
    pub page_in_bytes: u64,
    /// Seconds spent paging treelets in (fetching and building them).
    #[serde(default)]
    pub page_in_seconds: f64,
    /// Per service hosted.
    pub work: BTreeMap<String, ServiceWork>,
}

impl WorkerStats {
    /// Add `o`'s counts to these: one worker's account of several runs of the same job
    /// (the passes of a render stopped on a budget).
    pub fn absorb(&mut self, o: &WorkerStats) {
        fn add(a: &mut Vec<u64>, b: &[u64]) {
            if a.len() < b.len() {
                a.resize(b.len(), 0);
            }
            for (x, y) in a.iter_mut().zip(b) {
                *x += y;
            }
        }
        self.bags_in += o.bags_in;
        self.records += o.records;
        self.closest_rays += o.closest_rays;
        self.shadow_rays += o.shadow_rays;
        self.treelet_visits += o.treelet_visits;
        self.entries_deferred += o.entries_deferred;
        self.paths_generated += o.paths_generated;
        self.paths_finished += o.paths_finished;
        self.film_samples += o.film_samples;
        self.bad_contributions += o.bad_contributions;
        self.bags_out += o.bags_out;
        self.rays_out += o.rays_out;
        self.records_out += o.records_out;
        self.raw_bytes_out += o.raw_bytes_out;
        self.bytes_out += o.bytes_out;
        self.ray_bag_bytes_out += o.ray_bag_bytes_out;
        self.ray_bag_raw_bytes_out += o.ray_bag_raw_bytes_out;
        add(&mut self.rays_to, &o.rays_to);
        for (from, counts) in &o.rays_to_from {
            add(self.rays_to_from.entry(*from).or_default(), counts);
        }
        add(&mut self.ray_bytes_to, &o.ray_bytes_to);
        self.other_raw_bytes_out += o.other_raw_bytes_out;
        for k in 0..3 {
            self.rays_out_kind[k] += o.rays_out_kind[k];
            self.ray_bytes_kind[k] += o.ray_bytes_kind[k];
        }
        self.compress_seconds += o.compress_seconds;
        self.treelets_paged_in += o.treelets_paged_in;
        self.treelets_paged_out += o.treelets_paged_out;
        self.page_in_bytes += o.page_in_bytes;
        self.page_in_seconds += o.page_in_seconds;
        for (name, w) in &o.work {
            let e = self.work.entry(name.clone()).or_default();
            e.requests += w.requests;
            e.compute_seconds += w.compute_seconds;
            e.bytes += w.bytes;
        }
    }
}

/// Counters of one bag's processing, reported with its acknowledgement.
#[derive(Clone, Copy, Debug, Default)]
pub struct BagOutcome {
    /// Records in the bag.
    pub records: u32,
    /// Paths generated (camera tasks).
    pub paths_generated: u64,
    /// Paths finished.
    pub paths_finished: u64,
}

/// Where a ray a worker starts comes from: camera rays travel without origin and
/// direction (the receiver makes them again from pixel and sample).
#[derive(Clone, Copy, PartialEq, Eq)]
enum RayKind {
    /// A path's first ray.
    Camera,
    /// A path's next segment.
    Bounce,
    /// Next-event estimation.
    Shadow,
}

/// A worker and everything it holds.
pub struct Worker {
    /// Worker id.
    pub id: u32,
    services: BTreeSet<Service>,
    idx: Arc<SceneIndex>,
    treelets: Resident,
    /// The blob names of the resident treelets that hold all their data (no alpha mask,
    /// no image copy): a later phase may take them as they are ([`Kept`]).
    plain: BTreeMap<u32, String>,
    /// Treelets taken from [`Kept`] instead of loaded.
    pub kept_treelets: u32,
    /// Hosted services by slot ([`Worker::slot`]): the hot-path membership test.
    hosted: Vec<bool>,
    shading: Option<ShadingData>,
    film: Option<PixelBuffer>,
    sample_counts: Vec<u32>,
    film_bounds: PixelBounds,
    width: u32,
    /// Partial bags by destination slot.
    builders: Vec<Option<BagBuilder>>,
    misrouted: u64,
    /// The sender of the bag in hand ([`bag_sender`]).
    sender: u32,
    durable_accum: bool,
    bag_bytes: usize,
    codec: Codec,
    next_bag: u64,
    stack: Vec<Record>,
    scratch: Scratch,
    /// Retired ray records, reused for new and received rays.
    spares: Spares,
    outcome: BagOutcome,
    /// Bytes of geometry and images held.
    pub resident_bytes: u64,
    /// The most bytes of geometry and images held at once (paging changes what is held).
    pub peak_resident_bytes: u64,
    /// Paged treelets, when the worker's budget cannot hold them all.
    pager: Option<paging::Pager>,
    /// The treelets the bags processed since the last [`Worker::serve_parked`] were for.
    in_hand_dests: BTreeSet<u32>,
    /// Statistics.
    pub stats: WorkerStats,
}

impl Worker {
    pub(super) fn slot_in(n: usize, s: Service) -> Option<usize> {
        match s {
            Service::Trace(t) => ((t as usize) < n).then_some(t as usize),
            Service::Shade => Some(n),
            Service::Accum => Some(n + 1),
        }
    }

    #[inline]
    fn hosts(&self, s: Service) -> bool {
        Self::slot_in(self.treelets.len(), s).is_some_and(|i| self.hosted[i])
    }

    /// Whether records for `s` made here are processed on the spot.
    #[inline]
    fn processes_locally(&self, s: Service) -> bool {
        self.hosts(s) && !(self.durable_accum && s == Service::Accum)
    }

    /// Send samples to Accum in bags even when this worker hosts Accum. The process mode
    /// needs it: a film is rebuilt after a crash by replaying the sample bags it was made
    /// of, which works only if every sample arrived in a bag.
    pub fn set_durable_accum(&mut self, on: bool) {
        self.durable_accum = on;
    }

    /// Take over the film, sample counts, statistics and bag numbering of `old` (the same
    /// worker before it was reloaded to host more services), so nothing it accumulated is
    /// lost and bag ids stay unique.
    pub fn take_state_from(&mut self, old: &mut Worker) {
        if let (Some(f), Some(o)) = (self.film.as_mut(), old.film.as_ref()) {
            f.merge(o);
            for (c, x) in self.sample_counts.iter_mut().zip(&old.sample_counts) {
                *c += x;
            }
        }
        self.stats = std::mem::take(&mut old.stats);
        self.next_bag = self.next_bag.max(old.next_bag);
    }

    /// Give the self-contained resident treelets to `kept`, for the next phase's workers
    /// (the worker is done: it holds no treelet after).
    pub fn leave_treelets(&mut self, kept: &Kept) {
        for (t, name) in std::mem::take(&mut self.plain) {
            if let Some(lt) = self.treelets.take(t) {
                self.resident_bytes = self.resident_bytes.saturating_sub(lt.bytes);
                kept.put(name, lt);
            }
        }
    }

    #[inline]
    fn local(&self, t: u32) -> Option<&LocalTreelet> {
        self.treelets.get(t)
    }

    /// The services hosted.
    pub fn services(&self) -> &BTreeSet<Service> {
        &self.services
    }

    /// The treelets held resident.
    pub fn treelet_ids(&self) -> Vec<u32> {
        self.treelets.iter().map(|t| t.id).collect()
    }

    /// The film (Accum workers).
    pub fn film(&self) -> Option<&PixelBuffer> {
        self.film.as_ref()
    }

    /// Samples counted per film pixel (Accum workers; row-major over the crop window).
    pub fn sample_counts(&self) -> &[u32] {
        &self.sample_counts
    }

    /// Open, check and process a bag, handing sealed outgoing bags to `out`. A bag that
    /// fails its checks is rejected before any of its records is used. A paging worker
    /// parks the rays that need treelets it has not loaded: [`Worker::serve_parked`]
    /// must run before the bag is acknowledged.
    pub fn process_bag(
        &mut self,
        id: u64,
        bytes: &[u8],
        out: &mut dyn FnMut(SealedBag),
    ) -> Result<BagOutcome, DistError> {
        let (dest, records) = open_bag_reusing(bytes, id, self.width, &mut self.spares)?;
        self.sender = bag_sender(id);
        if let Service::Trace(t) = dest {
            self.in_hand_dests.insert(t);
        }
        if !self.hosts(dest) {
            return Err(DistError::Bag(super::bag::BagError {
                id,
                msg: format!("is for {dest}, which worker {} does not host", self.id),
            }));
        }
        let count = records.len() as u64;
        let mut records = records;
        for r in &mut records {
            match r {
                Record::Ray(ray) => {
                    self.idx.assign_owners(&mut ray.entries)?;
                    if ray.camera {
                        self.restore_camera_ray(ray)?;
                    } else if !ray.shadow {
                        self.restore_weight(&mut ray.path)?;
                    }
                }
                Record::Hit(h) => self.restore_weight(&mut h.path)?,
                _ => {}
            }
        }
        self.outcome = BagOutcome {
            records: records.len() as u32,
            ..Default::default()
        };
        self.stats.bags_in += 1;
        let t0 = thread_cpu_seconds();
        self.stack.extend(records.into_iter().rev());
        while let Some(r) = self.stack.pop() {
            if let Err(e) = self.handle(r, out) {
                self.stack.clear();
                if let Some(p) = self.pager.as_mut() {
                    p.discard_parked();
                }
                return Err(e);
            }
        }
        if self.misrouted > 0 {
            return Err(DistError::Record(format!(
                "{} records were addressed to services this scene does not have",
                self.misrouted
            )));
        }
        let w = self.stats.work.entry(dest.to_string()).or_default();
        w.requests += count;
        w.compute_seconds += thread_cpu_seconds() - t0;
        w.bytes += bytes.len() as u64;
        Ok(self.outcome)
    }

    /// A camera ray arrives as its pixel and sample: make it again (bit-exactly).
    fn restore_camera_ray(&self, ray: &mut RayMsg) -> Result<(), DistError> {
        let sh = self.shading.as_ref().ok_or_else(|| {
            DistError::Record("a camera ray arrived at a worker that cannot shade".into())
        })?;
        let (r, st) = camera_path(
            &sh.camera,
            &sh.film.filter,
            &sh.settings,
            ray.path.pixel,
            ray.path.sample,
        );
        if st.dim != ray.path.dim {
            return Err(DistError::Record(format!(
                "camera ray of pixel {} sample {} at dimension {}, its camera path is at {}",
                ray.path.pixel, ray.path.sample, ray.path.dim, st.dim
            )));
        }
        (ray.o, ray.d, ray.path) = (r.o, r.d, st);
        Ok(())
    }

    /// Recompute a received path's filter weight (implied by its pixel and sample).
    fn restore_weight(&self, p: &mut PathState) -> Result<(), DistError> {
        let sh = self.shading.as_ref().ok_or_else(|| {
            DistError::Record("a path arrived at a worker that cannot shade".into())
        })?;
        let mut sampler = crate::sampler::Sampler::new(p.pixel, p.sample, sh.settings.seed, 0);
        p.weight = sh.film.filter.sample(sampler.get_2d()).1;
        Ok(())
    }

    /// Seal every partial bag.
    pub fn flush(&mut self, out: &mut dyn FnMut(SealedBag)) {
        for i in 0..self.builders.len() {
            if self.builders[i].as_ref().is_some_and(|b| !b.is_empty()) {
                self.seal(i, out);
            }
        }
    }

    /// Trace the rays parked for treelets a paging worker had not loaded (none on a worker
    /// that does not page): each treelet they wait for is loaded once with `fetch`, the
    /// most awaited first. Run it after a bag, or after a batch of bags (fewer loads:
    /// the rays of the whole batch share them), and before acknowledging them; the
    /// outcome counts the paths the parked rays generated and finished.
    pub fn serve_parked(
        &mut self,
        fetch: &super::Fetch<'_>,
        out: &mut dyn FnMut(SealedBag),
    ) -> Result<BagOutcome, DistError> {
        self.outcome = BagOutcome::default();
        let served = self.serve_parked_rays(fetch, out);
        self.in_hand_dests.clear();
        if let Err(e) = served {
            if let Some(p) = self.pager.as_mut() {
                p.discard_parked();
            }
            return Err(e);
        }
        Ok(self.outcome)
    }

    /// Whether partial bags are waiting to be sealed.
    pub fn has_pending(&self) -> bool {
        self.builders.iter().flatten().any(|b| !b.is_empty())
    }

    fn seal(&mut self, slot: usize, out: &mut dyn FnMut(SealedBag)) {
        let Some(b) = self.builders.get_mut(slot).and_then(|b| b.as_mut()) else {
            return;
        };
        let id = ((self.id as u64) << 40) | self.next_bag;
        self.next_bag += 1;
        let t0 = thread_cpu_seconds();
        let bag = b.seal(id, self.codec);
        self.stats.compress_seconds += thread_cpu_seconds() - t0;
        let s = &mut self.stats;
        s.bags_out += 1;
        s.rays_out += bag.rays as u64;
        s.records_out += bag.count as u64;
        s.raw_bytes_out += bag.raw_bytes;
        s.bytes_out += bag.bytes.len() as u64;
        if bag.rays > 0 {
            s.ray_bag_bytes_out += bag.bytes.len() as u64;
            s.ray_bag_raw_bytes_out += bag.raw_bytes;
        }
        out(bag);
    }

    fn emit(&mut self, dest: Service, r: Record, out: &mut dyn FnMut(SealedBag)) {
        if self.processes_locally(dest) {
            self.stack.push(r);
            return;
        }
        self.emit_bag(dest, r, out);
    }

    /// Add `r` to the outgoing bag for `dest` (sealed when full), even if `dest` is
    /// hosted here.
    fn emit_bag(&mut self, dest: Service, r: Record, out: &mut dyn FnMut(SealedBag)) {
        let width = self.width;
        let Some(slot) = Self::slot_in(self.treelets.len(), dest) else {
            // Cannot happen for a validated manifest; the bag in hand fails if it does.
            self.misrouted += 1;
            return;
        };
        let mut r = r;
        if let Record::Ray(ray) = &mut r {
            ray.sort_entries();
        }
        let b = self.builders[slot].get_or_insert_with(|| BagBuilder::new(dest, width));
        let before = b.len();
        b.push(&r);
        let bytes = (b.len() - before) as u64;
        if let Record::Ray(ray) = r {
            if let Service::Trace(t) = dest {
                let t = t as usize;
                let s = &mut self.stats;
                if s.rays_to.len() <= t {
                    s.rays_to.resize(t + 1, 0);
                }
                if s.ray_bytes_to.len() <= t {
                    s.ray_bytes_to.resize(t + 1, 0);
                }
                s.rays_to[t] += 1;
                s.ray_bytes_to[t] += bytes;
                let by = s.rays_to_from.entry(self.sender).or_default();
                if by.len() <= t {
                    by.resize(t + 1, 0);
                }
                by[t] += 1;
            }
            let k = if ray.done {
                2
            } else if ray.started {
                1
            } else {
                0
            };
            self.stats.rays_out_kind[k] += 1;
            self.stats.ray_bytes_kind[k] += bytes;
            self.spares.keep(ray);
        } else {
            self.stats.other_raw_bytes_out += bytes;
        }
        if b.len() >= self.bag_bytes {
            self.seal(slot, out);
        }
    }

    fn handle(&mut self, r: Record, out: &mut dyn FnMut(SealedBag)) -> Result<(), DistError> {
        self.stats.records += 1;
        match r {
            Record::Camera(t) => self.camera(t, out),
            Record::Ray(ray) => self.trace(ray, out),
            Record::Hit(h) => {
                if !self.hosts(Service::Shade) {
                    return Err(DistError::Record(format!(
                        "worker {} got a hit but hosts no shade service",
                        self.id
                    )));
                }
                let h = *h;
                let ray = Ray { o: h.o, d: h.d };
                self.shade(&h.path, &ray, h.geom, h.material, h.light, out)
            }
            Record::Sample(s) => self.accumulate(s),
            Record::Weights(w) => self.weights(&w),
            Record::Miss(_) => Err(DistError::Record(
                "miss records are not used by this version".into(),
            )),
        }
    }

    fn camera(&mut self, t: CameraTask, out: &mut dyn FnMut(SealedBag)) -> Result<(), DistError> {
        let root = self.idx.root_treelet;
        if !self.hosts(Service::Trace(root)) {
            return Err(DistError::Record(format!(
                "worker {} got camera work but does not hold the root treelet",
                self.id
            )));
        }
        let b = self.film_bounds;
        if t.x0 < b.min.x
            || t.y0 < b.min.y
            || t.x0 + t.w > b.max.x
            || t.y0 + t.h > b.max.y
            || t.s1 < t.s0
        {
            return Err(DistError::Record(format!(
                "camera task {t:?} outside the film {b:?}"
            )));
        }
        let mut weights = vec![0f64; (t.w * t.h) as usize];
        for y in 0..t.h {
            for x in 0..t.w {
                let pixel = UVec2::new(t.x0 + x, t.y0 + y);
                for s in t.s0..t.s1 {
                    let sh = self
                        .shading
                        .as_ref()
                        .ok_or_else(|| DistError::Record("no shading data".into()))?;
                    let (ray, path) =
                        camera_path(&sh.camera, &sh.film.filter, &sh.settings, pixel, s);
                    weights[(y * t.w + x) as usize] += path.weight as f64;
                    self.outcome.paths_generated += 1;
                    self.stats.paths_generated += 1;
                    self.start_ray(
                        ray.o,
                        ray.d,
                        f32::INFINITY,
                        path,
                        Vec3::ZERO,
                        RayKind::Camera,
                        out,
                    )?;
                }
            }
        }
        self.emit(
            Service::Accum,
            Record::Weights(WeightTile {
                x0: t.x0,
                y0: t.y0,
                w: t.w,
                h: t.h,
                samples: t.s1 - t.s0,
                weights,
            }),
            out,
        );
        Ok(())
    }

    #[allow(clippy::too_many_arguments)]
    fn start_ray(
        &mut self,
        o: Vec3,
        d: Vec3,
        tmax: f32,
        path: PathState,
        l: Vec3,
        kind: RayKind,
        out: &mut dyn FnMut(SealedBag),
    ) -> Result<(), DistError> {
        let shadow = kind == RayKind::Shadow;
        if shadow {
            self.stats.shadow_rays += 1;
        } else {
            self.stats.closest_rays += 1;
        }
        let mut msg = self.spares.ray();
        let entries = std::mem::take(&mut msg.entries);
        *msg = RayMsg {
            shadow,
            camera: kind == RayKind::Camera,
            o,
            d,
            tmax,
            path,
            l,
            started: false,
            done: false,
            hit: None,
            entries,
        };
        self.trace(msg, out)
    }

    /// Advance a ray through the treelets held here; forward it when it needs one held
    /// elsewhere; finish it when traversal is done.
    fn trace(
        &mut self,
        mut ray: Box<RayMsg>,
        out: &mut dyn FnMut(SealedBag),
    ) -> Result<(), DistError> {
        // Borrowed, not cloned: an Arc clone per ray is an atomic on a cache line every
        // worker thread shares (3 % of the CPU of an 8-worker render on 2 cores).
        let idx = &*self.idx;
        loop {
            // Every worker has the top level: a ray starts where it is made, through the
            // instances held here, and goes on to the treelet of the nearest instance it
            // enters that is not.
            let fresh = !ray.done && !ray.started;
            if !fresh {
                let at = if ray.done {
                    match &ray.hit {
                        Some(h) => h.treelet,
                        None => {
                            return Err(DistError::Record("finished ray without a hit".into()));
                        }
                    }
                } else {
                    match SceneIndex::owner_of_nearest(&ray.entries) {
                        Some(t) => t,
                        None => return self.finish(ray, out),
                    }
                };
                if self.local(at).is_none() {
                    if self.paged_out(at) {
                        // Rays of the bags in hand wait for their treelet to load; others
                        // leave in a bag of their own, which the scheduler hands back with
                        // the treelet's other bags when this worker is out of work.
                        if self.in_hand_dests.contains(&at) {
                            if let Some(p) = self.pager.as_mut() {
                                p.park(at, ray);
                            }
                        } else {
                            self.emit_bag(Service::Trace(at), Record::Ray(ray), out);
                        }
                        return Ok(());
                    }
                    self.emit(Service::Trace(at), Record::Ray(ray), out);
                    return Ok(());
                }
                if let Some(p) = self.pager.as_mut() {
                    p.touch(at);
                }
                if ray.done {
                    return self.shade_hit(at, ray, out);
                }
            }
            ray.started = true;
            self.stats.treelet_visits += 1;
            let before = self.scratch.deferred();
            let next = if fresh {
                begin(&self.treelets, idx, &mut ray, &mut self.scratch)
            } else {
                advance(&self.treelets, idx, &mut ray, &mut self.scratch)
            };
            self.stats.entries_deferred += self.scratch.deferred() - before;
            match next? {
                Next::Occluded => {
                    self.spares.keep(ray);
                    return Ok(());
                }
                Next::Treelet(_) => continue,
                Next::Done => return self.finish(ray, out),
            }
        }
    }

    fn finish(
        &mut self,
        mut ray: Box<RayMsg>,
        out: &mut dyn FnMut(SealedBag),
    ) -> Result<(), DistError> {
        if ray.shadow {
            self.contribute(&ray.path, ray.l, out);
            self.spares.keep(ray);
            return Ok(());
        }
        match ray.hit {
            None => {
                let sh = self
                    .shading
                    .as_ref()
                    .ok_or_else(|| DistError::Record("no shading data".into()))?;
                let l = on_miss(&sh.shading(), &ray.path, ray.d);
                self.contribute(&ray.path, l, out);
                self.end_path();
                self.spares.keep(ray);
                Ok(())
            }
            Some(h) => {
                ray.done = true;
                ray.entries.clear();
                if self.local(h.treelet).is_some() {
                    self.shade_hit(h.treelet, ray, out)
                } else {
                    self.emit(Service::Trace(h.treelet), Record::Ray(ray), out);
                    Ok(())
                }
            }
        }
    }

    fn end_path(&mut self) {
        self.outcome.paths_finished += 1;
        self.stats.paths_finished += 1;
    }

    /// The hit of a finished ray, in the treelet holding its geometry: shade here if the
    /// material's images are resident, else send the surface to Shade.
    fn shade_hit(
        &mut self,
        at: u32,
        ray: Box<RayMsg>,
        out: &mut dyn FnMut(SealedBag),
    ) -> Result<(), DistError> {
        let h = ray
            .hit
            .ok_or_else(|| DistError::Record("finished ray without a hit".into()))?;
        let tl = self
            .local(at)
            .ok_or_else(|| DistError::Record(format!("treelet {at} is not here")))?;
        let s = tl.surface(&self.idx, &h, ray.o, ray.d).ok_or_else(|| {
            DistError::Record(format!("hit on instance {} is not in treelet {at}", h.inst))
        })?;
        let (geom, material, light) = (s.geom, s.attrs.material, s.light);
        let resident = self
            .shading
            .as_ref()
            .is_some_and(|sh| sh.resident(material));
        let r = Ray { o: ray.o, d: ray.d };
        let path = ray.path;
        self.spares.keep(ray);
        if resident {
            self.shade(&path, &r, geom, material, light, out)
        } else {
            self.emit(
                Service::Shade,
                Record::Hit(Box::new(HitMsg {
                    geom,
                    material,
                    light,
                    o: r.o,
                    d: r.d,
                    path,
                })),
                out,
            );
            Ok(())
        }
    }

    fn shade(
        &mut self,
        path: &PathState,
        ray: &Ray,
        geom: SurfaceGeom,
        material: u32,
        light: Option<u32>,
        out: &mut dyn FnMut(SealedBag),
    ) -> Result<(), DistError> {
        let sh = self
            .shading
            .as_ref()
            .ok_or_else(|| DistError::Record("no shading data".into()))?;
        if material as usize >= sh.materials.len()
            || light.is_some_and(|l| l as usize >= sh.lights.len())
        {
            return Err(DistError::Record(format!(
                "hit with material {material} / light {light:?} out of range"
            )));
        }
        let o = on_hit(&sh.shading(), path, ray, geom, material, light);
        self.contribute(path, o.emitted, out);
        if let Some(sr) = o.shadow {
            // A shadow ray carries its pixel and its radiance, already weighted.
            let sp = shadow_path(path.pixel, sr.o);
            self.start_ray(
                sr.o,
                sr.d,
                sr.tmax,
                sp,
                sr.l * path.weight,
                RayKind::Shadow,
                out,
            )?;
        }
        match o.next {
            Some((r, st)) => self.start_ray(
                r.o,
                r.d,
                f32::INFINITY,
                st,
                Vec3::ZERO,
                RayKind::Bounce,
                out,
            ),
            None => {
                self.end_path();
                Ok(())
            }
        }
    }

    /// Send a contribution to the film, weighted by its sample's filter weight.
    fn contribute(&mut self, path: &PathState, l: Vec3, out: &mut dyn FnMut(SealedBag)) {
        if l == Vec3::ZERO {
            return;
        }
        if !l.is_finite() {
            self.stats.bad_contributions += 1;
            return;
        }
        let max = self
            .shading
            .as_ref()
            .map_or(f32::INFINITY, |s| s.film.max_component);
        let m = l.max_element();
        let l = if m > max { l * (max / m) } else { l };
        let pixel = path.pixel.y * self.width + path.pixel.x;
        self.emit(
            Service::Accum,
            Record::Sample(SampleMsg {
                pixel,
                rgb: path.weight * l,
            }),
            out,
        );
    }

    fn film_pixel(&self, x: u32, y: u32) -> Option<UVec2> {
        let b = self.film_bounds;
        (x >= b.min.x && y >= b.min.y && x < b.max.x && y < b.max.y)
            .then(|| UVec2::new(x - b.min.x, y - b.min.y))
    }

    fn accumulate(&mut self, s: SampleMsg) -> Result<(), DistError> {
        let p = self
            .film_pixel(s.pixel % self.width.max(1), s.pixel / self.width.max(1))
            .ok_or_else(|| {
                DistError::Record(format!("sample for pixel {} outside the film", s.pixel))
            })?;
        let film = self
            .film
            .as_mut()
            .ok_or_else(|| DistError::Record("sample at a worker without a film".into()))?;
        film.add_weighted(p, s.rgb);
        Ok(())
    }

    fn weights(&mut self, w: &WeightTile) -> Result<(), DistError> {
        if w.weights.len() != (w.w * w.h) as usize {
            return Err(DistError::Record("weight tile of the wrong size".into()));
        }
        for y in 0..w.h {
            for x in 0..w.w {
                let p = self.film_pixel(w.x0 + x, w.y0 + y).ok_or_else(|| {
                    DistError::Record(format!(
                        "weights for pixel ({}, {}) outside the film",
                        w.x0 + x,
                        w.y0 + y
                    ))
                })?;
                let film = self.film.as_mut().ok_or_else(|| {
                    DistError::Record("weights at a worker without a film".into())
                })?;
                film.add_weight(p, w.weights[(y * w.w + x) as usize]);
                let width = self.film_bounds.size().x;
                if let Some(c) = self.sample_counts.get_mut((p.y * width + p.x) as usize) {
                    *c += w.samples;
                }
            }
        }
        self.stats.film_samples += w.samples as u64 * w.weights.len() as u64;
        Ok(())
    }
}
