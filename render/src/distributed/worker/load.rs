//! Loading a worker: the treelets of its trace services, the images its materials and
//! the lights read, shading data and the film.

use super::paging::{Pager, alphas_of};
use super::{BagOutcome, Worker, WorkerStats};
use crate::distributed::bag::Codec;
use crate::distributed::memory::{Residency, alpha_images, pageable};
use crate::distributed::service::Service;
use crate::distributed::shading::{ShadingData, light_images};
use crate::distributed::treelet::{LocalTreelet, Resident, SceneIndex, Scratch};
use crate::distributed::{DistError, Fetch};
use crate::film::PixelBuffer;
use crate::imageio::Image;
use crate::prepared::blob::{Blob, BlobKind};
use crate::prepared::load::{TreeletView, assemble_images};
use crate::prepared::sections::{ImageRec, SEC_IMAGES, SEC_PIXELS};
use crate::prepared::spec::{Manifest, Resolver};
use crate::prepared::write::{TexTables, tex_images};
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::sync::{Arc, Mutex};

/// Treelets left resident by an earlier phase of the same scene (profiling), for the
/// workers of the next phase that host them to take as they are instead of fetching and
/// loading them again: the profiling→render switch moves only what changes. Keyed by
/// blob name, so a treelet is only ever taken by a worker of the scene it was cut from.
/// Only self-contained treelets are kept (no alpha mask, no image copy: their loading
/// also gathers images).
///
/// A kept treelet is shared, not handed over: the workers of one process that host the
/// same treelet (the root treelet, on every embedded worker) hold one copy of its
/// read-only geometry between them, where each used to load its own at the switch
/// (0.04–1.4 s per worker on the 0.5 GB terrain).
#[derive(Default)]
pub struct Kept(Mutex<HashMap<String, Arc<LocalTreelet>>>);

impl Kept {
    /// Keep `t`, loaded from blob `name` (a treelet already kept under that name stays).
    pub fn put(&self, name: String, t: Arc<LocalTreelet>) {
        if let Ok(mut m) = self.0.lock() {
            m.entry(name).or_insert(t);
        }
    }

    /// A treelet loaded from blob `name`, if one is kept (shared with whoever else
    /// takes it).
    pub fn take(&self, name: &str) -> Option<Arc<LocalTreelet>> {
        self.0.lock().ok()?.get(name).cloned()
    }

    /// Drop every kept treelet whose blob is not in `wanted` (before loading a phase that
    /// does not need them, so they do not count against its memory).
    pub fn retain(&self, wanted: &BTreeSet<&str>) {
        if let Ok(mut m) = self.0.lock() {
            m.retain(|name, _| wanted.contains(name.as_str()));
        }
    }

    /// Bytes of geometry kept.
    pub fn bytes(&self) -> u64 {
        self.0
            .lock()
            .map(|m| m.values().map(|t| t.bytes).sum())
            .unwrap_or(0)
    }
}

