//! Profiling-based worker allocation: which services each worker hosts.
//!
//! A profiling run measures, per service, how many bags it processed, the compute time
//! spent and the bytes received. A service's work `W_s` is the time it keeps workers busy,
//! bounded below by both compute and communication (a worker's network link is a shared
//! resource just like its cores). The allocation balances work, not services: a worker's
//! load is the sum over its services of `W_s / hosts(s)` (bags go to the least-loaded
//! host of their service), and the busiest worker bounds the job. A service heavier than
//! a worker's fair share (`ΣW / workers`) is replicated on several workers, light services
//! share workers; with one worker per service or more, workers may instead each host one
//! service, split in proportion to `W_s` (what a Kubernetes pod started for its service
//! needs, [`Sharing::OnePerWorker`]).

use serde::{Serialize, Serializer};

use super::service::Service;

/// Rays sent to each service.
pub type RayCounts = Vec<(Service, u64)>;

/// Measured demand of one service during profiling; the input to [`allocate`].
#[derive(Clone, Debug, Serialize)]
pub struct ServiceLoad {
    /// The service measured.
    #[serde(serialize_with = "ser_service")]
    pub service: Service,
    /// Requests (bags) it processed.
    pub requests: u64,
    /// Total compute time spent on them.
    pub compute_seconds: f64,
    /// Total bytes it received.
    pub bytes: u64,
    /// Rays it sent to each other service (measured where it had a worker of its own,
    /// as in profiling): what keeps talkative treelets on one worker
    /// ([`allocate_with_everywhere`]).
    #[serde(serialize_with = "ser_pairs", skip_serializing_if = "Vec::is_empty")]
    pub rays_to: Vec<(Service, u64)>,
    /// `rays_to` by the service whose bag the rays came out of (`None`: the camera's),
    /// measured as `rays_to` is: which treelet a ray needs next given the one it left
    /// ([`crate::distributed::forecast`]).
    #[serde(skip)]
    pub rays_by_origin: Vec<(Option<Service>, RayCounts)>,
    /// Uncompressed bytes of the rays of `rays_to`, by destination.
    #[serde(skip)]
    pub ray_bytes_to: Vec<(Service, u64)>,
    /// Uncompressed bytes of the other records it sent (samples, hits), measured as
    /// `rays_to` is.
    #[serde(skip)]
    pub other_bytes_out: u64,
}

/// Machine parameters that turn measured bytes into time.
#[derive(Clone, Copy, Debug)]
pub struct CostModel {
    /// Sustained network bandwidth of one worker.
    pub bandwidth_bytes_per_second: f64,
}

impl Default for CostModel {
    /// 10 Gbit/s per worker.
    fn default() -> Self {
        CostModel {
            bandwidth_bytes_per_second: 1.25e9,
        }
    }
}

/// The work `W_s` of a service: `requests × max(T_comp, T_comm)` with per-request compute
/// and transfer times, i.e. `max(compute_seconds, bytes / bandwidth)`; 0 with no requests.
/// Negative or NaN compute counts as 0; a non-positive or NaN bandwidth ignores transfers.
pub fn work(load: &ServiceLoad, m: &CostModel) -> f64 {
    if load.requests == 0 {
        return 0.0;
    }
    let per_req = |total: f64| total / load.requests as f64;
    let t_comp = per_req(load.compute_seconds);
    let bw = m.bandwidth_bytes_per_second;
    let t_comm = if bw > 0.0 {
        per_req(load.bytes as f64) / bw
    } else {
        0.0
    };
    let t = t_comp.max(t_comm); // `max` drops a NaN operand
    if t.is_nan() || t < 0.0 {
        0.0
    } else {
        load.requests as f64 * t
    }
}

/// Why an allocation could not be made.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum AllocError {
    /// There are no workers to allocate.
    #[error("cannot allocate services onto zero workers")]
    NoWorkers,
    /// There are no services to allocate.
    #[error("no services to allocate")]
    NoServices,
    /// A service's measured work is infinite, so proportions are meaningless.
    #[error("service {0} has non-finite work")]
    NonFiniteWork(Service),
    /// One service alone needs more memory than a worker's budget.
    #[error(
        "{service} needs {bytes} bytes of scene data, more than a worker's budget leaves \
         ({budget} bytes): prepare the scene with smaller treelets or give workers more memory"
    )]
    ServiceTooBig {
        /// The service.
        service: Service,
        /// Its bytes.
        bytes: u64,
        /// What a worker may hold.
        budget: u64,
    },
    /// The services cannot be packed onto the workers within their budget.
    #[error(
        "the services need {bytes} bytes of scene data in all; {workers} workers holding at \
         most {budget} bytes each cannot hold them: add workers or memory"
    )]
    DoesNotFit {
        /// All services' bytes.
        bytes: u64,
        /// Workers available.
        workers: u32,
        /// What a worker may hold.
        budget: u64,
    },
}

/// A memory budget an allocation must respect.
pub struct Fit<'a> {
    /// Scene bytes a worker hosting a set of services holds.
    pub bytes: &'a (dyn Fn(&[Service]) -> u64 + Sync),
    /// The most scene bytes one worker may hold.
    pub budget: u64,
}

/// How services may share workers in an allocation ([`allocate_within`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Sharing {
    /// With at least as many workers as services, each worker hosts exactly one service,
    /// heavy services on several (a Kubernetes pod is started for its service); with
    /// fewer workers, as [`Sharing::Balanced`].
    OnePerWorker,
    /// Whatever leaves the busiest worker least busy: heavy services replicated, light
    /// ones sharing workers; one service per worker when that is as good (less memory
    /// per worker).
    Balanced,
}

/// Which services each worker hosts, decided by [`allocate`].
#[derive(Clone, Debug, Serialize)]
pub struct Allocation {
    /// The services each worker hosts (worker index = position), each list sorted.
    #[serde(serialize_with = "ser_workers")]
    pub workers: Vec<Vec<Service>>,
    /// Workers per service, sorted by service.
    #[serde(serialize_with = "ser_pairs")]
    pub per_service: Vec<(Service, u32)>,
    /// The work `W_s` used for each service, sorted by service.
    #[serde(serialize_with = "ser_pairs")]
    pub work: Vec<(Service, f64)>,
}

impl Allocation {
    /// A one-line human summary for logs, e.g. `trace[0]×3 trace[1]×1 shade×1 accum×1`.
    /// When services share workers, the packing is appended, e.g.
    /// `trace[0]×1 shade×1 accum×1 on 2 workers: trace[0] | accum+shade`.
    pub fn summary(&self) -> String {
        let mut out: Vec<String> = self
            .per_service
            .iter()
            .map(|(s, n)| format!("{s}×{n}"))
            .collect();
        if self.workers.iter().any(|w| w.len() > 1) {
            let packing: Vec<String> = self
                .workers
                .iter()
                .map(|w| {
                    let names: Vec<String> = w.iter().map(Service::to_string).collect();
                    names.join("+")
                })
                .collect();
            out.push(format!(
                "on {} workers: {}",
                self.workers.len(),
                packing.join(" | ")
            ));
        }
        out.join(" ")
    }

