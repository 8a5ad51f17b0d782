//! What a render will cost, predicted from its profiling pass before any worker pool is
//! provisioned (`rayfarm plan`).
//!
//! The profiling pass runs each service on a worker of its own at a low resolution and
//! measures, per service, the compute seconds of its bags and the rays it sent to each
//! treelet, by the treelet the ray left. The render is that pass scaled: by its paths
//! (pixels × samples over the profile's paths) and, when the render traces deeper than
//! the profile, by how many more segments a path has (a geometric continuation of the
//! survival the profile measured, [`depth_factor`]). Under an allocation of `n` workers:
//!
//! * a worker is busy for the sum of its services' scaled work, each divided among the
//!   workers hosting it, the root treelet's filling the least busy first; the busiest
//!   worker, or the cores the workers share, bounds the wall time, and the treelets' load
//!   time (at the rate the profile loaded them) comes first;
//! * a ray crosses the network where the worker holding it lacks the treelet it needs
//!   next, a ray being held where it arrived;
//! * ray bags weigh what the profile's hops did; the other records (samples) cross unless
//!   the worker that made them hosts Accum.
//!
//! What crossing rays carry, and how full bags compress, the profile cannot show: `plan`
//! measures them, with each worker's work, on a trial of the allocation
//! ([`Forecaster::with_trial`]).

use super::DistError;
use super::allocate::{Allocation, ServiceLoad};
use super::job::RunStats;
use super::memory::{RESERVE_BYTES, fit_bytes};
use super::service::Service;
use crate::prepared::spec::Manifest;
use serde::Serialize;

/// Where the workers run, which changes what the same allocation costs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Runtime {
    /// A cluster: every worker has a core of its own and every bag crosses the network
    /// through Redis, samples included (the operator's Accum keeps its film durable).
    Cluster,
    /// `rayfarm render --workers N`: the workers are threads sharing `cores`, the render
    /// takes the treelets its profiling pass loaded, and samples made on the worker
    /// hosting Accum stay there.
    Embedded {
        /// Cores the workers share.
        cores: u32,
    },
}

/// The figures of the profiling pass a forecast scales (see the module's doc).
#[derive(Clone, Debug, Serialize)]
pub struct ProfileFigures {
    /// Paths the pass traced.
    pub paths: u64,
    /// Its depth (at most the render's).
    pub depth: u32,
    /// Closest-hit rays a path.
    pub segments_per_path: f64,
    /// Compressed over uncompressed bytes of its ray bags.
    pub ray_compression: f64,
    /// Compressed over uncompressed bytes of its other bags (samples, hits).
    pub other_compression: f64,
    /// Seconds of treelet loading a blob byte.
    pub load_seconds_per_byte: f64,
    /// Its wall seconds.
    pub seconds: f64,
}

impl ProfileFigures {
    /// The figures of a profiling run of `depth` bounces on `cores` cores; `m` is the
    /// manifest its treelets come from.
    pub fn of(run: &RunStats, depth: u32, cores: u32, m: &Manifest) -> ProfileFigures {
        let paths = run.paths.max(1) as f64;
        // The workers loaded at once on `cores` cores: the longest load, on every core,
        // loaded every treelet's blob.
        let load_wall = run
            .workers
            .iter()
            .map(|w| w.load_seconds)
            .fold(0.0, f64::max);
        let load_s = load_wall * cores.clamp(1, run.workers.len().max(1) as u32) as f64;
        let load_b: u64 = run
            .workers
            .iter()
            .flat_map(|w| &w.treelets)
            .filter_map(|t| m.treelets.get(*t as usize))
            .map(|t| t.bytes)
            .sum();
        ProfileFigures {
            paths: run.paths,
            depth,
            segments_per_path: run.closest_rays as f64 / paths,
            ray_compression: ratio(run.ray_bag_bytes, run.ray_bag_bytes_uncompressed),
            other_compression: ratio(
                run.bytes_compressed.saturating_sub(run.ray_bag_bytes),
                run.bytes_uncompressed
                    .saturating_sub(run.ray_bag_bytes_uncompressed),
            ),
            load_seconds_per_byte: if load_b > 0 {
                load_s / load_b as f64
            } else {
                0.0
            },
            seconds: run.seconds,
        }
    }
}

