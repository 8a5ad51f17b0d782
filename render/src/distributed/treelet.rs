//! What a worker knows of the scene's geometry: the [`SceneIndex`] every worker has (the
//! instances, the top level and which treelet owns each BVH node, all from the manifest)
//! and the [`LocalTreelet`]s it holds resident, with the treelet-local traversal that
//! advances a ray as far as the treelet allows.

use super::DistError;
use super::records::{Entry, HitRef, RayMsg, UNKNOWN_TREELET};
use crate::accel::{HeldPart, Ray as TriRay, TriBvh};
use crate::geometry::Bounds;
use crate::prepared::load::TreeletView;
use crate::prepared::spec::{Manifest, Resolver};
use crate::world::analytic::AnalyticSet;
use crate::world::{
    Blas, BlasBvh, Bound, Instance, MeshPrim, PrimAttrs, PrimHit, PrimMap, ShapePrim,
};
use glam::Vec3;

/// A node index meaning "no triangle node: the BLAS's analytic shapes only".
pub const NO_NODE: u32 = u32::MAX;

/// The scene's top level and node ownership: small, the same on every worker.
pub struct SceneIndex {
    /// Instances, indexed exactly as the single-process [`crate::world::World`] does.
    pub instances: Vec<Instance>,
    tlas: AnalyticSet,
    /// Per BLAS, sorted `(first node, end, treelet)` runs.
    owners: Vec<Vec<(u32, u32, u32)>>,
    /// Per BLAS, the treelet holding its root node and its analytic shapes.
    blas_root: Vec<u32>,
    /// Per BLAS, whether it has triangles.
    has_tris: Vec<bool>,
    /// The treelet holding the top level.
    pub root_treelet: u32,
    /// World bounds.
    pub bounds: Bounds,
    /// Number of treelets.
    pub treelets: u32,
}

impl SceneIndex {
    /// Build from a manifest (checked: every node of every BLAS has exactly one owner).
    pub fn new(m: &Manifest) -> Result<SceneIndex, DistError> {
        let nb = m.blases.len();
        let mut owners: Vec<Vec<(u32, u32, u32)>> = vec![Vec::new(); nb];
        for (i, t) in m.treelets.iter().enumerate() {
            if t.id as usize != i {
                return Err(DistError::Manifest(format!("treelet {i} has id {}", t.id)));
            }
            for p in &t.parts {
                let b = p.blas as usize;
                if b >= nb {
                    return Err(DistError::Manifest(format!(
                        "treelet {} holds BLAS {} of {nb}",
                        t.id, p.blas
                    )));
                }
                if p.nodes > 0 {
                    owners[b].push((p.node_begin, p.node_begin + p.nodes, t.id));
                }
            }
        }
        for (b, runs) in owners.iter_mut().enumerate() {
            runs.sort_unstable();
            let mut next = 0u32;
            for &(lo, hi, t) in runs.iter() {
                if lo != next {
                    return Err(DistError::Manifest(format!(
                        "BLAS {b}: nodes {next}..{lo} have no treelet (treelet {t} starts at {lo})"
                    )));
                }
                next = hi;
            }
            // A treelet's pieces of one BLAS are numbered one after the other: one run
            // per treelet, not per piece (the terrain's 26,000 runs per BLAS made every
            // lookup a binary search through cache misses; now a dozen).
            runs.dedup_by(|later, run| {
                let merge = later.2 == run.2 && later.0 == run.1;
                if merge {
                    run.1 = later.1;
                }
                merge
            });
            if next != m.blases[b].nodes {
                return Err(DistError::Manifest(format!(
                    "BLAS {b}: treelets hold {next} of {} nodes",
                    m.blases[b].nodes
                )));
            }
        }
        let spec_bounds = |b: usize| Bounds {
            min: m.blases[b].bounds[0],
            max: m.blases[b].bounds[1],
        };
        let mut instances = Vec::new();
        for i in &m.instances {
            let b = i.blas as usize;
            if b >= nb {
                return Err(DistError::Manifest(format!("instance of BLAS {b} of {nb}")));
            }
            // As World::from_blases: instances of empty BLASes are dropped.
            if spec_bounds(b).is_empty() {
                continue;
            }
            instances.push(Instance::new(i.blas, i.world_from_object, &spec_bounds(b)));
        }
        let mut bounds = Bounds::EMPTY;
        for i in &instances {
            bounds = bounds.union(i.bounds());
        }
        let tlas = AnalyticSet::new(instances.iter().map(|i| *i.bounds()).collect());
        Ok(SceneIndex {
            instances,
            tlas,
            owners,
            blas_root: m.blases.iter().map(|b| b.root_treelet).collect(),
            has_tris: m.blases.iter().map(|b| b.nodes > 0).collect(),
            root_treelet: m.root_treelet,
            bounds,
            treelets: m.treelets.len() as u32,
        })
    }