    /// The modelled load of each worker: the sum over its services of `W_s` divided by
    /// the number of workers hosting `s`. The busiest bounds the job; see
    /// [`Allocation::imbalance`].
    pub fn worker_loads(&self) -> Vec<f64> {
        let hosts = |s: &Service| {
            self.per_service
                .iter()
                .find(|p| p.0 == *s)
                .map_or(1, |p| p.1)
        };
        let work = |s: &Service| self.work.iter().find(|p| p.0 == *s).map_or(0.0, |p| p.1);
        self.workers
            .iter()
            .map(|w| w.iter().map(|s| work(s) / hosts(s).max(1) as f64).sum())
            .collect()
    }

    /// The busiest worker's modelled load over the mean (1 = perfectly balanced; 1 with
    /// no measured work).
    pub fn imbalance(&self) -> f64 {
        spread(&self.worker_loads())
    }

    /// The indices of the workers hosting `s` (ascending); empty if none does.
    pub fn hosts(&self, s: Service) -> Vec<u32> {
        (0u32..)
            .zip(&self.workers)
            .filter(|(_, w)| w.contains(&s))
            .map(|(i, _)| i)
            .collect()
    }
}

/// Max over mean of `xs` (1 for an empty or all-zero list): how much longer the busiest
/// worker is busy than the average one.
pub fn spread(xs: &[f64]) -> f64 {
    let total: f64 = xs.iter().sum();
    if xs.is_empty() || total <= 0.0 || !total.is_finite() {
        return 1.0;
    }
    xs.iter().copied().fold(0.0, f64::max) / (total / xs.len() as f64)
}

/// Allocates `n_workers` workers to `services` (every service that must exist; duplicates
/// are merged, order does not matter) from profiled `loads` (entries for the same service
/// are summed; entries for services not listed are ignored), balanced
/// ([`Sharing::Balanced`]) and without a memory budget.
pub fn allocate(
    loads: &[ServiceLoad],
    services: &[Service],
    n_workers: u32,
    m: &CostModel,
) -> Result<Allocation, AllocError> {
    allocate_within(loads, services, n_workers, m, None, Sharing::Balanced)
}

/// As [`allocate`], keeping every worker's scene bytes within `fit` (when given), with
/// services shared as `sharing` allows.
///
/// Candidates, the one with the least busy busiest worker winning (ties: the earlier):
/// * one service per worker (at least one worker per service): each service one worker,
///   the rest split in proportion to `W_s` by largest remainder (ties: larger `W_s`, then
///   smaller service; all-zero work spreads them round-robin);
/// * packed (always with fewer workers than services; with [`Sharing::Balanced`]):
///   LPT over *pieces*, each service cut into as many replicas as its work has fair
///   shares (`⌈W_s / share⌉`), each replica on a different worker, by piece work
///   descending onto the worker with the least work so far that has room (ties: fewer
///   services, so zero-work services spread out, then smaller index); then, while the
///   busiest worker is more than 5 % over the share, the heaviest piece on it is split
///   once more. Plain LPT (no replica) is a candidate too, so packing never balances
///   worse than it.
///
/// If no packing fits the budget, services are placed largest first where most room is
/// left, which packs tighter but balances work less.
pub fn allocate_within(
    loads: &[ServiceLoad],
    services: &[Service],
    n_workers: u32,
    m: &CostModel,
    fit: Option<&Fit<'_>>,
    sharing: Sharing,
) -> Result<Allocation, AllocError> {
    allocate_impl(loads, services, n_workers, m, fit, sharing, None)
}

/// As [`allocate_within`] with [`Sharing::Balanced`], with service `everywhere` (the
/// root treelet, where every ray starts) on every worker when the budget allows, the
/// other services balanced around it.
///
/// The work model cannot see why: a ray spawned on a worker that does not hold the root
/// treelet is sent away before it is traced, and one spawned where the root is traces
/// on, often into treelets of the same worker. On the 0.5 GB terrain with 2 workers this
/// (with rays started where they are made) cut ray transfers per path from 2.6 to
/// 1.2–1.4. The root's work is split evenly over the workers (camera rays and new rays start where
/// they are made); if no packing fits the budget with a root on every worker, the
/// allocation is [`allocate_within`]'s.
///
/// Then the services that send each other rays ([`ServiceLoad::rays_to`]) are brought
/// together: services move or swap between workers while that lowers the rays crossing
/// between workers and no worker gets more than [`TOGETHER_SLACK`] more work than the
/// balanced packing's busiest. (On the 0.5 GB terrain with 2 workers the balanced
/// packing put one of the eight treelets holding pieces of the terrain tiles on the
/// other worker than the seven others: 1.25 ray transfers per path.)
pub fn allocate_with_everywhere(
    loads: &[ServiceLoad],
    services: &[Service],
    n_workers: u32,
    m: &CostModel,
    fit: Option<&Fit<'_>>,
    everywhere: Service,
) -> Result<Allocation, AllocError> {
    allocate_impl(
        loads,
        services,
        n_workers,
        m,
        fit,
        Sharing::Balanced,
        Some(everywhere),
    )
}

/// How much more work the busiest worker may get than in the balanced packing (a
/// fraction) when services that send each other rays are brought together: a ray
/// transfer costs more than the imbalance it avoids.
pub const TOGETHER_SLACK: f64 = 0.10;

/// Rays between services `i` and `j` (indices of `svcs`), both directions, as an
/// adjacency list per service.
fn traffic(loads: &[ServiceLoad], svcs: &[Service]) -> Vec<Vec<(usize, f64)>> {
    let mut pairs: std::collections::BTreeMap<(usize, usize), f64> = Default::default();
    for l in loads {
        let Ok(i) = svcs.binary_search(&l.service) else {
            continue;
        };
        for (to, n) in &l.rays_to {
            if let Ok(j) = svcs.binary_search(to)
                && i != j
            {
                *pairs.entry((i.min(j), i.max(j))).or_default() += *n as f64;
            }
        }
    }
    let mut adj = vec![Vec::new(); svcs.len()];
    for ((i, j), n) in pairs {
        adj[i].push((j, n));
        adj[j].push((i, n));
    }
    adj
}

