//! Worker memory budgets (`--worker-memory`): what a set of services costs in memory,
//! read from the manifest before anything is fetched, so the allocation can respect a
//! budget and a worker can refuse a set that does not fit.

use super::DistError;
use super::service::Service;
use super::shading::light_images;
use crate::prepared::spec::Manifest;
use std::collections::BTreeSet;

/// Memory a worker needs besides its scene data: code, runtime, the bags it holds and
/// builds (a 16 MiB batch in, partial bags out), allocator slack. A budget is for the
/// whole process, so the scene data must fit in the budget less this.
pub const RESERVE_BYTES: u64 = 128 << 20;

/// Bytes a loaded treelet holds beyond its blob for each of its triangles: its prim
/// map takes at most 13 bytes a prim (`PrimMap::from_table`: a `(prim, mesh, triangle)`
/// entry and its share of the bucket index, or a dense entry of 8 over a span of at
/// most 1.5 prims) where the blob stores the prim's 4.
pub const RESIDENT_BYTES_PER_TRIANGLE: u64 = 9;

/// What treelet `t` holds once a worker has loaded it (its blob's bytes and the tables
/// it builds), as the worker counts it after loading: the allocation packs by this, so
/// that a set it judged to fit is not refused once loaded.
pub fn resident_bytes(t: &crate::prepared::spec::TreeletSpec) -> u64 {
    t.bytes + RESIDENT_BYTES_PER_TRIANGLE * t.triangles
}

/// Bytes per film pixel on an Accum worker (the film's sums and the sample count).
const FILM_PIXEL_BYTES: u64 = crate::fits::ACCUM_PIXEL_BYTES;

/// Scene data (bytes) a worker hosting `services` keeps resident: its treelets, the
/// images its shading reads (every image for Shade; light images wherever shading
/// happens; images copied into its treelets are inside their bytes) and, for Accum, the
/// film.
pub fn services_bytes(m: &Manifest, services: &[Service]) -> u64 {
    data_bytes(m, services, false)
}

/// [`services_bytes`], with the treelets that would be paged ([`pageable`]) left out when
/// `paging` (and the images alpha masks may read counted in: a paging worker holds them
/// for the treelets it has not seen yet).
fn data_bytes(m: &Manifest, services: &[Service], paging: bool) -> u64 {
    let mut bytes = 0u64;
    let mut images: BTreeSet<u32> = BTreeSet::new();
    let mut shades = false;
    for s in services {
        match *s {
            Service::Trace(t) => {
                if !(paging && pageable(m, t)) {
                    bytes += m.treelets.get(t as usize).map_or(0, resident_bytes);
                }
                shades = true;
            }
            Service::Shade => {
                shades = true;
                images.extend(0..m.images.len() as u32);
            }
            Service::Accum => bytes += m.film.bounds.area() * FILM_PIXEL_BYTES,
        }
    }
    if shades {
        images.extend(light_images(m));
    }
    if paging && shades {
        images.extend(alpha_images(m));
    }
    bytes
        + images
            .iter()
            .filter_map(|&i| m.images.get(i as usize))
            .filter(|im| im.copied_into.is_empty())
            .map(|im| u64::from(im.width) * u64::from(im.height) * u64::from(im.channels) * 4)
            .sum::<u64>()
}

/// Whether a worker short of memory may page treelet `t` (load it when a ray needs it,
/// drop it when another needs the room): every treelet but the root (where every ray
/// starts) and those with images copied into them (their loading gathers images).
pub fn pageable(m: &Manifest, t: u32) -> bool {
    t != m.root_treelet && !m.images.iter().any(|im| im.copied_into.contains(&t))
}

/// The images any float texture reads: what alpha masks can read, held by a paging
/// worker before it has opened the treelets that use them.
pub fn alpha_images(m: &Manifest) -> BTreeSet<u32> {
    let mut out = BTreeSet::new();
    for i in 0..m.float_textures.len() as u32 {
        crate::prepared::write::tex_images(
            &m.float_textures,
            &m.color_textures,
            true,
            i,
            &mut out,
            0,
        );
    }
    out
}

/// The least memory a worker hosting `services` needs for scene data when it pages
/// its pageable treelets: everything else it keeps ([`services_bytes`] without them),
/// the largest pinned treelet's blob while loading, and room for the largest pageable
/// treelet loaded and its blob (one page at a time).
pub fn paged_peak_bytes(m: &Manifest, services: &[Service]) -> u64 {
    let (mut pinned_blob, mut page) = (0u64, 0u64);
    for s in services {
        if let Service::Trace(t) = *s
            && let Some(spec) = m.treelets.get(t as usize)
        {
            if pageable(m, t) {
                page = page.max(resident_bytes(spec) + spec.bytes);
            } else {
                pinned_blob = pinned_blob.max(spec.bytes);
            }
        }
    }
    data_bytes(m, services, true) + pinned_blob.max(page)
}