    /// The treelet that must process `e`.
    pub fn owner(&self, e: &Entry) -> Option<u32> {
        let b = self.instances.get(e.inst as usize)?.blas as usize;
        if e.node == NO_NODE || e.node == 0 {
            return self.blas_root.get(b).copied();
        }
        let runs = self.owners.get(b)?;
        let i = runs.partition_point(|r| r.0 <= e.node).checked_sub(1)?;
        let (lo, hi, t) = runs[i];
        (e.node >= lo && e.node < hi).then_some(t)
    }

    /// Fill in the owning treelet of entries received over the wire; an entry of a
    /// node no treelet owns is a corrupt record.
    pub fn assign_owners(&self, entries: &mut [Entry]) -> Result<(), DistError> {
        for e in entries {
            e.treelet = self.owner(e).ok_or_else(|| {
                DistError::Record(format!(
                    "traversal entry of node {} of instance {} has no treelet",
                    e.node, e.inst
                ))
            })?;
        }
        Ok(())
    }

    /// The treelet of the nearest of `entries` (where a ray goes next).
    pub fn owner_of_nearest(entries: &[Entry]) -> Option<u32> {
        let mut best: Option<&Entry> = None;
        for e in entries {
            if best.is_none_or(|b| e.t < b.t) {
                best = Some(e);
            }
        }
        best.map(|e| e.treelet)
    }

    /// Walk the top level along a ray: `f` gets each instance whose box the ray enters,
    /// as an entry at its BLAS's root (at distance 0: see
    /// [`SceneIndex::entry_distance`]), nearest first as the top level finds them, and
    /// returns the distance beyond which the walk may stop (the best hit so far), if
    /// any. A single instance is entered directly, as the single-process world does.
    pub fn walk_top(
        &self,
        o: Vec3,
        d: Vec3,
        tmax: f32,
        any: bool,
        f: &mut dyn FnMut(Entry) -> Option<f32>,
    ) {
        let root = |inst: usize| {
            if self.has_tris[self.instances[inst].blas as usize] {
                0
            } else {
                NO_NODE
            }
        };
        if self.instances.len() == 1 {
            f(Entry {
                inst: 0,
                node: root(0),
                t: 0.0,
                treelet: self.blas_root[self.instances[0].blas as usize],
            });
            return;
        }
        self.tlas.visit(o, d, tmax, any, &mut |i, _| {
            f(Entry {
                inst: i as u32,
                node: root(i),
                t: 0.0,
                treelet: self.blas_root[self.instances[i].blas as usize],
            })
        });
    }

    /// The distance at which the ray enters instance `inst`'s box (what orders an entry
    /// handed to another treelet; [`SceneIndex::walk_top`] leaves it 0, as an instance
    /// traversed at once does not need it). A box the top level accepted but the slab
    /// test rejects (rounding) is entered at 0, never dropped.
    pub fn entry_distance(&self, inst: u32, o: Vec3, d: Vec3, tmax: f32) -> f32 {
        self.instances
            .get(inst as usize)
            .and_then(|i| i.bounds().intersect(o, d.recip(), tmax))
            .map_or(0.0, |(t0, _)| t0)
    }
}

/// One BLAS's share of a treelet: its BVH nodes and blocks here, the triangles they refer
/// to (as mesh fragments, in a [`Blas`] with no BVH of its own) and, in the treelet of
/// the BLAS's root, its analytic shapes.
struct LocalBlas {
    parts: Vec<HeldPart>,
    shapes: Blas,
}

/// A treelet held resident by a worker.
pub struct LocalTreelet {
    /// Treelet id.
    pub id: u32,
    blases: Vec<Option<LocalBlas>>,
    /// Bytes of geometry held.
    pub bytes: u64,
}