/// Move or swap services hosted once between workers while that lowers the rays that
/// cross between workers (`adj`) and keeps every worker's work within `limit` and its
/// data within `fit`.
fn bring_together(
    ws: &mut [Vec<Service>],
    svcs: &[Service],
    w: &[f64],
    adj: &[Vec<(usize, f64)>],
    limit: f64,
    fit: Option<&Fit<'_>>,
) {
    let n = ws.len();
    let idx = |s: &Service| svcs.binary_search(s).ok();
    let hosts_of = |ws: &[Vec<Service>]| -> Vec<Vec<usize>> {
        let mut h = vec![Vec::new(); svcs.len()];
        for (k, ss) in ws.iter().enumerate() {
            for i in ss.iter().filter_map(idx) {
                h[i].push(k);
            }
        }
        h
    };
    let mut hosts = hosts_of(ws);
    let share = |i: usize, hosts: &[Vec<usize>]| w[i] / hosts[i].len().max(1) as f64;
    let mut totals: Vec<f64> = (0..n)
        .map(|k| ws[k].iter().filter_map(idx).map(|i| share(i, &hosts)).sum())
        .collect();
    // Rays of `i` that stay on worker `k` (its neighbours hosted there).
    let near = |i: usize, k: usize, hosts: &[Vec<usize>]| -> f64 {
        adj[i]
            .iter()
            .filter(|(j, _)| hosts[*j].contains(&k))
            .map(|(_, x)| x)
            .sum()
    };
    let between = |i: usize, j: usize| -> f64 {
        adj[i]
            .iter()
            .find(|(x, _)| *x == j)
            .map_or(0.0, |(_, x)| *x)
    };
    let fits = |ss: &[Service]| fit.is_none_or(|f| (f.bytes)(ss) <= f.budget);
    let single: Vec<usize> = (0..svcs.len())
        .filter(|&i| hosts[i].len() == 1 && !adj[i].is_empty())
        .collect();
    for _ in 0..4 * svcs.len().max(8) {
        // (gain, i, from, to, swapped with)
        let mut best: Option<(f64, usize, usize, usize, Option<usize>)> = None;
        let mut consider = |c: (f64, usize, usize, usize, Option<usize>)| {
            if c.0 > 1e-9 && best.is_none_or(|b| c.0 > b.0) {
                best = Some(c);
            }
        };
        for &i in &single {
            let a = hosts[i][0];
            for k in (0..n).filter(|&k| k != a) {
                let g = near(i, k, &hosts) - near(i, a, &hosts);
                if totals[k] + w[i] <= limit {
                    consider((g, i, a, k, None));
                }
                if single.len() > 256 {
                    continue; // swaps only where their square stays small
                }
                for &j in single.iter().filter(|&&j| hosts[j][0] == k) {
                    let gs = g + near(j, a, &hosts) - near(j, k, &hosts) - 2.0 * between(i, j);
                    if totals[k] + w[i] - w[j] <= limit && totals[a] - w[i] + w[j] <= limit {
                        consider((gs, i, a, k, Some(j)));
                    }
                }
            }
        }
        let Some((_, i, a, k, j)) = best else {
            break;
        };
        let mut wa: Vec<Service> = ws[a].iter().copied().filter(|s| *s != svcs[i]).collect();
        let mut wk = ws[k].clone();
        wk.push(svcs[i]);
        if let Some(j) = j {
            wk.retain(|s| *s != svcs[j]);
            wa.push(svcs[j]);
        }
        if !fits(&wa) || !fits(&wk) {
            break;
        }
        wa.sort();
        wk.sort();
        ws[a] = wa;
        ws[k] = wk;
        hosts = hosts_of(ws);
        totals[a] -= w[i];
        totals[k] += w[i];
        if let Some(j) = j {
            totals[a] += w[j];
            totals[k] -= w[j];
        }
    }
}

/// One service per worker on `n ≥ svcs.len()` workers: each service one worker, the
/// others shared out in proportion to `w` (largest remainder).
fn one_per_worker_split(svcs: &[Service], w: &[f64], n: usize) -> Vec<Vec<Service>> {
    let counts = proportional(w, n - svcs.len());
    let mut workers = Vec::with_capacity(n);
    for (s, &c) in svcs.iter().zip(&counts) {
        workers.extend((0..=c).map(|_| vec![*s]));
    }
    workers
}

/// Packings of `svcs` with `svcs[e]` on every one of `n` workers and the others packed
/// around it as [`allocate_within`] packs (its candidates, the least busy busiest
/// worker winning); `None` if none fits.
fn everywhere_packing(
    svcs: &[Service],
    w: &[f64],
    n: usize,
    fit: Option<&Fit<'_>>,
    e: usize,
    adj: &[Vec<(usize, f64)>],
) -> Option<Vec<Vec<Service>>> {
    let root = svcs[e];
    let rest: Vec<Service> = svcs.iter().copied().filter(|&s| s != root).collect();
    let w_rest: Vec<f64> = (0..svcs.len()).filter(|&i| i != e).map(|i| w[i]).collect();
    let with_root = |ss: &[Service]| {
        let mut v = ss.to_vec();
        v.push(root);
        v
    };
    let bytes_with_root = |ss: &[Service]| fit.map_or(0, |f| (f.bytes)(&with_root(ss)));
    let fit_rest = fit.map(|f| Fit {
        bytes: &bytes_with_root,
        budget: f.budget,
    });
    let mut candidates: Vec<Vec<Vec<Service>>> = if rest.is_empty() {
        vec![vec![Vec::new(); n]]
    } else {
        packed(&rest, &w_rest, n, fit_rest.as_ref())
    };
    if !rest.is_empty() && n >= rest.len() {
        let workers = one_per_worker_split(&rest, &w_rest, n);
        if fit_rest
            .as_ref()
            .is_none_or(|f| workers.iter().all(|ws| (f.bytes)(ws) <= f.budget))
        {
            candidates.push(workers);
        }
    }
    candidates
        .into_iter()
        .map(|mut ws| {
            for k in &mut ws {
                k.push(root);
                k.sort();
            }
            ws
        })
        .map(|ws| (bottleneck(svcs, w, &ws), ws))
        .reduce(|best, c| if c.0 < best.0 * (1.0 - 1e-9) { c } else { best })
        .map(|(b, mut ws)| {
            bring_together(&mut ws, svcs, w, adj, b * (1.0 + TOGETHER_SLACK), fit);
            ws
        })
}