/// The predicted cost of one render on `workers` workers.
#[derive(Clone, Debug, Serialize)]
pub struct Forecast {
    /// Workers.
    pub workers: u32,
    /// The allocation the render would make (from the same profile).
    pub allocation: Allocation,
    /// Its one-line summary.
    pub allocation_summary: String,
    /// Each worker's memory: its scene data at the most (while loading) and the runtime's
    /// reserve; what its pod's memory request should be.
    pub worker_memory_bytes: Vec<u64>,
    /// Seconds loading treelets before the first bag (none embedded, where the
    /// profiling pass loaded them).
    pub load_seconds: f64,
    /// Seconds of wall time of the render phase, loading included.
    pub render_seconds: f64,
    /// CPU-hours the workers are held for (cores × wall time).
    pub cpu_hours: f64,
    /// Rays sent from one worker to another.
    pub ray_transfers: f64,
    /// Bytes of bags sent, as sent.
    pub wire_bytes: f64,
    /// The part of `wire_bytes` in ray bags.
    pub ray_wire_bytes: f64,
    /// Bytes a second through the Redis shards (each bag written once and read once).
    pub redis_bytes_per_second: f64,
    /// Whether the ray transfers, bytes and workers' work are scaled from a trial of this
    /// allocation at the profile's size ([`Forecaster::with_trial`]); else they are
    /// modelled from the profile's per-service work and hops alone.
    pub traffic_from_trial: bool,
}

/// A plan: the render at the workers asked for, and at the count that would be fastest
/// without costing more CPU-hours.
#[derive(Clone, Debug, Serialize)]
pub struct Plan {
    /// Where the forecast assumes the workers run.
    pub runtime: Runtime,
    /// Paths the render traces.
    pub paths: u64,
    /// Its depth.
    pub depth: u32,
    /// Segments a path has at the render's depth over the profile's.
    pub depth_factor: f64,
    /// What the profiling pass measured.
    pub profile: ProfileFigures,
    /// At the workers asked for.
    pub asked: Forecast,
    /// The fewest-seconds forecast among 1 to 4× the workers asked for whose CPU-hours
    /// are at most `asked`'s (`asked` itself when no other is).
    pub fastest_at_same_cost: Forecast,
}

/// Segments a path has at depth `to` over depth `from`, for a profile of `from` bounces
/// that averaged `segments` closest-hit rays a path: each bounce is taken to continue a
/// path with the same probability `q`, solved from `Σ_{i≤from} qⁱ = segments`. 1 when
/// `to ≤ from`.
pub fn depth_factor(segments: f64, from: u32, to: u32) -> f64 {
    if to <= from || !segments.is_finite() {
        return 1.0;
    }
    let sum = |q: f64, d: u32| (0..=d).map(|i| q.powi(i as i32)).sum::<f64>();
    let most = (from + 1) as f64;
    let q = if segments >= most {
        1.0
    } else if segments <= 1.0 {
        0.0
    } else {
        let (mut lo, mut hi) = (0.0, 1.0);
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if sum(mid, from) < segments {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        0.5 * (lo + hi)
    };
    sum(q, to) / sum(q, from)
}

/// A profiling pass as a forecast reads it.
pub struct ProfileRun<'a> {
    /// The run.
    pub run: &'a RunStats,
    /// The loads it measured ([`super::job::loads_of`]).
    pub loads: &'a [ServiceLoad],
    /// Its depth (the profile pass's, at most the render's).
    pub depth: u32,
    /// The cores of the process it ran in (the embedded runtime's).
    pub cores: u32,
}

/// The render of a manifest scaled from its profiling pass: forecasts for any allocation.
pub struct Forecaster<'a> {
    m: &'a Manifest,
    loads: &'a [ServiceLoad],
    /// Render paths over profiled paths.
    scale: f64,
    /// Segments a path, render over profile.
    depth: f64,
    paths: u64,
    figures: ProfileFigures,
    runtime: Runtime,
    paging: bool,
}