/// The treelets a worker holds resident, indexed by treelet id, with where each one's
/// parts of each BLAS lie, so that a traversal crosses from one resident treelet's part
/// of a BLAS into another's without leaving the kernel ([`crate::accel::PartSet`]).
#[derive(Default)]
pub struct Resident {
    treelets: Vec<Option<std::sync::Arc<LocalTreelet>>>,
    /// Per BLAS, sorted `(first node, end, treelet, part index)` of the resident parts.
    runs: Vec<Vec<(u32, u32, u32, u32)>>,
    /// Per BLAS, whether a resident share of it has alpha-masked triangles.
    alpha: Vec<bool>,
}

impl Resident {
    /// Index `treelets` (slot `t` holds treelet `t` or nothing) of a scene of `blases`
    /// BLASes.
    pub fn new(treelets: Vec<Option<std::sync::Arc<LocalTreelet>>>, blases: usize) -> Resident {
        let mut r = Resident {
            treelets,
            runs: vec![Vec::new(); blases],
            alpha: vec![false; blases],
        };
        r.index();
        r
    }

    fn index(&mut self) {
        for runs in &mut self.runs {
            runs.clear();
        }
        self.alpha.fill(false);
        for tl in self.treelets.iter().flatten() {
            let tl: &LocalTreelet = tl;
            for (b, lb) in tl.blases.iter().enumerate() {
                let (Some(lb), Some(runs)) = (lb, self.runs.get_mut(b)) else {
                    continue;
                };
                self.alpha[b] |= lb.shapes.has_alpha();
                for (k, p) in lb.parts.iter().enumerate() {
                    let part = p.part();
                    runs.push((p.node_base(), part.end(), tl.id, k as u32));
                }
            }
        }
        for runs in &mut self.runs {
            runs.sort_unstable();
        }
    }

    /// Slots (the scene's treelet count).
    pub fn len(&self) -> usize {
        self.treelets.len()
    }

    /// Whether the scene has no treelets.
    pub fn is_empty(&self) -> bool {
        self.treelets.is_empty()
    }

    /// Treelet `t`, if resident.
    #[inline]
    pub fn get(&self, t: u32) -> Option<&LocalTreelet> {
        self.treelets.get(t as usize).and_then(|t| t.as_deref())
    }

    /// Hold treelet `lt` (in its slot, replacing any there).
    pub fn put(&mut self, lt: std::sync::Arc<LocalTreelet>) {
        if let Some(slot) = self.treelets.get_mut(lt.id as usize) {
            *slot = Some(lt);
            self.index();
        }
    }

    /// Give up treelet `t`.
    pub fn take(&mut self, t: u32) -> Option<std::sync::Arc<LocalTreelet>> {
        let lt = self.treelets.get_mut(t as usize).and_then(Option::take);
        if lt.is_some() {
            self.index();
        }
        lt
    }

    /// The resident treelets.
    pub fn iter(&self) -> impl Iterator<Item = &LocalTreelet> {
        self.treelets.iter().flatten().map(|t| &**t)
    }

    /// The resident parts of BLAS `blas`.
    fn blas(&self, blas: u32) -> BlasParts<'_> {
        BlasParts {
            runs: self.runs.get(blas as usize).map_or(&[], |r| &r[..]),
            res: self,
            blas: blas as usize,
            alpha: self.alpha.get(blas as usize).copied().unwrap_or(false),
        }
    }
}

/// One BLAS's resident parts, across treelets.
struct BlasParts<'a> {
    runs: &'a [(u32, u32, u32, u32)],
    res: &'a Resident,
    blas: usize,
    alpha: bool,
}

impl BlasParts<'_> {
    /// The run holding node `node`.
    #[inline]
    fn run(&self, node: u32) -> Option<(u32, u32, u32, u32)> {
        let i = self.runs.partition_point(|r| r.0 <= node).checked_sub(1)?;
        let r = self.runs[i];
        (node < r.1).then_some(r)
    }

    /// The resident treelet whose part starts at node `first`.
    fn treelet_of_part(&self, first: u32) -> Option<&LocalTreelet> {
        self.run(first).and_then(|r| self.res.get(r.2))
    }

    /// The resident share of this BLAS that holds triangle `prim`, with the triangle.
    fn prim_holder(&self, prim: u32) -> Option<&Blas> {
        self.runs.iter().find_map(|r| {
            let lb = self.res.get(r.2)?.blases.get(self.blas)?.as_ref()?;
            lb.shapes.prim_map().locate(prim).map(|_| &lb.shapes)
        })
    }
}