fn allocate_impl(
    loads: &[ServiceLoad],
    services: &[Service],
    n_workers: u32,
    m: &CostModel,
    fit: Option<&Fit<'_>>,
    sharing: Sharing,
    everywhere: Option<Service>,
) -> Result<Allocation, AllocError> {
    if n_workers == 0 {
        return Err(AllocError::NoWorkers);
    }
    let mut svcs = services.to_vec();
    svcs.sort();
    svcs.dedup();
    if svcs.is_empty() {
        return Err(AllocError::NoServices);
    }
    let mut w = vec![0.0f64; svcs.len()];
    for l in loads {
        if let Ok(i) = svcs.binary_search(&l.service) {
            w[i] += work(l, m);
        }
    }
    if let Some(i) = w.iter().position(|x| !x.is_finite()) {
        return Err(AllocError::NonFiniteWork(svcs[i]));
    }
    let work: Vec<(Service, f64)> = svcs.iter().copied().zip(w.iter().copied()).collect();
    if let Some(f) = fit {
        for &s in &svcs {
            let bytes = (f.bytes)(&[s]);
            if bytes > f.budget {
                return Err(AllocError::ServiceTooBig {
                    service: s,
                    bytes,
                    budget: f.budget,
                });
            }
        }
    }
    let n = n_workers as usize;
    let mut candidates: Vec<Vec<Vec<Service>>> = Vec::new();
    let spread = everywhere
        .and_then(|s| svcs.binary_search(&s).ok())
        .filter(|_| n >= 2 && svcs.len() >= 2)
        .and_then(|e| everywhere_packing(&svcs, &w, n, fit, e, &traffic(loads, &svcs)));
    let spread_found = spread.is_some();
    if let Some(ws) = spread {
        candidates.push(ws);
    } else if n >= svcs.len() {
        candidates.push(one_per_worker_split(&svcs, &w, n));
    }
    if !spread_found && (n < svcs.len() || sharing == Sharing::Balanced) {
        candidates.extend(packed(&svcs, &w, n, fit));
    }
    let workers = match candidates
        .into_iter()
        .map(|ws| (bottleneck(&svcs, &w, &ws), ws))
        .reduce(|best, c| if c.0 < best.0 * (1.0 - 1e-9) { c } else { best })
    {
        Some((_, ws)) => ws,
        // Only with a budget: no packing that balances work fits it.
        None => fit
            .and_then(|f| roomiest_first(&svcs, n, f))
            .ok_or_else(|| AllocError::DoesNotFit {
                bytes: fit.map_or(0, |f| (f.bytes)(&svcs)),
                workers: n_workers,
                budget: fit.map_or(0, |f| f.budget),
            })?,
    };
    let per_service = svcs
        .iter()
        .map(|s| {
            (
                *s,
                workers.iter().filter(|ws| ws.contains(s)).count() as u32,
            )
        })
        .collect();
    Ok(Allocation {
        workers,
        per_service,
        work,
    })
}

/// Which of the allocation's workers each live worker becomes, so that what is already
/// resident stays: worker `k` holds `held[k]` (its services of the previous phase) and
/// takes slot `result[k]` of `slots` (an allocation's workers, as many as `held`). Pairs
/// are matched greedily by the bytes they have in common (`bytes` of a service's data;
/// ties: lower worker, then lower slot); workers with nothing in common take the
/// remaining slots in order.
pub fn keep_resident(
    held: &[Vec<Service>],
    slots: &[Vec<Service>],
    bytes: &dyn Fn(Service) -> u64,
) -> Vec<usize> {
    let mut pairs: Vec<(u64, usize, usize)> = Vec::new();
    for (k, h) in held.iter().enumerate() {
        for (j, s) in slots.iter().enumerate() {
            let common: u64 = h.iter().filter(|x| s.contains(x)).map(|&x| bytes(x)).sum();
            if common > 0 {
                pairs.push((common, k, j));
            }
        }
    }
    pairs.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
    let mut slot_of: Vec<Option<usize>> = vec![None; held.len()];
    let mut taken = vec![false; slots.len()];
    for (_, k, j) in pairs {
        if slot_of[k].is_none() && !taken[j] {
            slot_of[k] = Some(j);
            taken[j] = true;
        }
    }
    let mut free = (0..slots.len()).filter(|&j| !taken[j]);
    slot_of
        .into_iter()
        .map(|s| s.or_else(|| free.next()).unwrap_or(usize::MAX))
        .collect()
}

/// The busiest worker's modelled load: each service's work `w` split evenly over the
/// workers hosting it.
fn bottleneck(svcs: &[Service], w: &[f64], workers: &[Vec<Service>]) -> f64 {
    let hosts: Vec<usize> = svcs
        .iter()
        .map(|s| workers.iter().filter(|ws| ws.contains(s)).count().max(1))
        .collect();
    workers
        .iter()
        .map(|ws| {
            ws.iter()
                .filter_map(|s| svcs.binary_search(s).ok())
                .map(|i| w[i] / hosts[i] as f64)
                .sum::<f64>()
        })
        .fold(0.0, f64::max)
}

/// Packings of the services onto `n` workers with room under `fit`: plain LPT, and LPT
/// over replicas sized to the fair share, refined by splitting the busiest worker's
/// heaviest piece (see [`allocate_within`]). Empty if none fits.
fn packed(svcs: &[Service], w: &[f64], n: usize, fit: Option<&Fit<'_>>) -> Vec<Vec<Vec<Service>>> {
    let ones = vec![1usize; svcs.len()];
    let total: f64 = w.iter().sum();
    if total <= 0.0 || n < 2 {
        return lpt(svcs, w, &ones, n, fit).into_iter().collect();
    }
    let share = total / n as f64;
    let fair: Vec<usize> = w
        .iter()
        .map(|&x| ((x / share) - 1e-9).ceil().clamp(1.0, n as f64) as usize)
        .collect();
    let rounds = (svcs.len() + n).min(256);
    if fair == ones {
        return refine(svcs, w, ones, n, fit, share, rounds); // its first is plain LPT
    }
    let refined = refine(svcs, w, fair, n, fit, share, rounds);
    if refined.is_empty() {
        // The fair replicas do not fit the budget: add replicas one at a time instead,
        // from plain LPT.
        return refine(svcs, w, ones, n, fit, share, 64);
    }
    lpt(svcs, w, &ones, n, fit)
        .into_iter()
        .chain(refined)
        .collect()
}

/// LPT packings from replica counts `r`, each round splitting the heaviest piece of the
/// busiest worker once more, until that worker is within 5 % of `share`, nothing can be
/// split, a packing does not fit, or `rounds` are done.
fn refine(
    svcs: &[Service],
    w: &[f64],
    mut r: Vec<usize>,
    n: usize,
    fit: Option<&Fit<'_>>,
    share: f64,
    rounds: usize,
) -> Vec<Vec<Vec<Service>>> {
    let mut out = Vec::new();
    for _ in 0..rounds {
        let Some(ws) = lpt(svcs, w, &r, n, fit) else {
            break; // more replicas do not fit the budget
        };
        let load = |k: usize| -> f64 {
            ws[k]
                .iter()
                .filter_map(|s| svcs.binary_search(s).ok())
                .map(|i| w[i] / r[i] as f64)
                .sum()
        };
        let busiest = (0..n).max_by(|&a, &b| load(a).total_cmp(&load(b)).then(b.cmp(&a)));
        let heaviest = busiest.filter(|&k| load(k) > share * 1.05).and_then(|k| {
            ws[k]
                .iter()
                .filter_map(|s| svcs.binary_search(s).ok())
                .filter(|&i| r[i] < n)
                .max_by(|&a, &b| {
                    (w[a] / r[a] as f64)
                        .total_cmp(&(w[b] / r[b] as f64))
                        .then(b.cmp(&a))
                })
        });
        out.push(ws);
        let Some(i) = heaviest else { break };
        r[i] += 1;
    }
    out
}