impl<'a> Forecaster<'a> {
    /// The render of `m` (the job's manifest, overrides applied) from `profile`, on
    /// `runtime`, its workers paging their treelets when `paging`.
    pub fn new(
        m: &'a Manifest,
        profile: &ProfileRun<'a>,
        runtime: Runtime,
        paging: bool,
    ) -> Forecaster<'a> {
        let render_depth = m.settings.max_depth;
        let figures = ProfileFigures::of(
            profile.run,
            profile.depth.min(render_depth),
            profile.cores,
            m,
        );
        let size = m.film.bounds.size();
        let paths = size.x as u64 * size.y as u64 * m.settings.spp as u64;
        Forecaster {
            m,
            loads: profile.loads,
            scale: paths as f64 / figures.paths.max(1) as f64,
            depth: depth_factor(figures.segments_per_path, figures.depth, render_depth),
            paths,
            figures,
            runtime,
            paging,
        }
    }

    /// The plan at `workers` workers and at the count from 1 to 4× that would be fastest
    /// at no more CPU-hours; `allocate(n)` makes the allocation the render would make
    /// with `n` workers (a count it refuses is no candidate).
    pub fn plan(
        &self,
        workers: u32,
        allocate: &dyn Fn(u32) -> Result<Allocation, DistError>,
    ) -> Result<Plan, DistError> {
        let asked = self.forecast(workers, allocate(workers)?);
        let mut fastest = asked.clone();
        for n in 1..=workers.saturating_mul(4).clamp(1, 1024) {
            if n == workers {
                continue;
            }
            let Ok(a) = allocate(n) else { continue };
            let f = self.forecast(n, a);
            if f.cpu_hours <= asked.cpu_hours * (1.0 + 1e-9)
                && f.render_seconds < fastest.render_seconds
            {
                fastest = f;
            }
        }
        Ok(Plan {
            runtime: self.runtime,
            paths: self.paths,
            depth: self.m.settings.max_depth,
            depth_factor: self.depth,
            profile: self.figures.clone(),
            asked,
            fastest_at_same_cost: fastest,
        })
    }
}

