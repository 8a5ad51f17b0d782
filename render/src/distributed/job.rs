//! What every runtime of a distributed job shares (the embedded threads, the worker
//! processes, the orchestrator): the job's manifest with overrides applied, its
//! services, the profiling pass's settings and measured loads, the camera bags that
//! start a job, and the per-run statistics and worker reports.

use super::allocate::ServiceLoad;
use super::bag::{BagBuilder, Codec, SealedBag};
use super::records::{CameraTask, Record};
use super::scheduler::SchedulerStats;
use super::service::Service;
use super::shading::{light_images, material_image_sets};
use super::worker::{CAMERA_SENDER, CAMERA_TILE, WorkerStats};
use crate::builder::Overrides;
use crate::prepared::spec::{Manifest, film_from_spec, film_spec};
use glam::UVec2;
use serde::Serialize;
use std::collections::BTreeMap;

/// One worker's account of a run.
#[derive(Clone, Debug, Serialize, serde::Deserialize)]
pub struct WorkerReport {
    /// Worker id.
    pub id: u32,
    /// Services hosted.
    pub services: Vec<String>,
    /// Treelets held resident.
    pub treelets: Vec<u32>,
    /// Bytes of geometry and images held (the most at once: a paging worker's holdings
    /// change).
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
    /// Treelets it took as an earlier phase of the job left them resident, instead of
    /// loading them (the profiling→render switch).
    #[serde(default)]
    pub kept_treelets: u32,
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
    /// The busiest worker's CPU seconds over the mean (1: perfectly balanced): how much
    /// longer than necessary the job kept its workers.
    pub worker_cpu_spread: f64,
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
    pub orchestrator: SchedulerStats,
}

/// Bytes in a GiB (for the summaries).
const GIB: f64 = (1u64 << 30) as f64;

impl RunStats {
    /// A line on the treelets the workers paged, if any did (their budgets could not hold
    /// the scene): how many were loaded as rays needed them, the blob bytes and seconds
    /// that took, how many were dropped for room, and the most scene data a worker held.
    pub fn paging_summary(&self) -> Option<String> {
        let sum = |f: &dyn Fn(&WorkerStats) -> u64| -> u64 {
            self.workers.iter().map(|w| f(&w.stats)).sum()
        };
        let paged_in = sum(&|s| s.treelets_paged_in);
        if paged_in == 0 {
            return None;
        }
        let seconds: f64 = self.workers.iter().map(|w| w.stats.page_in_seconds).sum();
        let held = self
            .workers
            .iter()
            .map(|w| w.resident_bytes)
            .max()
            .unwrap_or(0);
        Some(format!(
            "paging: {paged_in} treelets loaded as rays needed them ({:.2} GiB of blobs, \
             {seconds:.1} s), {} dropped for room; the most a worker held: {:.2} GiB",
            sum(&|s| s.page_in_bytes) as f64 / GIB,
            sum(&|s| s.treelets_paged_out),
            held as f64 / GIB
        ))
    }

    /// Add `o`, a later run of the same job on the same workers (a pass of a render
    /// stopped on a budget), to this one: its counts and seconds, and each worker's
    /// (`spp` stays: the caller knows the samples the passes reached).
    pub fn absorb(&mut self, o: &RunStats) {
        self.seconds += o.seconds;
        self.load_seconds = self.load_seconds.max(o.load_seconds);
        self.cpu_seconds += o.cpu_seconds;
        self.ray_transfers += o.ray_transfers;
        self.bags += o.bags;
        self.bytes_uncompressed += o.bytes_uncompressed;
        self.bytes_compressed += o.bytes_compressed;
        self.ray_bag_bytes += o.ray_bag_bytes;
        self.ray_bag_bytes_uncompressed += o.ray_bag_bytes_uncompressed;
        self.closest_rays += o.closest_rays;
        self.shadow_rays += o.shadow_rays;
        self.paths += o.paths;
        self.film_samples += o.film_samples;
        self.bad_contributions += o.bad_contributions;
        self.compress_seconds += o.compress_seconds;
        for w in &o.workers {
            match self.workers.iter_mut().find(|x| x.id == w.id) {
                Some(x) => {
                    x.cpu_seconds += w.cpu_seconds;
                    x.load_seconds += w.load_seconds;
                    x.resident_bytes = x.resident_bytes.max(w.resident_bytes);
                    x.peak_rss_bytes = x.peak_rss_bytes.max(w.peak_rss_bytes);
                    x.stats.absorb(&w.stats);
                }
                None => self.workers.push(w.clone()),
            }
        }
        let cpu: Vec<f64> = self.workers.iter().map(|w| w.cpu_seconds).collect();
        self.worker_cpu_spread = super::allocate::spread(&cpu);
    }