/// Splits `extra` workers over entries with weights `w` by the largest-remainder method.
fn proportional(w: &[f64], extra: usize) -> Vec<u32> {
    let total: f64 = w.iter().sum();
    let mut counts = vec![0u32; w.len()];
    if extra == 0 {
        return counts;
    }
    if total <= 0.0 {
        for k in 0..extra {
            counts[k % w.len()] += 1;
        }
        return counts;
    }
    // Quotas, with a small tolerance so exact shares (e.g. 10 × 6/10) floor correctly.
    let quota: Vec<f64> = w.iter().map(|&x| extra as f64 * x / total).collect();
    let mut given = 0usize;
    let mut frac = Vec::with_capacity(w.len());
    for (i, &q) in quota.iter().enumerate() {
        let f = (q + 1e-9).floor().max(0.0);
        counts[i] = f as u32;
        given += f as usize;
        frac.push(((q - f).max(0.0), i));
    }
    // Largest remainder first; ties by larger W, then smaller service (= smaller index).
    frac.sort_by(|a, b| {
        b.0.total_cmp(&a.0)
            .then(w[b.1].total_cmp(&w[a.1]))
            .then(a.1.cmp(&b.1))
    });
    if given <= extra {
        for &(_, i) in frac.iter().cycle().take(extra - given) {
            counts[i] += 1;
        }
    } else {
        // Only reachable through rounding: take back from the smallest remainders.
        let mut over = given - extra;
        for &(_, i) in frac.iter().rev() {
            if over == 0 {
                break;
            }
            if counts[i] > 0 {
                counts[i] -= 1;
                over -= 1;
            }
        }
    }
    counts
}

/// Packs `r[i]` replicas of each service `i` (each carrying `w[i] / r[i]`, each on a
/// different worker) onto `n` workers, longest processing time first, onto workers with
/// room under `fit`; `None` if some replica finds no worker with room.
fn lpt(
    svcs: &[Service],
    w: &[f64],
    r: &[usize],
    n: usize,
    fit: Option<&Fit<'_>>,
) -> Option<Vec<Vec<Service>>> {
    let mut order: Vec<(f64, usize)> = (0..svcs.len())
        .flat_map(|i| std::iter::repeat_n((w[i] / r[i].max(1) as f64, i), r[i].clamp(1, n)))
        .collect();
    order.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
    let mut workers: Vec<Vec<Service>> = vec![Vec::new(); n];
    let mut totals = vec![0.0f64; n];
    for (piece, i) in order {
        let room = |k: usize| {
            !workers[k].contains(&svcs[i])
                && fit.is_none_or(|f| {
                    let mut with = workers[k].clone();
                    with.push(svcs[i]);
                    (f.bytes)(&with) <= f.budget
                })
        };
        let best = (0..n).filter(|&k| room(k)).min_by(|&a, &b| {
            totals[a]
                .total_cmp(&totals[b])
                .then(workers[a].len().cmp(&workers[b].len()))
                .then(a.cmp(&b))
        })?;
        totals[best] += piece;
        workers[best].push(svcs[i]);
    }
    for ws in &mut workers {
        ws.sort();
    }
    Some(workers)
}

/// Packs services by memory alone: largest first, each onto the worker with the most
/// room left that holds it; `None` if one finds no room.
fn roomiest_first(svcs: &[Service], n: usize, f: &Fit<'_>) -> Option<Vec<Vec<Service>>> {
    let mut order: Vec<(u64, Service)> = svcs.iter().map(|&s| ((f.bytes)(&[s]), s)).collect();
    order.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(&b.1)));
    let mut workers: Vec<Vec<Service>> = vec![Vec::new(); n];
    for (_, s) in order {
        let best = (0..n)
            .filter_map(|k| {
                let mut with = workers[k].clone();
                with.push(s);
                let b = (f.bytes)(&with);
                (b <= f.budget).then_some((f.budget - b, k))
            })
            .max_by(|a, b| a.0.cmp(&b.0).then(b.1.cmp(&a.1)))?;
        workers[best.1].push(s);
    }
    for ws in &mut workers {
        ws.sort();
    }
    Some(workers)
}

fn ser_service<S: Serializer>(s: &Service, ser: S) -> Result<S::Ok, S::Error> {
    ser.collect_str(s)
}

fn ser_workers<S: Serializer>(ws: &[Vec<Service>], ser: S) -> Result<S::Ok, S::Error> {
    ser.collect_seq(
        ws.iter()
            .map(|w| w.iter().map(Service::to_string).collect::<Vec<_>>()),
    )
}