impl Forecaster<'_> {
    /// How much more of `s`'s work the render has than the profile: tracing and shading
    /// grow with the segments of a path, the film's with its paths.
    fn scale_of(&self, s: Service) -> f64 {
        match s {
            Service::Accum => self.scale,
            _ => self.scale * self.depth,
        }
    }

    /// Rays sent between workers under `a`: each profiled hop `s → t` crosses where the
    /// worker holding the ray at `s` lacks `t`. Where a ray is held follows where it came
    /// from: a ray sent to a service its sender's worker also hosts stays there, one from
    /// elsewhere goes to any of the service's hosts, and camera rays start where the root
    /// treelet's work is done (`camera`: its work on each worker). The profile counted the
    /// hops out of each service by the service the ray had left
    /// ([`ServiceLoad::rays_by_origin`]), so a bounce that comes back to its treelet
    /// through the root stays on that treelet's worker; each service's share of rays on
    /// each worker is iterated to a fixed point from an even one. A hop weighs what the
    /// profile's rays from `s` to `t` did; the other records a service sends (samples)
    /// cross where the worker holding its rays lacks Accum, or always on a cluster.
    fn traffic(&self, a: &Allocation, n: u32, camera: &[f64]) -> Traffic {
        let n = n as usize;
        let hosts =
            |s: Service| -> Vec<usize> { a.hosts(s).into_iter().map(|w| w as usize).collect() };
        let mut services: Vec<Service> = self.loads.iter().map(|l| l.service).collect();
        services.extend(
            self.loads
                .iter()
                .flat_map(|l| l.rays_to.iter().map(|p| p.0)),
        );
        services.sort();
        services.dedup();
        let index = |s: Service| services.binary_search(&s).ok();
        // share[i][w]: the fraction of the rays at service i held on worker w.
        let even = |s: Service| {
            let h = hosts(s);
            let mut v = vec![0.0; n];
            for &w in &h {
                v[w] = 1.0 / h.len() as f64;
            }
            v
        };
        let mut share: Vec<Vec<f64>> = services.iter().map(|&s| even(s)).collect();
        let cam_total: f64 = camera.iter().sum();
        let cam: Vec<f64> = if cam_total > 0.0 {
            camera.iter().map(|c| c / cam_total).collect()
        } else {
            even(Service::Trace(self.m.root_treelet))
        };
        // Where rays held as `from` (a share over workers) are once sent to `t`, and the
        // part of them that crossed.
        let land = |from: &[f64], t: Service| -> (Vec<f64>, f64) {
            let to = hosts(t);
            let mut at = vec![0.0; n];
            let mut away = 0.0;
            for (w, &p) in from.iter().enumerate() {
                if p == 0.0 {
                    continue;
                }
                if to.contains(&w) {
                    at[w] += p;
                } else {
                    away += p;
                    for &v in &to {
                        at[v] += p / to.len() as f64;
                    }
                }
            }
            (at, away)
        };
        let mut total = Traffic {
            rays: 0.0,
            ray_bytes: 0.0,
            other_bytes: 0.0,
        };
        for _ in 0..8 {
            let mut inflow: Vec<Vec<f64>> = vec![vec![0.0; n]; services.len()];
            total.rays = 0.0;
            total.ray_bytes = 0.0;
            // Camera rays are held where the root treelet's work is done.
            if let Some(r) = index(Service::Trace(self.m.root_treelet)) {
                for (w, p) in cam.iter().enumerate() {
                    inflow[r][w] += p * self.figures.paths as f64;
                }
            }
            for l in self.loads {
                let Some(i) = index(l.service) else { continue };
                let count = |t: Service| l.rays_to.iter().find(|p| p.0 == t).map_or(0, |p| p.1);
                let bytes = |t: Service| {
                    let b = l.ray_bytes_to.iter().find(|p| p.0 == t).map_or(0, |p| p.1);
                    b as f64 / count(t).max(1) as f64
                };
                let mut hop = |at_s: &[f64], t: Service, rays: u64| {
                    if let Some(j) = index(t) {
                        let (at, away) = land(at_s, t);
                        for (w, p) in at.iter().enumerate() {
                            inflow[j][w] += p * rays as f64;
                        }
                        let crossed = away * rays as f64 * self.scale_of(l.service);
                        total.rays += crossed;
                        total.ray_bytes += crossed * bytes(t);
                    }
                };
                if l.rays_by_origin.is_empty() {
                    for &(t, rays) in &l.rays_to {
                        hop(&share[i], t, rays);
                    }
                    continue;
                }
                for (origin, to) in &l.rays_by_origin {
                    let at_s = match origin.and_then(index) {
                        Some(o) => land(&share[o], l.service).0,
                        None => cam.clone(),
                    };
                    for &(t, rays) in to {
                        hop(&at_s, t, rays);
                    }
                }
            }
            for (i, f) in inflow.into_iter().enumerate() {
                let sum: f64 = f.iter().sum();
                if sum > 0.0 {
                    share[i] = f.into_iter().map(|x| x / sum).collect();
                }
            }
        }
        let accum = hosts(Service::Accum);
        for l in self.loads {
            let bagged = match (self.runtime, index(l.service)) {
                (Runtime::Embedded { .. }, Some(i)) => share[i]
                    .iter()
                    .enumerate()
                    .filter(|(w, _)| !accum.contains(w))
                    .map(|(_, p)| p)
                    .sum(),
                _ => 1.0,
            };
            total.other_bytes += l.other_bytes_out as f64 * self.scale * bagged;
        }
        total
    }

    /// Take `f`'s ray transfers, bytes and each worker's work from `trial`, a run of `f`'s allocation on as
    /// many paths as the profile traced, at the render's samples per pixel and depth
    /// ([`super::embedded::trial_embedded`]), scaled by paths. What rays carry when they
    /// cross depends on how much of their traversal stayed on one worker, which the
    /// profile (every treelet alone) cannot show: on a terrain the rays crossing in the
    /// render carried 29 B where the profile's hops averaged 36 B. On a cluster the
    /// samples are the model's (there they always travel; in the trial a worker hosting
    /// Accum keeps its own).
    pub fn with_trial(&self, f: &mut Forecast, trial: &RunStats) {
        let s = self.paths as f64 / trial.paths.max(1) as f64;
        f.ray_transfers = trial.ray_transfers as f64 * s;
        let other = match self.runtime {
            Runtime::Embedded { .. } => {
                trial.bytes_compressed.saturating_sub(trial.ray_bag_bytes) as f64 * s
            }
            Runtime::Cluster => f.wire_bytes - f.ray_wire_bytes,
        };
        f.ray_wire_bytes = trial.ray_bag_bytes as f64 * s;
        f.wire_bytes = f.ray_wire_bytes + other;
        // Each worker busy for its CPU seconds in the trial, scaled.
        let busy: Vec<f64> = trial.workers.iter().map(|w| w.cpu_seconds * s).collect();
        if busy.iter().any(|b| *b > 0.0) {
            f.render_seconds = f.load_seconds + self.bound(&busy, f.workers);
            f.cpu_hours = self.cores(f.workers) as f64 * f.render_seconds / 3600.0;
        }
        f.redis_bytes_per_second = redis_rate(f.wire_bytes, f.render_seconds);
        f.traffic_from_trial = true;
    }

    /// The cores `n` workers run on.
    fn cores(&self, n: u32) -> u32 {
        match self.runtime {
            Runtime::Cluster => n.max(1),
            Runtime::Embedded { cores } => cores.clamp(1, n.max(1)),
        }
    }

    /// The wall time of work `busy` a worker on `n` workers: the busiest one's, or all of
    /// it over the cores they share.
    fn bound(&self, busy: &[f64], n: u32) -> f64 {
        let most = busy.iter().copied().fold(0.0, f64::max);
        most.max(busy.iter().sum::<f64>() / self.cores(n) as f64)
    }

    /// The render on the `n` workers of allocation `a`.
    pub fn forecast(&self, n: u32, a: Allocation) -> Forecast {
        let hosts = |s: Service| a.per_service.iter().find(|p| p.0 == s).map_or(1, |p| p.1);
        let work = |s: Service| a.work.iter().find(|p| p.0 == s).map_or(0.0, |p| p.1);
        // The root treelet's bags go to whichever of its hosts is least busy: its work
        // fills the workers up from their other services' (water-filling), and camera
        // rays start where it lands.
        let root = Service::Trace(self.m.root_treelet);
        let other: Vec<f64> = a
            .workers
            .iter()
            .map(|w| {
                w.iter()
                    .filter(|&&s| s != root)
                    .map(|&s| work(s) * self.scale_of(s) / hosts(s).max(1) as f64)
                    .sum()
            })
            .collect();
        let root_hosts = a.hosts(root);
        let at_root = fill(
            &root_hosts
                .iter()
                .map(|&w| other[w as usize])
                .collect::<Vec<_>>(),
            work(root) * self.scale_of(root),
        );
        let mut root_share = vec![0.0; n as usize];
        for (&w, r) in root_hosts.iter().zip(&at_root) {
            root_share[w as usize] = *r;
        }
        let busy: Vec<f64> = other.iter().zip(&root_share).map(|(o, r)| o + r).collect();
        // Embedded, the render takes the treelets its profiling pass loaded.
        let loading: Vec<f64> = match self.runtime {
            Runtime::Embedded { .. } => Vec::new(),
            Runtime::Cluster => a
                .workers
                .iter()
                .map(|w| {
                    w.iter()
                        .filter_map(|s| match *s {
                            Service::Trace(t) => self.m.treelets.get(t as usize),
                            _ => None,
                        })
                        .map(|t| t.bytes as f64 * self.figures.load_seconds_per_byte)
                        .sum()
                })
                .collect(),
        };
        let load_seconds = self.bound(&loading, n);
        let render_seconds = load_seconds + self.bound(&busy, n);
        let traffic = self.traffic(&a, n, &root_share);
        let ray_wire_bytes = traffic.ray_bytes * self.figures.ray_compression;
        let wire_bytes = ray_wire_bytes + traffic.other_bytes * self.figures.other_compression;
        let worker_memory_bytes = a
            .workers
            .iter()
            .map(|w| fit_bytes(self.m, w, self.paging) + RESERVE_BYTES)
            .collect();
        Forecast {
            workers: n,
            allocation_summary: a.summary(),
            allocation: a,
            worker_memory_bytes,
            load_seconds,
            render_seconds,
            cpu_hours: self.cores(n) as f64 * render_seconds / 3600.0,
            ray_transfers: traffic.rays,
            wire_bytes,
            ray_wire_bytes,
            redis_bytes_per_second: redis_rate(wire_bytes, render_seconds),
            traffic_from_trial: false,
        }
    }
}

