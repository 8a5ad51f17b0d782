//! Paging treelets: a worker whose memory budget cannot hold all its treelets keeps the
//! root treelet (and any with images copied into it) loaded and loads the others when a
//! ray needs them, dropping the one rays visited longest ago to make room.
//!
//! Loads are what paging costs, so rays wait for a treelet rather than a treelet for
//! rays. A ray of a bag in hand that needs the bag's own treelet, not loaded, is parked;
//! when the bag (embedded) or the batch of bags (a worker process) is done, each treelet
//! rays wait for is loaded once, the most awaited first, and its rays traced
//! ([`Worker::serve_parked`]), before the bags are acknowledged. A ray that moves on to
//! another treelet not loaded leaves in a bag for it, as if it were hosted elsewhere;
//! the worker reports its cold treelets with each acknowledgement, and the scheduler
//! holds their bags back until the worker is out of other work, then hands it one cold
//! treelet's queue at a time ([`crate::distributed::scheduler`]). The image is the one a
//! worker holding everything makes: the same rays are traced through the same treelets,
//! only later.

use super::{DistError, Worker};
use crate::distributed::Fetch;
use crate::distributed::records::RayMsg;
use crate::distributed::treelet::LocalTreelet;
use crate::imageio::Image;
use crate::prepared::load::TreeletView;
use crate::prepared::spec::{Manifest, Resolver};
use std::collections::{BTreeMap, BTreeSet};
use std::sync::Arc;
use std::time::Instant;

/// The alpha textures a treelet's geometry is masked by.
pub(super) fn alphas_of(v: &TreeletView) -> BTreeSet<u32> {
    let mut alphas = BTreeSet::new();
    for (pi, r) in v.parts().iter().enumerate() {
        let a = v
            .frags(r)
            .iter()
            .map(|f| f.alpha)
            .chain(v.patches(r).iter().map(|p| p.alpha))
            .chain(v.quadrics(pi).iter().map(|q| q.alpha));
        alphas.extend(a.filter(|&a| a != u32::MAX));
    }
    alphas
}

/// Rays parked for one treelet, boxed as they travel through the worker (tracing takes
/// them boxed; unboxing would allocate each again).
#[allow(clippy::vec_box)]
type Parked = Vec<Box<RayMsg>>;

/// What a paging worker needs to load its paged treelets later, and which are loaded.
pub(super) struct Pager {
    manifest: Arc<Manifest>,
    blas_sizes: Vec<(u32, u32)>,
    /// Every image the worker holds (the ones alpha masks may read among them).
    images: Vec<Arc<Image>>,
    /// The paged treelets this worker hosts, ascending.
    paged: Vec<u32>,
    /// Scene bytes the paged treelets may take (one blob while loading included).
    room: u64,
    /// The worker's whole memory budget (for the error when a treelet cannot fit).
    budget: u64,
    /// Bytes of the paged treelets loaded now.
    used: u64,
    /// Per treelet: when rays last visited it (a count of visits to any treelet).
    last_use: Vec<u64>,
    /// Ray visits so far, to any treelet (the clock of `last_use`).
    clock: u64,
    /// Paged treelets loaded now.
    loaded: BTreeSet<u32>,
    /// Rays waiting for a paged treelet that is not loaded, by treelet.
    parked: BTreeMap<u32, Parked>,
}

impl Pager {
    /// A pager for the `paged` treelets of `m`, with `room` bytes for them and the
    /// worker's `images`.
    pub(super) fn new(
        m: &Manifest,
        mut paged: Vec<u32>,
        images: Vec<Arc<Image>>,
        room: u64,
        budget: u64,
    ) -> Pager {
        paged.sort_unstable();
        paged.dedup();
        Pager {
            blas_sizes: m.blases.iter().map(|b| (b.nodes, b.blocks)).collect(),
            manifest: Arc::new(m.clone()),
            images,
            paged,
            room,
            budget,
            used: 0,
            last_use: vec![0; m.treelets.len()],
            clock: 0,
            loaded: BTreeSet::new(),
            parked: BTreeMap::new(),
        }
    }

    /// The paged treelets hosted, ascending.
    pub(super) fn paged(&self) -> &[u32] {
        &self.paged
    }

    /// Whether `t` is one of the paged treelets.
    #[inline]
    pub(super) fn is_paged(&self, t: u32) -> bool {
        self.paged.binary_search(&t).is_ok()
    }

    /// Count treelet `t` (`bytes` loaded, handed over by an earlier phase) as loaded if
    /// it fits the room left; false if it does not.
    pub(super) fn admit(&mut self, t: u32, bytes: u64) -> bool {
        if self.used + bytes > self.room {
            return false;
        }
        self.used += bytes;
        self.loaded.insert(t);
        true
    }

    /// A ray visits treelet `t`.
    #[inline]
    pub(super) fn touch(&mut self, t: u32) {
        self.clock += 1;
        if let Some(u) = self.last_use.get_mut(t as usize) {
            *u = self.clock;
        }
    }

    /// Park `ray` until paged treelet `t` is loaded.
    pub(super) fn park(&mut self, t: u32, ray: Box<RayMsg>) {
        self.parked.entry(t).or_default().push(ray);
    }