impl Worker {
    /// Load what `services` need: their treelets (taken from `kept` where an earlier
    /// phase left them, else fetched), the images their materials read (and the
    /// lights'), the film for Accum. With [`Residency::Paged`] the pageable treelets are
    /// not fetched: each is loaded when a ray first needs it (those `kept` hands over are
    /// taken while they fit).
    #[allow(clippy::too_many_arguments)]
    pub fn load(
        id: u32,
        services: &[Service],
        m: &Manifest,
        idx: Arc<SceneIndex>,
        (fetch, kept): (&Fetch<'_>, &Kept),
        residency: Residency,
        bag_bytes: usize,
        codec: Codec,
    ) -> Result<Worker, DistError> {
        let services: BTreeSet<Service> = services.iter().copied().collect();
        let blas_sizes: Vec<(u32, u32)> = m.blases.iter().map(|b| (b.nodes, b.blocks)).collect();
        let n_mat = m.materials.len() as u32;
        let tables = TexTables {
            float_textures: &m.float_textures,
            color_textures: &m.color_textures,
        };
        // Treelets are loaded one at a time and their blobs dropped at once, so a worker
        // never holds more than one blob besides its resident data (what lets a memory
        // budget hold). Only a treelet with alpha-masked geometry waits for the images.
        let mut wanted: BTreeSet<u32> = BTreeSet::new();
        let mut loaded: Vec<Arc<LocalTreelet>> = Vec::new();
        let mut deferred: Vec<TreeletView> = Vec::new();
        let mut copied: Vec<(String, Vec<ImageRec>, Vec<f32>)> = Vec::new();
        let mut plain: BTreeMap<u32, String> = BTreeMap::new();
        let mut kept_treelets = 0;
        let paging = matches!(residency, Residency::Paged { .. });
        let mut paged: Vec<u32> = Vec::new();
        for s in &services {
            if let Service::Trace(t) = *s {
                let spec = m
                    .treelets
                    .get(t as usize)
                    .ok_or_else(|| DistError::Manifest(format!("no treelet {t}")))?;
                if paging && pageable(m, t) {
                    paged.push(t);
                    continue;
                }
                if let Some(lt) = kept.take(&spec.blob).filter(|lt| lt.id == t) {
                    plain.insert(t, spec.blob.clone());
                    kept_treelets += 1;
                    loaded.push(lt);
                    continue;
                }
                let bytes = fetch(&spec.blob).map_err(|source| DistError::Fetch {
                    name: spec.blob.clone(),
                    source,
                })?;
                let v = TreeletView::open(bytes, &spec.blob, &blas_sizes, n_mat)?;
                if v.id() != t {
                    return Err(DistError::Manifest(format!(
                        "{} is treelet {}, expected {t}",
                        spec.blob,
                        v.id()
                    )));
                }
                // Alpha masks are evaluated during traversal: their images must be here.
                let alphas = alphas_of(&v);
                for &a in &alphas {
                    tex_images(
                        tables.float_textures,
                        tables.color_textures,
                        true,
                        a,
                        &mut wanted,
                        0,
                    );
                }
                let (recs, px) = v.images();
                if !recs.is_empty() {
                    copied.push((v.name().to_string(), recs.to_vec(), px.to_vec()));
                } else if alphas.is_empty() {
                    plain.insert(t, spec.blob.clone());
                }
                if alphas.is_empty() {
                    loaded.push(Arc::new(LocalTreelet::load(
                        &v,
                        m,
                        &mut Resolver::new(m, &[]),
                    )?));
                } else {
                    deferred.push(v);
                }
            }
        }
        let shades = services
            .iter()
            .any(|s| matches!(s, Service::Trace(_) | Service::Shade));
        // Images: light images everywhere shading happens, the treelets' copies, and all
        // texture partitions for Shade.
        let mut parts_needed: BTreeSet<u32> = BTreeSet::new();
        if shades {
            for i in light_images(m) {
                wanted.insert(i);
            }
        }
        if paging && shades {
            // The paged treelets' alpha masks are not known before they load.
            wanted.extend(alpha_images(m));
        }
        for (i, img) in m.images.iter().enumerate() {
            if services.contains(&Service::Shade)
                || img
                    .copied_into
                    .iter()
                    .any(|t| services.contains(&Service::Trace(*t)))
            {
                wanted.insert(i as u32);
            }
        }
        for &i in &wanted {
            let spec = m
                .images
                .get(i as usize)
                .ok_or_else(|| DistError::Manifest(format!("image {i} of {}", m.images.len())))?;
            for t in &spec.tiles {
                parts_needed.insert(t.partition);
            }
        }
        let mut part_bytes = Vec::new();
        for p in &parts_needed {
            let spec = m
                .texture_partitions
                .get(*p as usize)
                .ok_or_else(|| DistError::Manifest(format!("no texture partition {p}")))?;
            let b = fetch(&spec.blob).map_err(|source| DistError::Fetch {
                name: spec.blob.clone(),
                source,
            })?;
            part_bytes.push((spec.blob.clone(), b));
        }
        let blobs: Vec<Blob> = part_bytes
            .iter()
            .map(|(n, b)| Blob::parse(b.as_ref(), n, BlobKind::TexturePartition))
            .collect::<Result<_, _>>()?;
        let mut sources: Vec<(&str, &[ImageRec], &[f32])> = Vec::new();
        for (name, recs, px) in &copied {
            sources.push((name, recs, px));
        }
        for b in &blobs {
            sources.push((b.name(), b.section(SEC_IMAGES)?, b.section(SEC_PIXELS)?));
        }
        let images: Vec<Arc<Image>> = assemble_images(m, &sources, &|i| wanted.contains(&i))?
            .into_iter()
            .map(Arc::new)
            .collect();
        drop(blobs);
        drop(part_bytes);
        drop(copied);
        let mut resident_bytes: u64 = images.iter().map(|i| (i.pixels.len() * 4) as u64).sum();
        let shading = if shades {
            Some(ShadingData::new(m, &idx, &images, &|i| {
                wanted.contains(&i)
            })?)
        } else {
            None
        };
        {
            let mut res = Resolver::new(m, &images);
            for v in deferred {
                loaded.push(Arc::new(LocalTreelet::load(&v, m, &mut res)?));
            }
        }
        let mut treelets: Vec<Option<Arc<LocalTreelet>>> =
            (0..m.treelets.len()).map(|_| None).collect();
        for t in loaded {
            resident_bytes += t.bytes;
            let id = t.id as usize;
            treelets[id] = Some(t);
        }
        let pager = match residency {
            Residency::Paged { room, budget } => {
                let room = room.saturating_sub(resident_bytes);
                let mut p = Pager::new(m, paged, images.clone(), room, budget);
                // Treelets an earlier phase left resident start the cache while they fit.
                for &t in p.paged().to_vec().iter() {
                    let Some(spec) = m.treelets.get(t as usize) else {
                        continue;
                    };
                    if let Some(lt) = kept.take(&spec.blob).filter(|lt| lt.id == t)
                        && p.admit(t, lt.bytes)
                    {
                        plain.insert(t, spec.blob.clone());
                        kept_treelets += 1;
                        resident_bytes += lt.bytes;
                        treelets[t as usize] = Some(lt);
                    }
                }
                Some(p)
            }
            Residency::AllLoaded => None,
        };
        let film = services
            .contains(&Service::Accum)
            .then(|| PixelBuffer::new(m.film.bounds.size()));
        let n = m.treelets.len();
        let mut hosted = vec![false; n + 2];
        for s in &services {
            if let Some(i) = Self::slot_in(n, *s) {
                hosted[i] = true;
            }
        }
        Ok(Worker {
            id,
            hosted,
            services,
            idx,
            treelets: Resident::new(treelets, m.blases.len()),
            plain,
            kept_treelets,
            shading,
            sample_counts: if film.is_some() {
                vec![0; m.film.bounds.area() as usize]
            } else {
                Vec::new()
            },
            film,
            film_bounds: m.film.bounds,
            width: m.film.resolution.x,
            builders: (0..n + 2).map(|_| None).collect(),
            misrouted: 0,
            sender: super::CAMERA_SENDER,
            bag_bytes: bag_bytes.max(64),
            codec,
            next_bag: 0,
            durable_accum: false,
            stack: Vec::new(),
            scratch: Scratch::default(),
            spares: Default::default(),
            outcome: BagOutcome::default(),
            resident_bytes,
            peak_resident_bytes: resident_bytes,
            pager,
            in_hand_dests: BTreeSet::new(),
            stats: WorkerStats::default(),
        })
    }
}

/// CPU seconds of the calling thread (profiling measures compute, not waiting).
pub fn thread_cpu_seconds() -> f64 {
    #[cfg(unix)]
    {
        let mut ts = libc::timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        // SAFETY: clock_gettime writes the timespec we pass; the clock id is valid.
        let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
        if rc != 0 {
            return 0.0;
        }
        ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
    }
    #[cfg(not(unix))]
    {
        0.0
    }
}