impl crate::accel::PartSet for BlasParts<'_> {
    #[inline]
    fn part(&self, node: u32) -> Option<crate::accel::BvhPart<'_>> {
        let (_, _, t, k) = self.run(node)?;
        let lb = self.res.get(t)?.blases.get(self.blas)?.as_ref()?;
        lb.parts.get(k as usize).map(|p| p.part())
    }
}

/// Reusable buffers of [`advance`] (no allocation per ray).
#[derive(Default)]
pub struct Scratch {
    local: Vec<Entry>,
    found: Vec<Entry>,
    remote: Vec<(u32, f32)>,
    /// Subtree entries handed back by traversals so far (see [`Scratch::deferred`]).
    deferred: u64,
}

impl Scratch {
    /// Subtree entries the traversals handed back to their rays so far: children in
    /// treelets not resident with the one traversed (none when a worker holds every
    /// treelet of a BLAS: it is traversed as one).
    pub fn deferred(&self) -> u64 {
        self.deferred
    }
}

/// Where a ray goes after a treelet has advanced it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Next {
    /// Continue in this treelet.
    Treelet(u32),
    /// Traversal is finished (shadow rays: unoccluded; path rays: hit or miss known).
    Done,
    /// A shadow ray found an occluder.
    Occluded,
}

/// Advance `ray` through every entry held by the worker's resident treelets
/// (`treelets[t]`), nearest first across all of them, adding the children that lie in
/// other treelets to its entries, and say where it goes next.
///
/// Across all resident treelets, not one at a time: a BLAS cut over several treelets
/// held by one worker is then traversed in the order the single process traverses it,
/// and a near subtree in the next treelet is not left waiting while a far one here is
/// searched; within a BLAS, the kernel crosses from one resident treelet's part into
/// the next itself ([`crate::accel::PartSet`]).
pub fn advance(
    treelets: &Resident,
    idx: &SceneIndex,
    ray: &mut RayMsg,
    scratch: &mut Scratch,
) -> Result<Next, DistError> {
    // The entries held here are taken out once; children found here that live elsewhere
    // go back to the ray, those that live here join the local list.
    scratch.local.clear();
    let local = &mut scratch.local;
    ray.entries.retain(|e| {
        if treelets.get(e.treelet).is_some() {
            local.push(*e);
            false
        } else {
            true
        }
    });
    // Farthest first, so that the nearest is popped from the end; children found on the
    // way are inserted in order (a ray entering many instances used to pay a scan of
    // all of them per entry).
    local.sort_unstable_by(|a, b| b.t.total_cmp(&a.t));
    if drain(treelets, idx, ray, scratch)? {
        return Ok(Next::Occluded);
    }
    Ok(next(ray))
}

/// Start `ray` where it was made: walk the top level (every worker has it) nearest
/// first, traversing at once each instance whose BLAS root is resident and handing the
/// others to the ray as entries, and say where it goes next.
///
/// At once, not collected first: the best hit found so far prunes the rest of the top
/// level, as in the single process. (Collecting every instance along the ray first was
/// 10 % of a worker's CPU on the 2M-triangle terrain with its 2,200 rocks, most of them
/// behind the first hit.)
pub fn begin(
    treelets: &Resident,
    idx: &SceneIndex,
    ray: &mut RayMsg,
    scratch: &mut Scratch,
) -> Result<Next, DistError> {
    let (o, d, tmax) = (ray.o, ray.d, ray.tmax);
    let mut result: Result<bool, DistError> = Ok(false);
    idx.walk_top(o, d, tmax, ray.shadow, &mut |mut e| {
        if treelets.get(e.treelet).is_none() {
            e.t = idx.entry_distance(e.inst, o, d, tmax);
            ray.entries.push(e);
            return None;
        }
        scratch.local.clear();
        scratch.local.push(e);
        match drain(treelets, idx, ray, scratch) {
            // The best hit prunes the rest of the walk (ties resolve by instance).
            Ok(false) if ray.shadow => None,
            Ok(false) => ray.hit.map(|h| h.t.next_up()),
            // Occluded or failed: stop the walk.
            r => {
                result = r;
                Some(0.0)
            }
        }
    });
    if result? {
        return Ok(Next::Occluded);
    }
    Ok(next(ray))
}

