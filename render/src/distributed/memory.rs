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
/// table's `(prim, mesh, triangle)` entry is 12 bytes where the blob stores the prim's 4.
pub const RESIDENT_BYTES_PER_TRIANGLE: u64 = 8;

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
    let mut bytes = 0u64;
    let mut images: BTreeSet<u32> = BTreeSet::new();
    let mut shades = false;
    for s in services {
        match *s {
            Service::Trace(t) => {
                bytes += m.treelets.get(t as usize).map_or(0, resident_bytes);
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
    bytes
        + images
            .iter()
            .filter_map(|&i| m.images.get(i as usize))
            .filter(|im| im.copied_into.is_empty())
            .map(|im| u64::from(im.width) * u64::from(im.height) * u64::from(im.channels) * 4)
            .sum::<u64>()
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

/// Refuse to load `services` on worker `id` if their data (at its loading peak) does not
/// fit `budget` (the whole worker's memory); returns the bytes they need.
pub fn check_budget(
    m: &Manifest,
    id: u32,
    services: &[Service],
    budget: Option<u64>,
) -> Result<u64, DistError> {
    let need = load_peak_bytes(m, services);
    match budget {
        Some(b) if need > data_budget(b) => Err(DistError::OverBudget {
            worker: id,
            services: names(services),
            need,
            budget: b,
        }),
        _ => Ok(need),
    }
}

/// Load a worker with `load` only if `services` fit `budget` by the manifest, and check
/// what it really holds once loaded (the manifest's sizes are the blobs', the loaded
/// structures could differ): either way an over-budget worker is an error, never a
/// worker that quietly exceeds its memory.
pub fn load_within(
    m: &Manifest,
    id: u32,
    services: &[Service],
    budget: Option<u64>,
    load: impl FnOnce() -> Result<super::worker::Worker, DistError>,
) -> Result<super::worker::Worker, DistError> {
    check_budget(m, id, services, budget)?;
    let w = load()?;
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