    /// The treelet most parked rays wait for (ties: the smaller id), with its rays.
    fn next_parked(&mut self) -> Option<(u32, Parked)> {
        let t = self
            .parked
            .iter()
            .max_by_key(|(t, rays)| (rays.len(), std::cmp::Reverse(**t)))
            .map(|(t, _)| *t)?;
        self.parked.remove(&t).map(|rays| (t, rays))
    }

    /// The loaded paged treelet rays visited longest ago (ties: the smaller id), other
    /// than `t`.
    fn victim(&self, t: u32) -> Option<u32> {
        self.loaded
            .iter()
            .copied()
            .filter(|&v| v != t)
            .min_by_key(|&v| (self.last_use.get(v as usize).copied().unwrap_or(0), v))
    }

    /// Forget the parked rays (their bags failed and will be handled again, or the job
    /// failed).
    pub(super) fn discard_parked(&mut self) {
        self.parked.clear();
    }
}

impl Worker {
    /// The treelets this worker pages and does not hold loaded now (none if it does not
    /// page): the scheduler holds their bags back until the worker is out of other work.
    pub fn cold_treelets(&self) -> Vec<u32> {
        self.pager.as_ref().map_or_else(Vec::new, |p| {
            p.paged
                .iter()
                .copied()
                .filter(|t| !p.loaded.contains(t))
                .collect()
        })
    }

    /// Whether this worker pages its treelets.
    pub fn pages(&self) -> bool {
        self.pager.is_some()
    }

    /// Whether this worker pages treelet `t` and it is not loaded now.
    #[inline]
    pub(super) fn paged_out(&self, t: u32) -> bool {
        self.pager
            .as_ref()
            .is_some_and(|p| p.is_paged(t) && !p.loaded.contains(&t))
    }

    /// Trace the parked rays, loading each treelet they wait for (rays moving on to
    /// another paged treelet park again), until none waits.
    pub(super) fn serve_parked_rays(
        &mut self,
        fetch: &Fetch<'_>,
        out: &mut dyn FnMut(super::SealedBag),
    ) -> Result<(), DistError> {
        while let Some((t, rays)) = self.pager.as_mut().and_then(Pager::next_parked) {
            self.page_in(t, fetch)?;
            for ray in rays {
                self.trace(ray, out)?;
                while let Some(r) = self.stack.pop() {
                    self.handle(r, out)?;
                }
            }
        }
        Ok(())
    }

    /// Load paged treelet `t`, first dropping the paged treelets rays visited longest ago
    /// until it and its blob fit the room.
    fn page_in(&mut self, t: u32, fetch: &Fetch<'_>) -> Result<(), DistError> {
        let started = Instant::now();
        let Some(p) = self.pager.as_mut() else {
            return Err(DistError::Worker(format!("treelet {t} is not paged here")));
        };
        let spec = p
            .manifest
            .treelets
            .get(t as usize)
            .ok_or_else(|| DistError::Manifest(format!("no treelet {t}")))?;
        let (blob, blob_bytes) = (spec.blob.clone(), spec.bytes);
        let need = crate::distributed::memory::resident_bytes(spec) + blob_bytes;
        let mut dropped = false;
        while p.used + need > p.room {
            let Some(v) = p.victim(t) else { break };
            p.loaded.remove(&v);
            if let Some(lt) = self.treelets.take(v) {
                p.used = p.used.saturating_sub(lt.bytes);
                self.resident_bytes = self.resident_bytes.saturating_sub(lt.bytes);
                self.plain.remove(&v);
                self.stats.treelets_paged_out += 1;
                dropped = true;
            }
        }
        if p.used + need > p.room {
            return Err(DistError::OverBudget {
                worker: self.id,
                services: format!("trace[{t}] (paged)"),
                need: self.resident_bytes + need,
                budget: p.budget,
            });
        }
        if dropped {
            crate::heap::return_freed();
        }
        let bytes = fetch(&blob).map_err(|source| DistError::Fetch {
            name: blob.clone(),
            source,
        })?;
        let v = TreeletView::open(
            bytes,
            &blob,
            &p.blas_sizes,
            p.manifest.materials.len() as u32,
        )?;
        if v.id() != t {
            return Err(DistError::Manifest(format!(
                "{blob} is treelet {}, expected {t}",
                v.id()
            )));
        }
        let plain = alphas_of(&v).is_empty();
        let lt = LocalTreelet::load(&v, &p.manifest, &mut Resolver::new(&p.manifest, &p.images))?;
        drop(v);
        p.used += lt.bytes;
        p.loaded.insert(t);
        p.touch(t);
        self.resident_bytes += lt.bytes;
        self.peak_resident_bytes = self.peak_resident_bytes.max(self.resident_bytes);
        if plain {
            self.plain.insert(t, blob);
        }
        self.treelets.put(Arc::new(lt));
        self.stats.treelets_paged_in += 1;
        self.stats.page_in_bytes += blob_bytes;
        self.stats.page_in_seconds += started.elapsed().as_secs_f64();
        Ok(())
    }
}