/// Traverse the local entries in `scratch.local` (farthest first) and the resident
/// children they lead to, nearest first; true if a shadow ray is occluded.
fn drain(
    treelets: &Resident,
    idx: &SceneIndex,
    ray: &mut RayMsg,
    scratch: &mut Scratch,
) -> Result<bool, DistError> {
    let Scratch {
        local,
        found,
        remote,
        deferred,
    } = scratch;
    while let Some(e) = local.pop() {
        // Entries beyond the best hit cannot hold a closer one.
        if !ray.shadow
            && let Some(h) = &ray.hit
            && e.t > h.t
        {
            continue;
        }
        let Some(tl) = treelets.get(e.treelet) else {
            continue; // taken only if resident
        };
        found.clear();
        if tl.visit(treelets, idx, ray, e, remote, found)? {
            return Ok(true);
        }
        *deferred += found.len() as u64;
        for mut f in found.drain(..) {
            // A search of a dozen ownership runs per BLAS (merged per treelet).
            f.treelet = idx
                .owner(&f)
                .ok_or_else(|| DistError::Record("a traversal entry has no treelet".into()))?;
            if treelets.get(f.treelet).is_some() {
                let at = local.partition_point(|x| x.t > f.t);
                local.insert(at, f);
            } else {
                ray.entries.push(f);
            }
        }
    }
    Ok(false)
}

/// Where a ray goes once nothing resident is left to traverse: entries beyond its hit
/// dropped, the treelet of the nearest remaining one, or done.
fn next(ray: &mut RayMsg) -> Next {
    if !ray.shadow
        && let Some(h) = &ray.hit
    {
        let t = h.t;
        ray.entries.retain(|e| e.t <= t);
    }
    match SceneIndex::owner_of_nearest(&ray.entries) {
        None => Next::Done,
        Some(t) => Next::Treelet(t),
    }
}

fn opt(v: u32) -> Option<u32> {
    (v != u32::MAX).then_some(v)
}