fn ser_pairs<S: Serializer, T: Serialize>(ps: &[(Service, T)], ser: S) -> Result<S::Ok, S::Error> {
    ser.collect_seq(ps.iter().map(|(s, v)| (s.to_string(), v)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use Service::{Accum, Shade, Trace};

    fn load(s: Service, compute: f64, bytes: u64) -> ServiceLoad {
        ServiceLoad {
            rays_to: Vec::new(),
            rays_by_origin: Vec::new(),
            ray_bytes_to: Vec::new(),
            other_bytes_out: 0,
            service: s,
            requests: 10,
            compute_seconds: compute,
            bytes,
        }
    }

    const SVCS: [Service; 3] = [Trace(0), Shade, Accum];
    const M: CostModel = CostModel {
        bandwidth_bytes_per_second: 1.25e9,
    };

    /// The proportional split, as for Kubernetes pods started for their service.
    fn one_per_worker(
        loads: &[ServiceLoad],
        svcs: &[Service],
        n: u32,
        m: &CostModel,
    ) -> Result<Allocation, AllocError> {
        allocate_within(loads, svcs, n, m, None, Sharing::OnePerWorker)
    }

    fn count(a: &Allocation, s: Service) -> u32 {
        a.per_service.iter().find(|p| p.0 == s).map_or(0, |p| p.1)
    }

    #[test]
    fn work_is_max_of_compute_and_comm() {
        let l = load(Shade, 2.0, 5_000_000_000);
        assert!((work(&l, &M) - 4.0).abs() < 1e-12); // 5e9 B / 1.25e9 B/s
        assert_eq!(work(&load(Shade, 7.0, 1000), &M), 7.0);
        let zero = ServiceLoad {
            rays_to: Vec::new(),
            requests: 0,
            ..load(Shade, 3.0, 1 << 40)
        };
        assert_eq!(work(&zero, &M), 0.0);
        assert_eq!(CostModel::default().bandwidth_bytes_per_second, 1.25e9);
    }

    #[test]
    fn proportional_split_6_3_1() {
        let loads = [
            load(Trace(0), 6.0, 0),
            load(Shade, 3.0, 0),
            load(Accum, 1.0, 0),
        ];
        let a = one_per_worker(&loads, &SVCS, 13, &M).unwrap();
        assert_eq!(a.per_service, vec![(Trace(0), 7), (Shade, 4), (Accum, 2)]);
        assert_eq!(a.workers.len(), 13);
        assert!(a.workers.iter().all(|w| w.len() == 1));
        assert_eq!(a.hosts(Accum), vec![11, 12]);
        assert_eq!(a.summary(), "trace[0]×7 shade×4 accum×2");
    }

    #[test]
    fn busier_gets_more_none_zero_totals_match() {
        let svcs = [Trace(0), Trace(1), Shade, Accum];
        let loads = [
            load(Trace(0), 50.0, 0),
            load(Trace(1), 20.0, 0),
            load(Shade, 5.0, 0),
        ];
        for n in 4..40 {
            let a = one_per_worker(&loads, &svcs, n, &M).unwrap();
            let total: u32 = a.per_service.iter().map(|p| p.1).sum();
            assert_eq!(total, n);
            assert_eq!(a.workers.len(), n as usize);
            assert!(a.per_service.iter().all(|p| p.1 >= 1));
            assert!(count(&a, Trace(0)) >= count(&a, Trace(1)));
            assert!(count(&a, Trace(1)) >= count(&a, Shade));
            assert_eq!(count(&a, Accum), 1); // zero work: only its dedicated worker
        }
        let a = one_per_worker(&loads, &svcs, 10, &M).unwrap();
        assert!(count(&a, Trace(0)) > count(&a, Trace(1)));
    }

    #[test]
    fn lpt_packing_covers_each_service_once_and_balances() {
        let svcs = [Trace(0), Trace(1), Trace(2), Shade, Accum];
        let loads = [
            load(Trace(0), 7.0, 0),
            load(Trace(1), 5.0, 0),
            load(Trace(2), 4.0, 0),
            load(Shade, 3.0, 0),
            load(Accum, 1.0, 0),
        ];
        let a = allocate(&loads, &svcs, 2, &M).unwrap();
        let mut all: Vec<Service> = a.workers.concat();
        all.sort();
        assert_eq!(all, svcs.to_vec());
        assert!(a.per_service.iter().all(|p| p.1 == 1));
        // LPT: 7→w0, 5→w1, 4→w1 (9), 3→w0 (10), 1→w1 (10).
        assert_eq!(a.workers[0], vec![Trace(0), Shade]);
        assert_eq!(a.workers[1], vec![Trace(1), Trace(2), Accum]);
        assert_eq!(a.hosts(Shade), vec![0]);
        assert!(
            a.summary()
                .ends_with("on 2 workers: trace[0]+shade | trace[1]+trace[2]+accum")
        );
    }

    #[test]
    fn the_root_goes_on_every_worker_and_the_rest_balances_around_it() {
        // The terrain's profile at 2 workers: the root is the hottest treelet.
        let svcs = [Trace(0), Trace(1), Trace(2), Trace(3), Accum];
        let loads = [
            load(Trace(0), 6.0, 0),
            load(Trace(1), 4.0, 0),
            load(Trace(2), 2.0, 0),
            load(Trace(3), 2.0, 0),
            load(Accum, 0.2, 0),
        ];
        let a = allocate_with_everywhere(&loads, &svcs, 2, &M, None, Trace(0)).unwrap();
        assert_eq!(a.hosts(Trace(0)), vec![0, 1], "{}", a.summary());
        for s in &svcs[1..] {
            assert_eq!(a.hosts(*s).len(), 1, "{s} in {}", a.summary());
        }
        // Each worker: half the root (3) and about half the rest (4 | 4.2).
        let loads_w = a.worker_loads();
        assert!(
            loads_w.iter().all(|&l| (6.9..=7.3).contains(&l)),
            "{loads_w:?}"
        );
        // One worker: everything; more workers than services: the root everywhere
        // still, the heavy rest replicated.
        let one = allocate_with_everywhere(&loads, &svcs, 1, &M, None, Trace(0)).unwrap();
        assert_eq!(one.workers, vec![svcs.to_vec()]);
        let many = allocate_with_everywhere(&loads, &svcs, 8, &M, None, Trace(0)).unwrap();
        assert_eq!(many.hosts(Trace(0)).len(), 8, "{}", many.summary());
        assert!(svcs.iter().all(|s| !many.hosts(*s).is_empty()));
    }

    #[test]
    fn treelets_that_trade_rays_are_brought_together_within_the_slack() {
        // The 0.5 GB terrain's profile at 2 workers: the root everywhere, three big
        // treelets and eight holding pieces of the terrain tiles, which send each other
        // most of their rays. The balanced packing puts one of the eight on the other
        // worker than the seven others.
        let mut svcs: Vec<Service> = (0..12).map(Trace).collect();
        svcs.push(Accum);
        let w = [
            136.5, 11.5, 50.4, 8.7, 10.1, 12.8, 13.2, 13.2, 15.4, 14.3, 15.0, 9.6, 10.0,
        ];
        let tiles: Vec<Service> = (4..12).map(Trace).collect();
        let mut loads: Vec<ServiceLoad> = svcs.iter().zip(w).map(|(s, x)| load(*s, x, 0)).collect();
        let plain = allocate_with_everywhere(&loads, &svcs, 2, &M, None, Trace(0)).unwrap();
        let split = |a: &Allocation| {
            let on: std::collections::BTreeSet<Vec<u32>> =
                tiles.iter().map(|t| a.hosts(*t)).collect();
            on.len() > 1
        };
        assert!(split(&plain), "the premise: {}", plain.summary());
        for l in &mut loads {
            if tiles.contains(&l.service) {
                l.rays_to = tiles
                    .iter()
                    .filter(|t| **t != l.service)
                    .map(|t| (*t, 1000))
                    .collect();
                l.rays_to.push((Trace(0), 500));
                l.rays_to.push((Trace(1), 10));
            }
        }
        let together = allocate_with_everywhere(&loads, &svcs, 2, &M, None, Trace(0)).unwrap();
        assert!(!split(&together), "{}", together.summary());
        assert_eq!(together.hosts(Trace(0)), vec![0, 1]);
        let max = |xs: Vec<f64>| xs.into_iter().fold(0.0, f64::max);
        let (bp, bt) = (max(plain.worker_loads()), max(together.worker_loads()));
        assert!(bt <= bp * (1.0 + TOGETHER_SLACK), "{bt} against {bp}");
        // Tiles carrying most of the work cannot all share a worker within the slack:
        // the balance holds.
        for l in &mut loads {
            if tiles.contains(&l.service) {
                l.compute_seconds = 60.0;
            }
        }
        let heavy = allocate_with_everywhere(&loads, &svcs, 2, &M, None, Trace(0)).unwrap();
        assert!(split(&heavy), "{}", heavy.summary());
        let mut quiet = loads.clone();
        for l in &mut quiet {
            l.rays_to.clear();
        }
        let balanced = allocate_with_everywhere(&quiet, &svcs, 2, &M, None, Trace(0)).unwrap();
        let (bb, bh) = (max(balanced.worker_loads()), max(heavy.worker_loads()));
        assert!(bh <= bb * (1.0 + TOGETHER_SLACK), "{bh} against {bb}");
    }

    #[test]
    fn without_room_for_the_root_everywhere_the_plain_packing_is_kept() {
        let svcs = [Trace(0), Trace(1), Trace(2), Accum];
        let loads = [
            load(Trace(0), 3.0, 0),
            load(Trace(1), 3.0, 0),
            load(Trace(2), 3.0, 0),
        ];
        // 100 bytes per treelet; a worker holds two treelets at most.
        let bytes = |ss: &[Service]| 100 * ss.iter().filter(|s| **s != Accum).count() as u64;
        let tight = Fit {
            bytes: &bytes,
            budget: 200,
        };
        let a = allocate_with_everywhere(&loads, &svcs, 2, &M, Some(&tight), Trace(0)).unwrap();
        let plain = allocate_within(&loads, &svcs, 2, &M, Some(&tight), Sharing::Balanced).unwrap();
        assert_eq!(a.workers, plain.workers);
        assert!(a.workers.iter().all(|w| bytes(w) <= 200));
        // With room for it, the root joins every worker within the budget.
        let roomy = Fit {
            bytes: &bytes,
            budget: 300,
        };
        let b = allocate_with_everywhere(&loads, &svcs, 2, &M, Some(&roomy), Trace(0)).unwrap();
        assert_eq!(b.hosts(Trace(0)), vec![0, 1], "{}", b.summary());
        assert!(b.workers.iter().all(|w| bytes(w) <= 300));
    }

    #[test]
    fn comm_bound_service_weighted_by_bytes() {
        // Shade: 0.1 s compute but 12.5e9 B = 10 s on the wire; Trace(0): 5 s compute.
        let loads = [load(Trace(0), 5.0, 0), load(Shade, 0.1, 12_500_000_000)];
        let a = one_per_worker(&loads, &[Trace(0), Shade], 5, &M).unwrap();
        assert!((a.work[1].1 - 10.0).abs() < 1e-9);
        assert_eq!(a.per_service, vec![(Trace(0), 2), (Shade, 3)]);
    }

    #[test]
    fn zero_work_and_errors() {
        let a = one_per_worker(&[], &SVCS, 8, &M).unwrap();
        assert_eq!(a.per_service, vec![(Trace(0), 3), (Shade, 3), (Accum, 2)]);
        let p = allocate(&[], &[Trace(0), Trace(1), Shade, Accum], 2, &M).unwrap();
        assert!(p.workers.iter().all(|w| w.len() == 2)); // zero-work services spread out
        assert_eq!(
            allocate(&[], &SVCS, 0, &M).unwrap_err(),
            AllocError::NoWorkers
        );
        assert_eq!(
            allocate(&[], &[], 3, &M).unwrap_err(),
            AllocError::NoServices
        );
        let inf = [load(Shade, f64::INFINITY, 0)];
        assert_eq!(
            allocate(&inf, &SVCS, 3, &M).unwrap_err(),
            AllocError::NonFiniteWork(Shade)
        );
    }

    #[test]
    fn deterministic_and_order_independent() {
        let loads = [
            load(Trace(0), 3.0, 0),
            load(Shade, 3.0, 0),
            load(Accum, 1.0, 0),
        ];
        let a = one_per_worker(&loads, &SVCS, 6, &M).unwrap();
        let mut rev = SVCS;
        rev.reverse();
        let b = one_per_worker(&loads, &rev, 6, &M).unwrap();
        assert_eq!(a.workers, b.workers);
        // 3 extra: quotas 9/7, 9/7, 3/7 → floors 1,1,0, remainders 2/7, 2/7, 3/7.
        assert_eq!(a.per_service, vec![(Trace(0), 2), (Shade, 2), (Accum, 2)]);
    }

    /// Sizes: trace[t] is (t + 1) × 100 bytes, Shade 10, Accum 10.
    fn sized(ss: &[Service]) -> u64 {
        ss.iter()
            .map(|s| match s {
                Trace(t) => (*t as u64 + 1) * 100,
                _ => 10,
            })
            .sum()
    }

    #[test]
    fn a_memory_budget_is_respected_or_the_allocation_says_why() {
        let svcs: Vec<Service> = (0..6).map(Trace).chain([Shade, Accum]).collect();
        // Work favours packing trace[5] with others; memory forbids it.
        let loads: Vec<ServiceLoad> = svcs.iter().map(|&s| load(s, 1.0, 0)).collect();
        let fit = Fit {
            bytes: &sized,
            budget: 700,
        };
        for n in [4u32, 5, 8, 12] {
            let a = allocate_within(&loads, &svcs, n, &M, Some(&fit), Sharing::Balanced).unwrap();
            assert_eq!(a.workers.len(), n as usize);
            for w in &a.workers {
                assert!(sized(w) <= 700, "{n} workers: {w:?} holds {}", sized(w));
            }
            for s in &svcs {
                assert!(a.workers.iter().any(|w| w.contains(s)), "{s} unhosted");
            }
        }
        // 2100 + 20 bytes cannot go onto 3 workers of 700 bytes each.
        let tight = Fit {
            bytes: &sized,
            budget: 700,
        };
        let e = allocate_within(&loads, &svcs, 3, &M, Some(&tight), Sharing::Balanced).unwrap_err();
        assert!(
            matches!(e, AllocError::DoesNotFit { workers: 3, .. }),
            "{e}"
        );
        // One treelet bigger than a worker.
        let small = Fit {
            bytes: &sized,
            budget: 500,
        };
        let e = allocate_within(&loads, &svcs, 8, &M, Some(&small), Sharing::Balanced).unwrap_err();
        assert_eq!(
            e,
            AllocError::ServiceTooBig {
                service: Trace(5),
                bytes: 600,
                budget: 500
            }
        );
        assert!(e.to_string().contains("trace[5] needs 600 bytes"), "{e}");
        // Three workers of 700 bytes hold these 2100 bytes only when packed exactly full:
        // 600+100, 500+200, 400+300.
        let svcs: Vec<Service> = (0..6).map(Trace).collect();
        let loads: Vec<ServiceLoad> = [6.0, 5.0, 4.0, 3.0, 2.0, 1.0]
            .iter()
            .zip(&svcs)
            .map(|(&c, &s)| load(s, c, 0))
            .collect();
        let exact = Fit {
            bytes: &sized,
            budget: 700,
        };
        let a = allocate_within(&loads, &svcs, 3, &M, Some(&exact), Sharing::Balanced).unwrap();
        for w in &a.workers {
            assert_eq!(sized(w), 700, "{:?}", a.workers);
        }
    }

    /// `n` trace services and Accum, trace[0] carrying `root` of the work, the rest equal.
    fn root_heavy(n: u32, root: f64) -> (Vec<Service>, Vec<ServiceLoad>) {
        let svcs: Vec<Service> = (0..n).map(Trace).chain([Accum]).collect();
        let rest = (1.0 - root) / n as f64;
        let loads = svcs
            .iter()
            .map(|&s| load(s, if s == Trace(0) { root } else { rest }, 0))
            .collect();
        (svcs, loads)
    }

    #[test]
    fn a_service_heavier_than_a_workers_share_is_replicated() {
        // The measured case: 2 workers, the root treelet 97 % of the work. Packing
        // services whole left one worker with 14.5 CPU-s and the other with 0.46.
        let (svcs, loads) = root_heavy(3, 0.97);
        let a = allocate(&loads, &svcs, 2, &M).unwrap();
        assert_eq!(a.hosts(Trace(0)), vec![0, 1], "{}", a.summary());
        assert!(
            a.imbalance() <= 1.05,
            "{} {:?}",
            a.summary(),
            a.worker_loads()
        );
        for s in &svcs {
            assert!(!a.hosts(*s).is_empty(), "{s} unhosted");
        }
        // 13 services on 4 workers, the root half of the work: on two or more workers,
        // no worker more than 10 % over the mean.
        let (svcs, loads) = root_heavy(12, 0.5);
        let a = allocate(&loads, &svcs, 4, &M).unwrap();
        assert!(a.hosts(Trace(0)).len() >= 2, "{}", a.summary());
        assert!(
            a.imbalance() <= 1.10,
            "{} {:?}",
            a.summary(),
            a.worker_loads()
        );
        assert_eq!(a.workers.len(), 4);
    }

    #[test]
    fn with_a_worker_per_service_balanced_may_mix_one_per_worker_does_not() {
        // 3 services on 3 workers, one 10× the others: one service per worker leaves the
        // heavy one alone on a worker (bottleneck 10 of 12); balanced splits it.
        let loads = [
            load(Trace(0), 10.0, 0),
            load(Shade, 1.0, 0),
            load(Accum, 1.0, 0),
        ];
        let one = allocate_within(&loads, &SVCS, 3, &M, None, Sharing::OnePerWorker).unwrap();
        assert!(one.workers.iter().all(|w| w.len() == 1));
        assert!(
            (one.imbalance() - 2.5).abs() < 1e-9,
            "{:?}",
            one.worker_loads()
        );
        let bal = allocate(&loads, &SVCS, 3, &M).unwrap();
        assert_eq!(bal.hosts(Trace(0)), vec![0, 1, 2], "{}", bal.summary());
        assert!(bal.imbalance() < 1.1, "{:?}", bal.worker_loads());
        // Equal work: one service per worker is as good and holds less; it is kept.
        let even = [
            load(Trace(0), 1.0, 0),
            load(Shade, 1.0, 0),
            load(Accum, 1.0, 0),
        ];
        let a = allocate(&even, &SVCS, 3, &M).unwrap();
        assert!(a.workers.iter().all(|w| w.len() == 1), "{}", a.summary());
    }

    #[test]
    fn replicas_respect_the_memory_budget() {
        // trace[t] holds (t + 1) × 100 bytes, 2100 in all, on 3 workers of 900: trace[0]
        // carries nearly all the work and its fair share is a replica on every worker,
        // but that does not fit; two replicas do, and that is what it gets.
        let svcs: Vec<Service> = (0..6).map(Trace).collect();
        let loads: Vec<ServiceLoad> = svcs
            .iter()
            .map(|&s| load(s, if s == Trace(0) { 10.0 } else { 0.1 }, 0))
            .collect();
        let fit = Fit {
            bytes: &sized,
            budget: 900,
        };
        let a = allocate_within(&loads, &svcs, 3, &M, Some(&fit), Sharing::Balanced).unwrap();
        for w in &a.workers {
            assert!(sized(w) <= 900, "{w:?} holds {}", sized(w));
        }
        for s in &svcs {
            assert!(!a.hosts(*s).is_empty(), "{s} unhosted");
        }
        assert_eq!(a.hosts(Trace(0)).len(), 2, "{}", a.summary());
    }

    #[test]
    fn packing_never_balances_worse_than_whole_services() {
        // Pseudo-random loads (a fixed LCG): the chosen allocation's busiest worker is
        // never busier than plain LPT's, and every service is hosted.
        let mut x = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (x >> 33) as f64 / (1u64 << 31) as f64
        };
        for case in 0..200 {
            let k = 2 + (next() * 14.0) as u32;
            let svcs: Vec<Service> = (0..k).map(Trace).chain([Shade, Accum]).collect();
            let loads: Vec<ServiceLoad> = svcs
                .iter()
                .map(|&s| load(s, next().powi(4) * 10.0, 0))
                .collect();
            let n = 1 + (next() * 20.0) as u32;
            let a = allocate(&loads, &svcs, n, &M).unwrap();
            let w: Vec<f64> = a.work.iter().map(|p| p.1).collect();
            let ones = vec![1; svcs.len()];
            let plain = lpt(&svcs, &w, &ones, n as usize, None).unwrap();
            let chosen = a.worker_loads().into_iter().fold(0.0, f64::max);
            assert!(
                chosen <= bottleneck(&svcs, &w, &plain) * (1.0 + 1e-9),
                "case {case}: {} against {plain:?}",
                a.summary()
            );
            for s in &svcs {
                assert!(!a.hosts(*s).is_empty(), "case {case}: {s} unhosted");
            }
        }
    }

    #[test]
    fn workers_keep_the_slots_whose_data_they_hold() {
        let bytes = |s: Service| match s {
            Trace(t) => 100 * (t as u64 + 1),
            _ => 1,
        };
        // Profiling left w0 with trace[2], w1 with trace[0]+trace[1], w2 with accum.
        let held = vec![vec![Trace(2)], vec![Trace(0), Trace(1)], vec![Accum]];
        let slots = vec![
            vec![Trace(0), Accum],
            vec![Trace(0), Trace(1)],
            vec![Trace(2), Shade],
        ];
        assert_eq!(keep_resident(&held, &slots, &bytes), vec![2, 1, 0]);
        // Nothing in common: slots in order.
        let none = vec![vec![Shade], vec![Shade], vec![Shade]];
        let slots = vec![vec![Trace(0)], vec![Trace(1)], vec![Accum]];
        assert_eq!(keep_resident(&none, &slots, &bytes), vec![0, 1, 2]);
    }
}