    /// Sum the workers' accounts of a run of `m` that took `seconds`.
    pub fn from_reports(
        m: &Manifest,
        seconds: f64,
        workers: Vec<WorkerReport>,
        orchestrator: SchedulerStats,
    ) -> RunStats {
        let mut run = RunStats {
            resolution: m.film.resolution,
            spp: m.settings.spp,
            seconds,
            load_seconds: 0.0,
            cpu_seconds: 0.0,
            worker_cpu_spread: 1.0,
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
        let cpu: Vec<f64> = workers.iter().map(|w| w.cpu_seconds).collect();
        run.worker_cpu_spread = super::allocate::spread(&cpu);
        run.workers = workers;
        run
    }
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

/// The size of a profiling pass: a small, short render whose per-service work sizes the
/// worker pool before the real one starts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ProfilePass {
    /// Film width in pixels (at most the film's).
    pub width: u32,
    /// Film height (`None`: the film's aspect at `width`; at most the film's).
    pub height: Option<u32>,
    /// Samples per pixel.
    pub spp: u32,
    /// Paths of at most this many bounces.
    pub depth: u32,
}

impl ProfilePass {
    /// `width` pixels wide in the film's aspect, 1 spp, paths of at most `depth` bounces.
    pub fn new(width: u32, depth: u32) -> ProfilePass {
        ProfilePass {
            width,
            height: None,
            spp: 1,
            depth,
        }
    }
}

/// The overrides that turn a job into its profiling pass `p` (its depth at most the
/// job's).
pub fn profile_overrides(m: &Manifest, p: &ProfilePass) -> Overrides {
    let res = m.film.resolution;
    let w = p.width.min(res.x).max(1);
    let h = match p.height {
        Some(h) => h.min(res.y).max(1),
        None => ((w as f64 * res.y as f64 / res.x as f64).round() as u32).max(1),
    };
    Overrides {
        spp: Some(p.spp.max(1)),
        resolution: Some(UVec2::new(w, h)),
        // No deeper than the render: a shallow scene's profile measures its own work.
        max_depth: Some(p.depth.min(m.settings.max_depth)),
        seed: None,
    }
}

/// The job of a forecast's trial ([`super::forecast::Forecaster::with_trial`]): the paths
/// of the profiling pass `pass` at the render's samples per pixel and depth, on at least
/// four camera tiles for each of `workers` workers (so that every worker has its share).
pub fn trial_overrides(m: &Manifest, pass: &ProfilePass, workers: usize) -> Overrides {
    let p = profile_overrides(m, pass);
    let res = m.film.resolution;
    let profile = p.resolution.unwrap_or(res);
    let spp = m.settings.spp.max(1);
    let tiles = (4 * workers.max(1) * (CAMERA_TILE * CAMERA_TILE) as usize) as f64;
    let paths = profile.x as f64 * profile.y as f64 * p.spp.unwrap_or(1) as f64;
    let pixels = (paths / spp as f64)
        .max(tiles)
        .min(res.x as f64 * res.y as f64);
    let aspect = res.x as f64 / res.y.max(1) as f64;
    let w = ((pixels * aspect).sqrt().round() as u32).clamp(1, res.x.max(1));
    let h = ((pixels / w as f64).round() as u32).clamp(1, res.y.max(1));
    Overrides {
        spp: None,
        resolution: Some(UVec2::new(w, h)),
        max_depth: None,
        seed: None,
    }
}

/// Per-service loads measured by a profiling run (one service per worker).
pub fn loads_of(run: &RunStats) -> Vec<ServiceLoad> {
    // The service of each worker hosting one (as in profiling), by worker id.
    let alone: BTreeMap<u32, Service> = run
        .workers
        .iter()
        .filter(|w| w.stats.work.len() == 1)
        .filter_map(|w| Some((w.id, Service::parse(w.stats.work.keys().next()?)?)))
        .collect();
    let pairs = |counts: &[u64]| -> Vec<(Service, u64)> {
        counts
            .iter()
            .enumerate()
            .filter(|(_, n)| **n > 0)
            .map(|(t, n)| (Service::Trace(t as u32), *n))
            .collect()
    };
    let mut out = Vec::new();
    for w in &run.workers {
        // The rays a worker sent are its service's when it hosts one (as in profiling).
        let alone_here = w.stats.work.len() == 1;
        for (name, work) in &w.stats.work {
            if let Some(s) = Service::parse(name) {
                let (rays_to, rays_by_origin, ray_bytes_to, other_bytes_out) = if alone_here {
                    let by = w
                        .stats
                        .rays_to_from
                        .iter()
                        .filter_map(|(from, counts)| {
                            let origin = if *from == CAMERA_SENDER {
                                None
                            } else {
                                Some(*alone.get(from)?)
                            };
                            Some((origin, pairs(counts)))
                        })
                        .collect();
                    (
                        pairs(&w.stats.rays_to),
                        by,
                        pairs(&w.stats.ray_bytes_to),
                        w.stats.other_raw_bytes_out,
                    )
                } else {
                    (Vec::new(), Vec::new(), Vec::new(), 0)
                };
                out.push(ServiceLoad {
                    service: s,
                    requests: work.requests,
                    compute_seconds: work.compute_seconds,
                    bytes: work.bytes,
                    rays_to,
                    rays_by_origin,
                    ray_bytes_to,
                    other_bytes_out,
                });
            }
        }
    }
    out
}

/// The job's input: one bag per camera tile (all of its samples) for the root treelet,
/// with ids `1 << 63 | n` (workers number their bags below that).
pub fn camera_bags(m: &Manifest) -> Vec<SealedBag> {
    camera_bags_for(m, 0..m.settings.spp)
}

/// The camera paths a job-input bag starts (0 for any other bag, or one that does not
/// open: its processing reports that). Workers bound a batch by these paths, not by its
/// camera bags: a bag of a one-sample chunk starts a hundredth of the paths of a tile
/// of a whole render, and batches of a few such bags cost more in acknowledgements and
/// output bags than in tracing.
pub fn camera_paths(bag: &[u8], id: u64, width: u32) -> u64 {
    let Ok((_, records)) = super::bag::open_bag(bag, id, width) else {
        return 0;
    };
    records
        .iter()
        .map(|r| match r {
            Record::Camera(t) => t.w as u64 * t.h as u64 * t.s1.saturating_sub(t.s0) as u64,
            _ => 0,
        })
        .sum()
}

/// As [`camera_bags`], for the samples `samples` of every pixel (a chunk of a render in
/// passes), with ids `1 << 63 | samples.start << 24 | n`: the chunks of one phase never
/// share an id (a film has fewer than 2²⁴ camera tiles).
pub fn camera_bags_for(m: &Manifest, samples: std::ops::Range<u32>) -> Vec<SealedBag> {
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
                s0: samples.start,
                s1: samples.end,
            }));
            let id = (1 << 63) | ((samples.start as u64) << 24) | out.len() as u64;
            out.push(bb.seal(id, Codec::None));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::distributed::records::SampleMsg;

    #[test]
    fn a_camera_bag_counts_the_paths_of_its_tasks() {
        let task = |x0, s0, s1| {
            Record::Camera(CameraTask {
                x0,
                y0: 0,
                w: 16,
                h: 8,
                s0,
                s1,
            })
        };
        let mut b = BagBuilder::new(Service::Trace(0), 40);
        b.push(&task(0, 3, 5));
        b.push(&task(16, 0, 1));
        let bag = b.seal(1 << 63, Codec::None);
        assert_eq!(camera_paths(&bag.bytes, 1 << 63, 40), 16 * 8 * 2 + 16 * 8);
        // Other bags start no paths; bytes that do not open count none (the worker's
        // processing reports them).
        let mut s = BagBuilder::new(Service::Accum, 40);
        s.push(&Record::Sample(SampleMsg {
            pixel: 3,
            rgb: glam::Vec3::ONE,
        }));
        assert_eq!(camera_paths(&s.seal(7, Codec::None).bytes, 7, 40), 0);
        assert_eq!(camera_paths(b"not a bag", 7, 40), 0);
        assert_eq!(camera_paths(&bag.bytes, 7, 40), 0, "another bag's id");
    }
}