impl LocalTreelet {
    /// Take the geometry of an opened treelet out of its blob.
    pub fn load(
        view: &TreeletView,
        m: &Manifest,
        res: &mut Resolver,
    ) -> Result<LocalTreelet, DistError> {
        let nb = m.blases.len();
        struct Acc<'v> {
            runs: Vec<(
                u32,
                u32,
                &'v [crate::accel::BvhNode],
                &'v [crate::accel::TriBlock],
            )>,
            meshes: Vec<MeshPrim>,
            table: Vec<(u32, u32, u32)>,
            quadrics: Vec<ShapePrim<crate::geometry::quadric::Quadric>>,
            patches: Vec<ShapePrim<crate::geometry::bilinear::BilinearPatch>>,
        }
        let mut acc: Vec<Option<Acc>> = (0..nb).map(|_| None).collect();
        let mut attrs = |material: u32, light: u32, alpha: u32| -> Result<PrimAttrs, DistError> {
            Ok(PrimAttrs {
                material,
                light: opt(light),
                alpha: opt(alpha)
                    .map(|a| res.float(a))
                    .transpose()
                    .map_err(|e| DistError::Manifest(e.0))?,
            })
        };
        let mut bytes = 0u64;
        // Triangles per BLAS, so each table is allocated once at its size.
        let mut tris = vec![0usize; nb];
        for r in view.parts() {
            if let Some(t) = tris.get_mut(r.blas as usize) {
                *t += view
                    .frags(r)
                    .iter()
                    .map(|f| f.n_tris as usize)
                    .sum::<usize>();
            }
        }
        for (pi, r) in view.parts().iter().enumerate() {
            let a = acc[r.blas as usize].get_or_insert_with(|| Acc {
                runs: Vec::new(),
                meshes: Vec::new(),
                table: Vec::with_capacity(tris[r.blas as usize]),
                quadrics: Vec::new(),
                patches: Vec::new(),
            });
            if r.node_count > 0 {
                a.runs
                    .push((r.node_begin, r.block_begin, view.nodes(r), view.blocks(r)));
            }
            for f in view.frags(r) {
                let mesh_id = a.meshes.len() as u32;
                for (k, &p) in view.frag_prims(f).iter().enumerate() {
                    a.table.push((p, mesh_id, k as u32));
                }
                let (mesh, source_tris) = view.frag_mesh(f);
                // The mesh and its source triangle ids (the prim map is counted once
                // built, below).
                bytes += (mesh.memory_bytes() + source_tris.len() * 4) as u64;
                a.meshes.push(MeshPrim {
                    mesh,
                    attrs: attrs(f.material, f.light, f.alpha)?,
                    source_tris: Some(source_tris.into()),
                });
            }
            for q in view.quadrics(pi) {
                a.quadrics.push(ShapePrim {
                    shape: q.shape.clone(),
                    attrs: attrs(q.material, q.light, q.alpha)?,
                });
            }
            for pr in view.patches(r) {
                a.patches.push(ShapePrim {
                    shape: TreeletView::patch_shape(pr),
                    attrs: attrs(pr.material, pr.light, pr.alpha)?,
                });
            }
        }
        let mut blases = Vec::with_capacity(nb);
        for (b, a) in acc.into_iter().enumerate() {
            let Some(mut a) = a else {
                blases.push(None);
                continue;
            };
            let spec = &m.blases[b];
            // The pieces of one BVH in a treelet are numbered contiguously: merge them
            // into as few parts as possible (one, normally).
            a.runs.sort_unstable_by_key(|r| r.0);
            let mut parts = Vec::new();
            let mut i = 0;
            while i < a.runs.len() {
                let (n0, b0, _, _) = a.runs[i];
                // The contiguous runs starting here, sized first so the merged arrays are
                // allocated once at their exact length (no growth slack held resident).
                let (mut j, mut nn, mut nb) = (i, 0usize, 0usize);
                while j < a.runs.len()
                    && a.runs[j].0 as usize == n0 as usize + nn
                    && a.runs[j].1 as usize == b0 as usize + nb
                {
                    nn += a.runs[j].2.len();
                    nb += a.runs[j].3.len();
                    j += 1;
                }
                let mut nv = Vec::with_capacity(nn);
                let mut bv = Vec::with_capacity(nb);
                for r in &a.runs[i..j] {
                    nv.extend_from_slice(r.2);
                    bv.extend_from_slice(r.3);
                }
                i = j;
                let part = HeldPart::new(nv, n0, bv, b0, spec.abs_max, spec.stack_need as usize)
                    .map_err(|e| DistError::Manifest(format!("{}: {e}", view.name())))?;
                bytes += part.memory_bytes() as u64;
                parts.push(part);
            }
            a.table.sort_unstable();
            let prim_map = PrimMap::from_table(a.table);
            bytes += prim_map.memory_bytes() as u64;
            blases.push(Some(LocalBlas {
                parts,
                shapes: Blas::from_parts(
                    spec.name.clone(),
                    BlasBvh::Built(TriBvh::build(&[])),
                    a.meshes,
                    prim_map,
                    a.quadrics,
                    a.patches,
                    Bounds {
                        min: spec.bounds[0],
                        max: spec.bounds[1],
                    },
                ),
            }));
        }
        Ok(LocalTreelet {
            id: view.id(),
            blases,
            bytes,
        })
    }

    /// Materials of the primitives held here, with their alpha textures.
    pub fn attrs(&self) -> impl Iterator<Item = &PrimAttrs> {
        self.blases.iter().flatten().flat_map(|b| {
            b.shapes
                .meshes
                .iter()
                .map(|m| &m.attrs)
                .chain(b.shapes.quadrics.iter().map(|q| &q.attrs))
                .chain(b.shapes.patches.iter().map(|q| &q.attrs))
        })
    }

    /// The surface of a hit found in this treelet: world-space geometry, attributes and
    /// the emitting light, exactly as [`crate::world::World::surface`] computes it.
    pub fn surface(
        &self,
        idx: &SceneIndex,
        h: &HitRef,
        o: Vec3,
        d: Vec3,
    ) -> Option<crate::world::SurfaceHit<'_>> {
        let inst = idx.instances.get(h.inst as usize)?;
        let lb = self.blases.get(inst.blas as usize)?.as_ref()?;
        let (g, attrs, light) = match h.prim {
            PrimHit::Tri { prim, b1, b2 } => {
                // A prim this BLAS does not hold is a corrupt record, not a surface.
                let (mesh, tri) = lb.shapes.prim_map().locate(prim)?;
                let (b1, b2) = if b1.is_nan() || b2.is_nan() {
                    let (oo, od) = inst.to_object(o, d);
                    let corners = lb.shapes.meshes.get(mesh as usize)?.mesh.corners(tri);
                    crate::accel::triangle_barycentrics(&corners, oo, od)
                } else {
                    (b1, b2)
                };
                lb.shapes.triangle_surface(mesh, tri, b1, b2)
            }
            other => lb.shapes.surface(&other),
        };
        Some(crate::world::SurfaceHit {
            geom: inst.to_world(g),
            attrs,
            light,
        })
    }

    /// Visit one entry, through every resident part of its BLAS; true if a shadow ray
    /// is occluded.
    fn visit(
        &self,
        res: &Resident,
        idx: &SceneIndex,
        ray: &mut RayMsg,
        e: Entry,
        remote: &mut Vec<(u32, f32)>,
        found: &mut Vec<Entry>,
    ) -> Result<bool, DistError> {
        use crate::accel::{
            set_closest, set_closest_filtered, set_occluded, set_occluded_filtered,
        };
        let inst = idx.instances.get(e.inst as usize).ok_or_else(|| {
            DistError::Record(format!("instance {} of {}", e.inst, idx.instances.len()))
        })?;
        let lb = self
            .blases
            .get(inst.blas as usize)
            .and_then(|b| b.as_ref())
            .ok_or_else(|| {
                DistError::Record(format!(
                    "treelet {} holds nothing of BLAS {}",
                    self.id, inst.blas
                ))
            })?;
        let (o, d) = inst.to_object(ray.o, ray.d);
        // The analytic shapes are this treelet's (the BLAS's root treelet); the
        // triangles are those of every resident part.
        let blas = &lb.shapes;
        let parts = res.blas(inst.blas);
        let alpha = parts.alpha;
        // An alpha test asks the share of the BLAS that holds the candidate.
        let mut keeps = |q: u32, u: f32, v: f32| {
            parts
                .prim_holder(q)
                .is_none_or(|b| b.tri_alpha_keeps(q, u, v, o, d))
        };
        remote.clear();
        let tris = e.node != NO_NODE;
        if tris && parts.run(e.node).is_none_or(|r| r.2 != self.id) {
            return Err(DistError::Record(format!(
                "node {} of BLAS {} is not in treelet {}",
                e.node, inst.blas, self.id
            )));
        }
        let analytic = e.node == NO_NODE || e.node == 0;
        if ray.shadow {
            let tr = TriRay {
                origin: o,
                dir: d,
                tmin: 0.0,
                tmax: ray.tmax,
            };
            if tris {
                let hit = if alpha {
                    set_occluded_filtered(&parts, &tr, e.node, remote, &mut keeps)
                } else {
                    set_occluded(&parts, &tr, e.node, remote)
                };
                if hit {
                    return Ok(true);
                }
            }
            if analytic && blas.occluded_analytic(o, d, ray.tmax) {
                return Ok(true);
            }
        } else {
            let bound = |ray: &RayMsg| {
                Bound::for_instance(
                    ray.hit.map(|h| (h.t, h.inst, h.prim.key())),
                    e.inst,
                    ray.tmax,
                )
            };
            if tris {
                let b = bound(ray);
                let tr = TriRay {
                    origin: o,
                    dir: d,
                    tmin: 0.0,
                    tmax: b.limit(),
                };
                let th = if alpha {
                    set_closest_filtered(
                        &parts,
                        &tr,
                        e.node,
                        Some(b.tri_best()),
                        remote,
                        &mut keeps,
                    )
                } else {
                    set_closest(&parts, &tr, e.node, Some(b.tri_best()), remote)
                };
                if let Some(sh) = th {
                    let holder = parts.treelet_of_part(sh.part).ok_or_else(|| {
                        DistError::Record("a hit in a part no treelet holds".into())
                    })?;
                    ray.hit = Some(HitRef {
                        t: sh.hit.t,
                        inst: e.inst,
                        prim: PrimHit::Tri {
                            prim: sh.hit.prim,
                            b1: sh.hit.u,
                            b2: sh.hit.v,
                        },
                        treelet: holder.id,
                    });
                }
            }
            if analytic && let Some((t, p)) = blas.intersect_analytic(o, d, bound(ray)) {
                ray.hit = Some(HitRef {
                    t,
                    inst: e.inst,
                    prim: p,
                    treelet: self.id,
                });
            }
        }
        for &(node, t) in remote.iter() {
            found.push(Entry {
                inst: e.inst,
                node,
                t,
                treelet: UNKNOWN_TREELET,
            });
        }
        Ok(false)
    }
}