/// Bytes a second through Redis for `wire` bytes in `seconds`: each bag is written once
/// and read once.
fn redis_rate(wire: f64, seconds: f64) -> f64 {
    if seconds > 0.0 {
        2.0 * wire / seconds
    } else {
        0.0
    }
}

/// `a / b`, 1 when `b` is 0.
fn ratio(a: u64, b: u64) -> f64 {
    if b == 0 { 1.0 } else { a as f64 / b as f64 }
}

/// What crosses between workers, uncompressed ([`Forecaster::traffic`]).
struct Traffic {
    rays: f64,
    ray_bytes: f64,
    other_bytes: f64,
}

/// Water-filling: `total` work spread over workers already busy for `busy` so that the
/// least busy get it first (as bags go to the least loaded host), each one's part.
fn fill(busy: &[f64], total: f64) -> Vec<f64> {
    if busy.is_empty() || total <= 0.0 {
        return vec![0.0; busy.len()];
    }
    let mut sorted = busy.to_vec();
    sorted.sort_by(f64::total_cmp);
    // The level L with Σ max(0, L − busy) = total: raise it past each worker in turn.
    let mut level = sorted[0] + total;
    for k in 1..sorted.len() {
        let below: f64 = sorted[..k].iter().sum();
        let l = (total + below) / k as f64;
        if l <= sorted[k] {
            level = l;
            break;
        }
        level = (total + below + sorted[k]) / (k + 1) as f64;
    }
    busy.iter().map(|b| (level - b).max(0.0)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn water_filling_gives_the_least_busy_first() {
        let f = fill(&[0.0, 1.0, 3.0], 2.0);
        // Level 1.5: 1.5 and 0.5 to the first two, none to the busiest.
        assert!((f[0] - 1.5).abs() < 1e-12 && (f[1] - 0.5).abs() < 1e-12 && f[2] == 0.0);
        let g = fill(&[0.0, 1.0, 3.0], 10.0);
        assert!(((g.iter().sum::<f64>()) - 10.0).abs() < 1e-12);
        assert!((g[0] - g[2] - 3.0).abs() < 1e-12, "{g:?}");
        assert_eq!(fill(&[], 1.0), Vec::<f64>::new());
    }

    #[test]
    fn the_depth_factor_continues_the_profiled_survival() {
        // Every path survives every bounce: segments grow as the depth.
        assert!((depth_factor(6.0, 5, 8) - 9.0 / 6.0).abs() < 1e-9);
        // No path survives its first segment: deeper renders add nothing.
        assert_eq!(depth_factor(1.0, 5, 8), 1.0);
        // Half survive each bounce: 1 + ½ + … + ½⁵ measured, to ½⁸.
        let s5: f64 = (0..=5).map(|i| 0.5f64.powi(i)).sum();
        let s8: f64 = (0..=8).map(|i| 0.5f64.powi(i)).sum();
        assert!((depth_factor(s5, 5, 8) - s8 / s5).abs() < 1e-9);
        // The render no deeper than the profile.
        assert_eq!(depth_factor(3.0, 5, 5), 1.0);
        assert_eq!(depth_factor(3.0, 5, 2), 1.0);
    }
}