/// The most memory a worker hosting `services` needs for scene data at any time: what
/// it keeps ([`services_bytes`]) plus, while loading, the blob of its largest treelet
/// (treelets load one at a time, each blob freed once its treelet is built).
pub fn load_peak_bytes(m: &Manifest, services: &[Service]) -> u64 {
    let largest = services
        .iter()
        .filter_map(|s| match *s {
            Service::Trace(t) => m.treelets.get(t as usize).map(|t| t.bytes),
            _ => None,
        })
        .max()
        .unwrap_or(0);
    services_bytes(m, services) + largest
}

fn names(services: &[Service]) -> String {
    let v: Vec<String> = services.iter().map(Service::to_string).collect();
    v.join("+")
}

/// The scene data a worker with a memory budget of `budget` bytes may hold.
pub fn data_budget(budget: u64) -> u64 {
    budget.saturating_sub(RESERVE_BYTES)
}

/// How a worker with a budget holds its treelets ([`plan_residency`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Residency {
    /// Every treelet loaded before the first bag (they fit, or there is no budget).
    AllLoaded,
    /// The root treelet (and any with copied images) loaded; the others paged, within
    /// `room` bytes of scene data in all.
    Paged {
        /// Scene data the worker may hold.
        room: u64,
        /// The worker's whole memory budget.
        budget: u64,
    },
}

/// Whether worker `id` holds `services` whole, pages its treelets, or cannot host them
/// at all within `budget` (the whole worker's memory): the error gives the least it
/// would need.
pub fn plan_residency(
    m: &Manifest,
    id: u32,
    services: &[Service],
    budget: Option<u64>,
) -> Result<Residency, DistError> {
    let Some(b) = budget else {
        return Ok(Residency::AllLoaded);
    };
    let room = data_budget(b);
    if load_peak_bytes(m, services) <= room {
        return Ok(Residency::AllLoaded);
    }
    let least = paged_peak_bytes(m, services);
    if least > room {
        return Err(DistError::OverBudget {
            worker: id,
            services: names(services),
            need: least,
            budget: b,
        });
    }
    Ok(Residency::Paged { room, budget: b })
}

/// Load a worker with `load` as its budget allows ([`plan_residency`]), and check what it
/// really holds once loaded (the manifest's sizes are the blobs', the loaded structures
/// could differ): either way an over-budget worker is an error, never a worker that
/// quietly exceeds its memory.
pub fn load_within(
    m: &Manifest,
    id: u32,
    services: &[Service],
    budget: Option<u64>,
    load: impl FnOnce(Residency) -> Result<super::worker::Worker, DistError>,
) -> Result<super::worker::Worker, DistError> {
    let residency = plan_residency(m, id, services, budget)?;
    if let Residency::Paged { room, .. } = residency {
        tracing::warn!(
            worker = id,
            need = load_peak_bytes(m, services),
            room,
            "the treelets do not fit the worker's memory: they are paged in as rays need them"
        );
    }
    let w = load(residency)?;
    if let Some(b) = budget
        && w.resident_bytes > data_budget(b)
    {
        return Err(DistError::OverBudget {
            worker: id,
            services: names(services),
            need: w.resident_bytes,
            budget: b,
        });
    }
    Ok(w)
}

/// The memory an allocation packs by under a worker budget: what a set of services
/// needs loaded whole ([`load_peak_bytes`]), or, when `paging`, the least it needs with
/// its treelets paged ([`paged_peak_bytes`]).
pub fn fit_bytes(m: &Manifest, services: &[Service], paging: bool) -> u64 {
    if paging {
        paged_peak_bytes(m, services)
    } else {
        load_peak_bytes(m, services)
    }
}

/// Whether workers with a budget of `budget` bytes must page the scene's treelets:
/// false when `services` fit whole on `n` workers, true when they fit only with their
/// treelets paged ([`paged_peak_bytes`]), the allocation's error (with the whole-load
/// figures) when not even that fits.
pub fn needs_paging(
    m: &Manifest,
    services: &[Service],
    n: u32,
    cost: &super::allocate::CostModel,
    budget: u64,
    sharing: super::allocate::Sharing,
) -> Result<bool, super::allocate::AllocError> {
    use super::allocate::{Fit, allocate_within};
    let fits = |paging: bool| {
        let bytes = |ss: &[Service]| fit_bytes(m, ss, paging);
        let fit = Fit {
            bytes: &bytes,
            budget: data_budget(budget),
        };
        allocate_within(&[], services, n, cost, Some(&fit), sharing).map(|_| ())
    };
    match fits(false) {
        Ok(()) => Ok(false),
        Err(whole) => match fits(true) {
            Ok(()) => Ok(true),
            Err(_) => Err(whole),
        },
    }
}
