//! `prepare`: cut a loaded scene's BVHs into treelets, pack geometry, materials and
//! images into blobs, and describe it all in a manifest.

use super::blob::{BlobKind, BlobWriter, content_name};
use super::cut::{GroupTree, cut, grow, pack};
use super::sections::*;
use super::spec::*;
use super::spill::{Tables, TablesWriter};
use super::view::{BlasFigures, BlasView, WorldSource};
use crate::accel::{BvhNode, EMPTY_PRIM, TriBlock};
use crate::imageio::Image;
use crate::scene::Scene;
use crate::world::PrimAttrs;
use glam::Vec3;
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::sync::Arc;

/// Where `prepare` puts each finished blob: `(name, bytes)`, or a message.
pub type BlobSink<'a> = dyn FnMut(&str, &[u8]) -> Result<(), super::BlobIoError> + 'a;

/// How to prepare.
#[derive(Clone, Debug)]
pub struct PrepareOptions {
    /// Byte budget of one treelet (and texture partition).
    pub treelet_bytes: u64,
}

/// The smallest treelet budget accepted.
pub const MIN_TREELET_BYTES: u64 = 256 * 1024;

/// Bytes kept free in every treelet for headers, tables and alignment.
const OVERHEAD: u64 = 32 * 1024;

/// Why a scene could not be prepared.
#[derive(Debug, thiserror::Error)]
pub enum PrepareError {
    /// The budget cannot hold a treelet's smallest unit.
    #[error("treelet budget of {0} bytes is too small (at least {MIN_TREELET_BYTES})")]
    BudgetTooSmall(u64),
    /// A single image row or analytic shape table does not fit the budget.
    #[error("{0}")]
    TooBig(String),
    /// A scratch file of the cut's tables could not be written or mapped.
    #[error(transparent)]
    Scratch(#[from] super::spill::SpillError),
    /// The sink could not store a blob.
    #[error("storing '{name}': {source}")]
    Store {
        /// The blob.
        name: String,
        /// The store's error.
        #[source]
        source: super::BlobIoError,
    },
}

/// A piece of a treelet before renumbering: some groups of one BLAS.
#[derive(Clone, Debug)]
struct Piece {
    blas: u32,
    groups: Vec<u32>,
    /// Carries the BLAS's analytic shapes (the piece holding its root group).
    analytic: bool,
    bytes: u64,
}

fn analytic_bytes(blas: &BlasFigures) -> u64 {
    blas.quadrics as u64 * 2048 + blas.patches as u64 * std::mem::size_of::<PatchRec>() as u64
}

fn none_or(v: Option<u32>) -> u32 {
    v.unwrap_or(NONE)
}

/// A treelet's contents while it is being written.
#[derive(Default)]
struct TreeletData {
    parts: Vec<PartRec>,
    nodes: Vec<BvhNode>,
    blocks: Vec<TriBlock>,
    frags: Vec<FragRec>,
    f32s: Vec<f32>,
    u32s: Vec<u32>,
    i32s: Vec<i32>,
    quadrics: Vec<Vec<QuadricEntry>>,
    patches: Vec<PatchRec>,
    materials: BTreeSet<u32>,
    alpha: BTreeSet<u32>,
    spec_parts: Vec<PartSpec>,
    bounds: (Vec3, Vec3),
    triangles: u64,
}

/// A quadric with its attributes, as stored (JSON) in the treelet holding its BLAS's root.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct QuadricEntry {
    /// The shape.
    pub shape: crate::geometry::quadric::Quadric,
    /// Material.
    pub material: u32,
    /// Light or [`NONE`].
    pub light: u32,
    /// Alpha texture or [`NONE`].
    pub alpha: u32,
}

/// One attempt's outcome: the manifest, or the size of a treelet over the budget.
enum Cut {
    /// The scene is cut, written and described.
    Done(Box<Manifest>),
    /// A treelet would be `largest` bytes, more than the budget: cut again, tighter
    /// (nothing was written).
    Oversize {
        /// The largest treelet's real size.
        largest: u64,
    },
}

/// Prepare `scene` (loaded from `source`), handing each blob to `sink(name, bytes)`;
/// returns the manifest (which the caller stores last, as `manifest.json`).
pub fn prepare(
    scene: &Scene,
    source: &str,
    opts: &PrepareOptions,
    sink: &mut BlobSink,
) -> Result<Manifest, PrepareError> {
    prepare_world(scene, &scene.world, source, opts, sink)
}

/// [`prepare`] with the geometry read from `world` (the scene's own world, or one spilled
/// to a file as it was built); `scene` gives the camera, film, materials and lights.
pub fn prepare_world(
    scene: &Scene,
    world: &dyn WorldSource,
    source: &str,
    opts: &PrepareOptions,
    sink: &mut BlobSink,
) -> Result<Manifest, PrepareError> {
    let budget = opts.treelet_bytes;
    if budget < MIN_TREELET_BYTES {
        return Err(PrepareError::BudgetTooSmall(budget));
    }
    let used = used_blases(world);
    let attempt = |cut_budget| Attempt {
        scene,
        world,
        used: &used,
        source,
        budget,
        cut_budget,
    };
    // Cut with the estimated sizes; if a treelet turns out larger than the budget, cut
    // again with a proportionally smaller target (rare: the estimate has a margin).
    let mut cut_budget = budget - OVERHEAD;
    for _ in 0..8 {
        match prepare_with(&attempt(cut_budget), sink, false)? {
            Cut::Done(m) => return Ok(*m),
            Cut::Oversize { largest } => {
                cut_budget = ((cut_budget as f64) * (budget - OVERHEAD) as f64 / largest as f64
                    * 0.97) as u64;
                if cut_budget < MIN_TREELET_BYTES / 2 {
                    break;
                }
            }
        }
    }
    match prepare_with(&attempt(cut_budget.max(MIN_TREELET_BYTES / 2)), sink, true)? {
        Cut::Done(m) => Ok(*m),
        Cut::Oversize { largest } => Err(PrepareError::TooBig(format!(
            "could not fit the treelets into {budget} bytes (largest {largest})"
        ))),
    }
}

/// One attempt, cutting to `cut_budget`, stage by stage: [`Cut::Oversize`] if the
/// largest treelet would exceed `budget` (then nothing is written), unless `last`, when
/// the treelets are written whatever their size.
fn prepare_with(attempt: &Attempt, sink: &mut BlobSink, last: bool) -> Result<Cut, PrepareError> {
    let Attempt { budget, used, .. } = *attempt;
    check_analytic_fit(attempt, used)?;
    let pieces = split_into_pieces(attempt, used);
    let layout = pack_treelets(attempt, pieces);
    let mut specs = material_tables(attempt.scene);
    let numbering = renumber(attempt, &layout)?;
    let fill = Fill {
        world: attempt.world,
        used,
        layout: &layout,
        numbering: &numbering,
    };
    let uses = survey_treelets(&fill, &mut specs.tables);
    let placement = place_images(attempt, &uses, &specs);
    let bands = band_images(attempt, &placement)?;
    // Check the sizes before anything is written: the estimates, then each blob's exact
    // bytes plus the images copied into it (the next cut is scaled by the estimate while
    // that is over, as it always was, so that scenes cut within the budget before the
    // exact check existed are cut the same).
    let estimated = placement.sizes.iter().copied().max().unwrap_or(0);
    let exact = uses
        .iter()
        .zip(&placement.sizes)
        .map(|(u, &with_images)| u.exact + (with_images - u.size))
        .max()
        .unwrap_or(0);
    let largest = if estimated > budget { estimated } else { exact };
    if largest > budget && !last {
        return Ok(Cut::Oversize { largest });
    }
    let treelet_specs = write_treelets(&fill, &placement, &mut specs.tables, sink)?;
    let (partition_specs, tiles) = write_partitions(&placement, &bands, sink)?;
    let written = Written {
        treelet_specs,
        partition_specs,
        tiles,
    };
    Ok(Cut::Done(Box::new(manifest(
        attempt, used, &layout, &numbering, specs, &placement, written,
    ))))
}

/// The inputs of one attempt.
#[derive(Clone, Copy)]
struct Attempt<'s> {
    scene: &'s Scene,
    /// Its geometry.
    world: &'s dyn WorldSource,
    /// The BLASes to store.
    used: &'s UsedBlases<'s>,
    /// The scene file, as the manifest names it.
    source: &'s str,
    /// The byte budget of a treelet (and texture partition).
    budget: u64,
    /// The (smaller) target that the cut aims for.
    cut_budget: u64,
}

/// The BLASes that instances use, renumbered densely, with their groups and estimated
/// sizes. The groups are borrowed from a spilled source: every use reads one BLAS's
/// tree, then releases it ([`UsedBlases::release`]).
struct UsedBlases<'w> {
    /// The scene's id of each stored BLAS.
    blas_ids: Vec<u32>,
    /// The stored id of each scene BLAS that instances use.
    new_id: HashMap<u32, u32>,
    /// The stored BLASes' figures.
    blases: Vec<BlasFigures>,
    /// Each one's groups of nodes, with their estimated bytes.
    trees: Vec<GroupTree<'w>>,
    /// Each one's estimated bytes, analytic shapes included.
    totals: Vec<u64>,
}

/// Select the BLASes to store (those instances use) and estimate their sizes.
fn used_blases(world: &dyn WorldSource) -> UsedBlases<'_> {
    // Only BLASes that instances use are stored; they are renumbered densely.
    let mut blas_ids: Vec<u32> = Vec::new();
    let mut new_id = HashMap::new();
    for inst in world.instances() {
        if let std::collections::hash_map::Entry::Vacant(e) = new_id.entry(inst.blas) {
            e.insert(blas_ids.len() as u32);
            blas_ids.push(inst.blas);
        }
    }
    let blases: Vec<BlasFigures> = blas_ids.iter().map(|&b| world.figures(b)).collect();
    let trees: Vec<GroupTree> = blas_ids.iter().map(|&b| world.group_tree(b)).collect();
    let totals: Vec<u64> = (blases.iter().zip(&trees).zip(&blas_ids))
        .map(|((b, t), &id)| {
            let total = t.total_bytes() + analytic_bytes(b);
            world.release(id);
            total
        })
        .collect();
    UsedBlases {
        blas_ids,
        new_id,
        blases,
        trees,
        totals,
    }
}

impl UsedBlases<'_> {
    /// Drop the pages of stored BLAS `b` (its arrays and group tree) that reading it
    /// mapped, if its source is spilled.
    fn release(&self, world: &dyn WorldSource, b: usize) {
        world.release(self.blas_ids[b]);
    }
}

/// Fail if a BLAS's analytic shapes (which travel with its root group) cannot fit a
/// treelet.
fn check_analytic_fit(attempt: &Attempt, used: &UsedBlases) -> Result<(), PrepareError> {
    let Attempt {
        budget, cut_budget, ..
    } = *attempt;
    let UsedBlases { blases, trees, .. } = used;
    for (b, blas) in blases.iter().enumerate() {
        let a = analytic_bytes(blas);
        let root = trees[b].bytes.first().copied().unwrap_or(0);
        used.release(attempt.world, b);
        if a + root > cut_budget {
            return Err(PrepareError::TooBig(format!(
                "the analytic shapes of '{}' ({a} bytes) do not fit a treelet of {budget} bytes",
                blas.name
            )));
        }
    }
    Ok(())
}

/// The pieces of the BLASes, before packing.
struct Pieces {
    /// The root treelet's pieces.
    root: Vec<Piece>,
    /// Their bytes.
    root_used: u64,
    /// The pieces to pack into the other treelets (or the root's rest).
    others: Vec<Piece>,
    /// The BLASes copied whole into the root treelet.
    copied: Vec<bool>,
}

/// Cut the BLASes into pieces that fit the target: the root treelet's, and the others.
fn split_into_pieces(attempt: &Attempt, used: &UsedBlases) -> Pieces {
    let Attempt {
        budget,
        cut_budget,
        world,
        ..
    } = *attempt;
    let UsedBlases {
        blases,
        trees,
        totals,
        ..
    } = used;
    // The root treelet: small instanced objects copied whole (at most half of it), then
    // the top of the world BVH as far as it fits.
    let is_object = |b: usize| !crate::world::split::is_world(&blases[b].name);
    let mut root: Vec<Piece> = Vec::new();
    let mut root_used = 0u64;
    let mut copied = vec![false; blases.len()];
    for b in 0..blases.len() {
        if is_object(b) && totals[b] < budget / 2 && root_used + totals[b] <= cut_budget / 2 {
            root.push(Piece {
                blas: b as u32,
                groups: (0..trees[b].groups.len() as u32).collect(),
                analytic: true,
                bytes: totals[b],
            });
            root_used += totals[b];
            copied[b] = true;
        }
    }
    let mut others: Vec<Piece> = Vec::new();
    for b in 0..blases.len() {
        if copied[b] {
            continue;
        }
        let t = &trees[b];
        let a = analytic_bytes(&blases[b]);
        if t.groups.is_empty() {
            let piece = Piece {
                blas: b as u32,
                groups: vec![],
                analytic: true,
                bytes: a,
            };
            if b == 0 && root_used + a <= cut_budget {
                root_used += a;
                root.push(piece);
            } else {
                others.push(piece);
            }
            continue;
        }
        let in_root = b == 0 && root_used + t.bytes[0] + a <= cut_budget;
        let first_budget = if in_root {
            cut_budget - root_used - a
        } else {
            cut_budget - a
        };
        let (taken, rest) = grow(t, 0, first_budget);
        let bytes = taken.iter().map(|&g| t.bytes[g as usize]).sum::<u64>() + a;
        let first = Piece {
            blas: b as u32,
            groups: taken,
            analytic: true,
            bytes,
        };
        if in_root {
            root_used += bytes;
            root.push(first);
        } else {
            others.push(first);
        }
        for groups in cut(t, rest, cut_budget) {
            let bytes = groups.iter().map(|&g| t.bytes[g as usize]).sum();
            others.push(Piece {
                blas: b as u32,
                groups,
                analytic: false,
                bytes,
            });
        }
        used.release(world, b);
    }
    Pieces {
        root,
        root_used,
        others,
        copied,
    }
}

/// Every treelet's pieces (treelet 0 is the root).
struct Layout {
    /// The pieces of each treelet.
    treelets: Vec<Vec<Piece>>,
    /// The BLASes copied whole into the root treelet.
    copied: Vec<bool>,
    /// Each BLAS's pieces as (treelet, index in it), in treelet order: what the
    /// per-BLAS stages walk instead of every piece of the scene for every BLAS.
    by_blas: Vec<Vec<(u32, u32)>>,
}

impl Layout {
    /// BLAS `b`'s pieces with their treelets, in treelet order.
    fn pieces_of(&self, b: usize) -> impl Iterator<Item = (usize, &Piece)> {
        self.by_blas[b]
            .iter()
            .map(|&(t, i)| (t as usize, &self.treelets[t as usize][i as usize]))
    }
}

/// Pack the pieces into treelets.
fn pack_treelets(attempt: &Attempt, pieces: Pieces) -> Layout {
    let cut_budget = attempt.cut_budget;
    let Pieces {
        root,
        root_used,
        others,
        copied,
    } = pieces;
    // Pack the pieces into treelets (treelet 0 is the root, partly filled).
    let bins = pack(
        &others.iter().map(|p| p.bytes).collect::<Vec<_>>(),
        &[root_used],
        cut_budget,
    );
    let n_treelets = 1 + bins.iter().copied().max().unwrap_or(0);
    let mut treelets: Vec<Vec<Piece>> = vec![Vec::new(); n_treelets];
    treelets[0] = root;
    for (p, &bin) in others.into_iter().zip(&bins) {
        treelets[bin].push(p);
    }
    // Within a treelet, keep each BLAS's pieces together (the root piece first): then its
    // nodes and blocks in the treelet are one contiguous run, in the numbering and in
    // the blob.
    for pieces in &mut treelets {
        pieces.sort_by_key(|p| (p.blas, !p.analytic));
    }
    let mut by_blas = vec![Vec::new(); copied.len()];
    for (ti, pieces) in treelets.iter().enumerate() {
        for (pi, p) in pieces.iter().enumerate() {
            by_blas[p.blas as usize].push((ti as u32, pi as u32));
        }
    }
    Layout {
        treelets,
        copied,
        by_blas,
    }
}

/// The manifest's tables (textures, images) as materials and lights fill them.
struct Specs {
    /// The texture and image tables.
    tables: SpecTables,
    /// Every material of the scene.
    materials: Vec<MaterialSpec>,
    /// Every light of the scene.
    lights: Vec<LightSpec>,
}

/// The specs of the scene's materials and lights, which start the texture tables.
fn material_tables(scene: &Scene) -> Specs {
    let mut tables = SpecTables::default();
    let materials: Vec<MaterialSpec> = scene.materials.iter().map(|m| tables.material(m)).collect();
    let lights: Vec<LightSpec> = scene.lights.iter().map(|l| tables.light(l)).collect();
    Specs {
        tables,
        materials,
        lights,
    }
}

/// Every BLAS's nodes and blocks, renumbered in treelet order.
struct Numbering {
    /// Each BLAS's new number of each node (spilled with a spilled source).
    node_map: Tables,
    /// Each BLAS's new number of each block.
    block_map: Tables,
    /// Each BLAS's new number of its root node ([`NONE`] if it has no nodes).
    root_node: Vec<u32>,
    /// Each BLAS's number of nodes.
    next_node: Vec<u32>,
    /// Each BLAS's number of blocks.
    next_block: Vec<u32>,
    /// The treelet holding each BLAS's root.
    blas_root_treelet: Vec<u32>,
}

/// Renumber every BLAS's nodes and blocks in treelet order, one BLAS at a time.
fn renumber(attempt: &Attempt, layout: &Layout) -> Result<Numbering, PrepareError> {
    let Attempt { world, used, .. } = *attempt;
    let UsedBlases { blases, trees, .. } = used;
    let treelets = &layout.treelets;
    let mut node_maps = TablesWriter::new(world.scratch_dir())?;
    let mut block_maps = TablesWriter::new(world.scratch_dir())?;
    let mut root_node = vec![NONE; blases.len()];
    let mut next_node = vec![0u32; blases.len()];
    let mut next_block = vec![0u32; blases.len()];
    let mut blas_root_treelet = vec![0u32; blases.len()];
    for (ti, pieces) in treelets.iter().enumerate() {
        for p in pieces {
            if p.analytic {
                blas_root_treelet[p.blas as usize] = ti as u32;
            }
        }
    }
    // Each BLAS is numbered treelet by treelet, starting with the treelet that holds its
    // root (and the root's piece first), so that its root is node 0 and its nodes in any
    // one treelet are contiguous.
    for b in 0..blases.len() {
        let tree = &trees[b];
        let mut node_map = vec![u32::MAX; tree.node_blocks.len()];
        let mut block_map = vec![u32::MAX; blases[b].blocks];
        let first = blas_root_treelet[b] as usize;
        let in_root = layout.pieces_of(b).filter(|&(t, _)| t == first);
        let others = layout.pieces_of(b).filter(|&(t, _)| t != first);
        for (_, p) in in_root.chain(others) {
            for &g in &p.groups {
                let grp = tree.groups[g as usize];
                for n in grp.first..grp.first + grp.count {
                    node_map[n as usize] = next_node[b];
                    next_node[b] += 1;
                }
            }
            for &g in &p.groups {
                let grp = tree.groups[g as usize];
                for n in grp.first..grp.first + grp.count {
                    let [bb, bc] = tree.node_blocks[n as usize];
                    for blk in bb..bb + bc {
                        block_map[blk as usize] = next_block[b];
                        next_block[b] += 1;
                    }
                }
            }
        }
        if !tree.groups.is_empty() {
            root_node[b] = node_map[0];
        }
        used.release(world, b);
        node_maps.push(node_map)?;
        block_maps.push(block_map)?;
    }
    Ok(Numbering {
        node_map: node_maps.finish()?,
        block_map: block_maps.finish()?,
        root_node,
        next_node,
        next_block,
        blas_root_treelet,
    })
}

/// What filling a treelet reads: the BLASes, the layout and the new numbering.
#[derive(Clone, Copy)]
struct Fill<'a> {
    world: &'a dyn WorldSource,
    used: &'a UsedBlases<'a>,
    layout: &'a Layout,
    numbering: &'a Numbering,
}

impl Fill<'_> {
    /// Treelet `ti`'s contents: its pieces' nodes, blocks, fragments and analytic shapes.
    fn treelet(&self, ti: usize, tables: &mut SpecTables) -> TreeletData {
        let trees = &self.used.trees;
        let Numbering {
            node_map,
            block_map,
            ..
        } = self.numbering;
        let release = |b: u32| {
            self.used.release(self.world, b as usize);
            node_map.release(b as usize);
            block_map.release(b as usize);
        };
        let mut d = TreeletData {
            bounds: (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
            ..Default::default()
        };
        // The pieces of one BLAS are consecutive: view it once for them, and release it
        // (a spilled BLAS's pages) before the next.
        let mut view: Option<(u32, BlasView)> = None;
        for p in &self.layout.treelets[ti] {
            if view.as_ref().is_none_or(|(b, _)| *b != p.blas) {
                if let Some((b, v)) = view.take() {
                    drop(v);
                    release(b);
                }
                view = Some((p.blas, self.world.view(self.used.blas_ids[p.blas as usize])));
            }
            let Some((_, blas)) = &view else {
                unreachable!("a view was just made")
            };
            write_piece(
                &mut d,
                p,
                blas,
                &trees[p.blas as usize],
                node_map.get(p.blas as usize),
                block_map.get(p.blas as usize),
                tables,
            );
        }
        if let Some((b, v)) = view.take() {
            drop(v);
            release(b);
        }
        d
    }

    /// [`Fill::treelet`] after the previous treelet's freed memory went back to the
    /// system (one treelet at a time is the working set).
    fn next_treelet(&self, ti: usize, tables: &mut SpecTables) -> TreeletData {
        crate::heap::return_freed();
        self.treelet(ti, tables)
    }
}

/// What placing the images needs of a treelet: its size and what its primitives use.
struct TreeletUse {
    /// Its estimated bytes without images ([`treelet_size`]).
    size: u64,
    /// Its blob's bytes without images, exactly: the part table of a treelet packed with
    /// many small leftover pieces (hundreds of thousands, in a BLAS of millions of
    /// triangles) is megabytes that the estimate leaves out.
    exact: u64,
    /// The materials its primitives use.
    materials: BTreeSet<u32>,
    /// The alpha textures its primitives use.
    alpha: BTreeSet<u32>,
}

/// Fill every treelet once to learn its size and what it uses (and to number the
/// textures its primitives use, in treelet order), keeping only that: the treelets are
/// filled again, one at a time, as they are written, so that no more than one treelet's
/// contents is ever held besides the scene.
fn survey_treelets(fill: &Fill, tables: &mut SpecTables) -> Vec<TreeletUse> {
    (0..fill.layout.treelets.len())
        .map(|ti| {
            let d = fill.next_treelet(ti, tables);
            let q = quadric_json(&d);
            TreeletUse {
                size: treelet_size(&d),
                exact: treelet_writer(ti, &d, &q, &[], &[]).len() as u64,
                materials: d.materials,
                alpha: d.alpha,
            }
        })
        .collect()
}

/// Where the images go: into the treelets that use them, or texture partitions.
struct ImagePlacement {
    /// Every image of the tables.
    images: Vec<Arc<Image>>,
    /// Each treelet's real bytes, with the images copied into it.
    sizes: Vec<u64>,
    /// The treelets each image is copied into (none: it is in texture partitions).
    copied_into: Vec<Vec<u32>>,
}

/// Copy small images into the treelets whose materials use them, where they fit.
fn place_images(attempt: &Attempt, uses: &[TreeletUse], specs: &Specs) -> ImagePlacement {
    let budget = attempt.budget;
    let Specs {
        tables, materials, ..
    } = specs;
    // Images: small ones used by a treelet's materials are copied into it when they fit;
    // the rest (and all that lights use) go to texture partitions.
    let images: Vec<Arc<Image>> = tables.images.clone();
    let mut users: Vec<BTreeSet<u32>> = vec![BTreeSet::new(); images.len()];
    for (ti, d) in uses.iter().enumerate() {
        let mut used = BTreeSet::new();
        for &m in &d.materials {
            material_images(materials, &TexTables::of(tables), m, &mut used, 0);
        }
        for &a in &d.alpha {
            tex_images(
                &tables.float_textures,
                &tables.color_textures,
                true,
                a,
                &mut used,
                0,
            );
        }
        for i in used {
            users[i as usize].insert(ti as u32);
        }
    }
    let image_bytes = |i: usize| images[i].pixels.len() as u64 * 4;
    let mut sizes: Vec<u64> = uses.iter().map(|u| u.size).collect();
    let mut copied_into: Vec<Vec<u32>> = vec![Vec::new(); images.len()];
    let light_images: BTreeSet<u32> = tables.light_images.iter().copied().collect();
    for i in 0..images.len() {
        let b = image_bytes(i);
        if light_images.contains(&(i as u32)) || users[i].is_empty() || b > budget / 16 {
            continue;
        }
        if users[i]
            .iter()
            .all(|&t| sizes[t as usize] + b + 64 <= budget)
        {
            for &t in &users[i] {
                sizes[t as usize] += b + 64;
            }
            copied_into[i] = users[i].iter().copied().collect();
        }
    }
    ImagePlacement {
        images,
        sizes,
        copied_into,
    }
}

/// The texture partitions' contents.
struct Bands {
    /// (image, first row, rows) of every band.
    items: Vec<(u32, u32, u32)>,
    /// The partition of each band.
    pbins: Vec<usize>,
    /// How many partitions.
    n_parts: usize,
}

/// Cut the images not copied into treelets into bands and pack them into partitions.
fn band_images(attempt: &Attempt, placement: &ImagePlacement) -> Result<Bands, PrepareError> {
    let Attempt {
        budget, cut_budget, ..
    } = *attempt;
    let ImagePlacement {
        images,
        copied_into,
        ..
    } = placement;
    // Texture partitions: whole images, or bands of rows of images too big for one.
    let mut items: Vec<(u32, u32, u32)> = Vec::new(); // (image, first row, rows)
    for (i, img) in images.iter().enumerate() {
        if !copied_into[i].is_empty() {
            continue;
        }
        let row = img.width as u64 * img.channels as u64 * 4;
        if row > cut_budget {
            return Err(PrepareError::TooBig(format!(
                "image {i} ({}x{}) has rows of {row} bytes, more than a treelet of {budget} bytes",
                img.width, img.height
            )));
        }
        let rows_per = (cut_budget / row.max(1)).min(img.height as u64).max(1) as u32;
        let mut y = 0;
        while y < img.height {
            let n = rows_per.min(img.height - y);
            items.push((i as u32, y, n));
            y += n;
        }
    }
    let item_bytes: Vec<u64> = items
        .iter()
        .map(|&(i, _, n)| {
            n as u64 * images[i as usize].width as u64 * images[i as usize].channels as u64 * 4 + 64
        })
        .collect();
    let pbins = pack(&item_bytes, &[], cut_budget);
    let n_parts = pbins.iter().copied().max().map(|m| m + 1).unwrap_or(0);
    Ok(Bands {
        items,
        pbins,
        n_parts,
    })
}

/// Write the treelet blobs (with the images copied into them) to the sink, filling each
/// just before it is written.
fn write_treelets(
    fill: &Fill,
    placement: &ImagePlacement,
    tables: &mut SpecTables,
    sink: &mut BlobSink,
) -> Result<Vec<TreeletSpec>, PrepareError> {
    let blases = &fill.used.blases;
    let Layout {
        treelets, copied, ..
    } = fill.layout;
    let ImagePlacement {
        images,
        copied_into,
        ..
    } = placement;
    let mut treelet_specs = Vec::with_capacity(treelets.len());
    for (ti, pieces) in treelets.iter().enumerate() {
        let d = &fill.next_treelet(ti, tables);
        let q = quadric_json(d);
        let mut recs = Vec::new();
        let mut pixels: Vec<f32> = Vec::new();
        for (i, into) in copied_into.iter().enumerate() {
            if into.contains(&(ti as u32)) {
                let img = &images[i];
                recs.push(ImageRec::new(
                    i as u32,
                    0,
                    img.height,
                    img.channels,
                    img.width,
                    pixels.len() as u64,
                ));
                pixels.extend_from_slice(&img.pixels);
            }
        }
        let bytes = treelet_writer(ti, d, &q, &recs, &pixels).finish();
        let name = store_blob(sink, &bytes)?;
        let instances_copied = pieces
            .iter()
            .filter(|p| copied[p.blas as usize])
            .map(|p| blases[p.blas as usize].name.clone())
            .collect();
        treelet_specs.push(TreeletSpec {
            id: ti as u32,
            blob: name,
            bytes: bytes.len() as u64,
            bounds: [d.bounds.0, d.bounds.1],
            nodes: d.nodes.len() as u64,
            triangles: d.triangles,
            parts: d.spec_parts.clone(),
            instances_copied,
        });
    }
    Ok(treelet_specs)
}

/// The quadric table of a treelet as stored (JSON).
fn quadric_json(d: &TreeletData) -> Vec<u8> {
    serde_json::to_vec(&d.quadrics).unwrap_or_default()
}

/// Treelet `ti`'s blob: its sections (borrowed), with the quadric table `q` and the
/// images copied into it (`recs`, `pixels`).
fn treelet_writer<'a>(
    ti: usize,
    d: &'a TreeletData,
    q: &'a [u8],
    recs: &'a [ImageRec],
    pixels: &'a [f32],
) -> BlobWriter<'a> {
    let mut w = BlobWriter::new(BlobKind::Treelet, ti as u32);
    w.add(SEC_PARTS, &d.parts);
    w.add(SEC_NODES, &d.nodes);
    w.add(SEC_BLOCKS, &d.blocks);
    w.add(SEC_FRAGS, &d.frags);
    w.add(SEC_F32, &d.f32s);
    w.add(SEC_U32, &d.u32s);
    w.add(SEC_I32, &d.i32s);
    w.add(SEC_QUADRICS_JSON, q);
    w.add(SEC_PATCHES, &d.patches);
    w.add(SEC_IMAGES, recs);
    w.add(SEC_PIXELS, pixels);
    w
}

/// Write the texture partition blobs to the sink; their specs, and every image's tiles.
fn write_partitions(
    placement: &ImagePlacement,
    bands: &Bands,
    sink: &mut BlobSink,
) -> Result<(Vec<PartitionSpec>, Vec<Vec<TileSpec>>), PrepareError> {
    let images = &placement.images;
    let Bands {
        items,
        pbins,
        n_parts,
    } = bands;
    let n_parts = *n_parts;
    // Write texture partitions.
    let mut tiles: Vec<Vec<TileSpec>> = vec![Vec::new(); images.len()];
    let mut partition_specs = Vec::with_capacity(n_parts);
    for pi in 0..n_parts {
        let mut recs = Vec::new();
        let mut pixels: Vec<f32> = Vec::new();
        let mut imgs = BTreeSet::new();
        for (k, &(i, y, n)) in items.iter().enumerate() {
            if pbins[k] != pi {
                continue;
            }
            let img = &images[i as usize];
            let stride = (img.width * img.channels) as usize;
            recs.push(ImageRec::new(
                i,
                y,
                n,
                img.channels,
                img.width,
                pixels.len() as u64,
            ));
            pixels.extend_from_slice(&img.pixels[y as usize * stride..(y + n) as usize * stride]);
            tiles[i as usize].push(TileSpec {
                partition: pi as u32,
                y,
                rows: n,
            });
            imgs.insert(i);
        }
        let mut w = BlobWriter::new(BlobKind::TexturePartition, pi as u32);
        w.add(SEC_IMAGES, &recs);
        w.add(SEC_PIXELS, &pixels);
        let bytes = w.finish();
        let name = store_blob(sink, &bytes)?;
        partition_specs.push(PartitionSpec {
            id: pi as u32,
            blob: name,
            bytes: bytes.len() as u64,
            images: imgs.into_iter().collect(),
        });
    }
    Ok((partition_specs, tiles))
}

/// What the blobs written hold.
struct Written {
    /// The treelet blobs.
    treelet_specs: Vec<TreeletSpec>,
    /// The texture partition blobs.
    partition_specs: Vec<PartitionSpec>,
    /// Each image's bands in texture partitions.
    tiles: Vec<Vec<TileSpec>>,
}

/// Describe the prepared scene: the manifest.
fn manifest(
    attempt: &Attempt,
    used: &UsedBlases,
    layout: &Layout,
    numbering: &Numbering,
    specs: Specs,
    placement: &ImagePlacement,
    written: Written,
) -> Manifest {
    let Attempt {
        scene,
        world,
        source,
        budget,
        ..
    } = *attempt;
    let UsedBlases { new_id, blases, .. } = used;
    let copied = &layout.copied;
    let Numbering {
        root_node,
        next_node,
        next_block,
        blas_root_treelet,
        ..
    } = numbering;
    let Specs {
        tables,
        materials,
        lights,
    } = specs;
    let ImagePlacement {
        images,
        copied_into,
        ..
    } = placement;
    let Written {
        treelet_specs,
        partition_specs,
        tiles,
    } = written;
    let crossings = expected_crossings(world, used, layout, blas_root_treelet);
    let blas_specs = blases
        .iter()
        .enumerate()
        .map(|(b, blas)| BlasSpec {
            name: blas.name.clone(),
            root_treelet: blas_root_treelet[b],
            nodes: next_node[b],
            blocks: next_block[b],
            triangles: blas.triangles,
            analytic: (blas.quadrics + blas.patches) as u32,
            bounds: [blas.bounds.min, blas.bounds.max],
            copied: copied[b],
            root_node: root_node[b],
            abs_max: blas.abs_max,
            stack_need: blas.stack_need,
        })
        .collect();
    let instances = world
        .instances()
        .iter()
        .map(|i| InstanceSpec {
            blas: new_id[&i.blas],
            world_from_object: i.world_from_object,
        })
        .collect();
    Manifest {
        format: MANIFEST_FORMAT.into(),
        version: MANIFEST_VERSION,
        source: source.to_string(),
        treelet_bytes: budget,
        camera: scene.camera_spec.clone(),
        film: film_spec(&scene.film),
        settings: scene.settings.clone(),
        float_textures: tables.float_textures.clone(),
        color_textures: tables.color_textures.clone(),
        materials,
        lights,
        images: images
            .iter()
            .enumerate()
            .map(|(i, img)| ImageSpec {
                width: img.width,
                height: img.height,
                channels: img.channels,
                copied_into: copied_into[i].clone(),
                tiles: tiles[i].clone(),
            })
            .collect(),
        blases: blas_specs,
        instances,
        treelets: treelet_specs,
        texture_partitions: partition_specs,
        root_treelet: 0,
        expected_crossings_per_ray: crossings,
    }
}

/// A treelet's estimated bytes, images aside, which decides where images are copied (the
/// part table and the quadric table's JSON are not counted; [`TreeletUse::exact`] is
/// what the budget is checked against).
fn treelet_size(d: &TreeletData) -> u64 {
    (d.nodes.len() * std::mem::size_of::<BvhNode>()
        + d.blocks.len() * std::mem::size_of::<TriBlock>()
        + d.frags.len() * std::mem::size_of::<FragRec>()
        + d.f32s.len() * 4
        + d.u32s.len() * 4
        + d.i32s.len() * 4
        + d.patches.len() * std::mem::size_of::<PatchRec>()
        + d.quadrics.iter().map(|q| q.len() * 2048).sum::<usize>()
        + 4096) as u64
}

/// Add one piece (groups of a BLAS) to a treelet: renumbered nodes and blocks, the mesh
/// fragments of its triangles, and the BLAS's analytic shapes if it holds the root.
fn write_piece(
    d: &mut TreeletData,
    p: &Piece,
    blas: &BlasView,
    tree: &GroupTree,
    node_map: &[u32],
    block_map: &[u32],
    tables: &mut SpecTables,
) {
    let parts = blas;
    let mut rec = PartRec {
        blas: p.blas,
        nodes_at: d.nodes.len() as u32,
        blocks_at: d.blocks.len() as u32,
        frag_begin: d.frags.len() as u32,
        patch_begin: d.patches.len() as u32,
        ..Default::default()
    };
    // Nodes, in the order they were numbered (group by group).
    let mut old_nodes = Vec::new();
    for &g in &p.groups {
        let grp = tree.groups[g as usize];
        old_nodes.extend(grp.first..grp.first + grp.count);
    }
    let mut prims = Vec::new();
    for (k, &n) in old_nodes.iter().enumerate() {
        let mut node = parts.nodes[n as usize];
        if k == 0 {
            rec.node_begin = node_map[n as usize];
            rec.block_begin = u32::MAX;
        }
        if node.imask != 0 {
            node.child_base = node_map[node.child_base as usize];
        }
        let [bb, bc] = tree.node_blocks[n as usize];
        if bc > 0 {
            node.tri_block_base = block_map[bb as usize];
            rec.block_begin = rec.block_begin.min(node.tri_block_base);
            for blk in bb..bb + bc {
                let b = parts.blocks[blk as usize];
                prims.extend(b.prim.iter().copied().filter(|&x| x != EMPTY_PRIM));
                d.blocks.push(b);
            }
        } else {
            node.tri_block_base = 0;
        }
        d.nodes.push(node);
    }
    rec.node_count = old_nodes.len() as u32;
    rec.block_count = d.blocks.len() as u32 - rec.blocks_at;
    if rec.block_begin == u32::MAX {
        rec.block_begin = 0;
    }
    // Fragments: this piece's triangles, mesh by mesh, with only the vertices they use.
    prims.sort_unstable();
    prims.dedup();
    let mut by_mesh: BTreeMap<u32, Vec<(u32, u32)>> = BTreeMap::new();
    for &prim in &prims {
        if let Some((m, t)) = blas.prim_map.locate(prim) {
            by_mesh.entry(m).or_default().push((prim, t));
        }
    }
    for (m, tris) in by_mesh {
        let mp = &blas.meshes[m as usize];
        let mesh = mp;
        let mut remap: HashMap<u32, u32> = HashMap::new();
        let mut verts: Vec<u32> = Vec::new();
        let mut idx = Vec::with_capacity(tris.len() * 3);
        for &(_, t) in &tris {
            for k in 0..3 {
                let v = mesh.indices[t as usize * 3 + k];
                let nv = *remap.entry(v).or_insert_with(|| {
                    verts.push(v);
                    verts.len() as u32 - 1
                });
                idx.push(nv);
            }
        }
        let mut f = FragRec {
            material: mp.attrs.material,
            light: none_or(mp.attrs.light),
            alpha: mp
                .attrs
                .alpha
                .as_ref()
                .map(|a| tables.tex(a))
                .unwrap_or(NONE),
            flags: if mesh.flip_normal { FRAG_FLIP } else { 0 },
            n_verts: verts.len() as u32,
            n_tris: tris.len() as u32,
            pos: d.f32s.len() as u32,
            ..Default::default()
        };
        d.materials.insert(mp.attrs.material);
        if f.alpha != NONE {
            d.alpha.insert(f.alpha);
        }
        for &v in &verts {
            let p = mesh.positions[v as usize];
            d.f32s.extend_from_slice(&[p.x, p.y, p.z]);
            d.bounds.0 = d.bounds.0.min(p);
            d.bounds.1 = d.bounds.1.max(p);
        }
        if let Some(n) = &mesh.normals {
            f.flags |= FRAG_NORMALS;
            f.nrm = d.f32s.len() as u32;
            for &v in &verts {
                let n = n[v as usize];
                d.f32s.extend_from_slice(&[n.x, n.y, n.z]);
            }
        }
        if let Some(uv) = &mesh.uvs {
            f.flags |= FRAG_UVS;
            f.uv = d.f32s.len() as u32;
            for &v in &verts {
                let t = uv[v as usize];
                d.f32s.extend_from_slice(&[t.x, t.y]);
            }
        }
        f.idx = d.u32s.len() as u32;
        d.u32s.extend_from_slice(&idx);
        f.src = d.u32s.len() as u32;
        d.u32s.extend(tris.iter().map(|&(_, t)| mp.source_tri(t)));
        f.prim = d.u32s.len() as u32;
        d.u32s.extend(tris.iter().map(|&(p, _)| p));
        if let Some(fi) = &mesh.face_indices {
            f.flags |= FRAG_FACES;
            f.face = d.i32s.len() as u32;
            d.i32s.extend(tris.iter().map(|&(_, t)| fi[t as usize]));
        }
        d.triangles += tris.len() as u64;
        d.frags.push(f);
    }
    rec.frag_count = d.frags.len() as u32 - rec.frag_begin;
    // Analytic shapes travel with the BLAS's root.
    let mut quadrics = Vec::new();
    if p.analytic {
        rec.has_quadrics = 1;
        for q in blas.quadrics {
            d.materials.insert(q.attrs.material);
            let e = entry_attrs(&q.attrs, tables);
            if e.2 != NONE {
                d.alpha.insert(e.2);
            }
            let b = q.shape.bounds();
            d.bounds.0 = d.bounds.0.min(b.min);
            d.bounds.1 = d.bounds.1.max(b.max);
            quadrics.push(QuadricEntry {
                shape: q.shape.clone(),
                material: e.0,
                light: e.1,
                alpha: e.2,
            });
        }
        for pp in blas.patches {
            d.materials.insert(pp.attrs.material);
            let (material, light, alpha) = entry_attrs(&pp.attrs, tables);
            if alpha != NONE {
                d.alpha.insert(alpha);
            }
            let s = &pp.shape;
            let b = s.bounds();
            d.bounds.0 = d.bounds.0.min(b.min);
            d.bounds.1 = d.bounds.1.max(b.max);
            let mut r = PatchRec {
                material,
                light,
                alpha,
                face_index: s.face_index,
                ..Default::default()
            };
            for (k, v) in s.p.iter().enumerate() {
                r.p[k * 3..k * 3 + 3].copy_from_slice(&v.to_array());
            }
            if let Some(n) = &s.n {
                r.flags |= PATCH_NORMALS;
                for (k, v) in n.iter().enumerate() {
                    r.n[k * 3..k * 3 + 3].copy_from_slice(&v.to_array());
                }
            }
            if let Some(uv) = &s.uv {
                r.flags |= PATCH_UVS;
                for (k, v) in uv.iter().enumerate() {
                    r.uv[k * 2..k * 2 + 2].copy_from_slice(&v.to_array());
                }
            }
            if s.flip {
                r.flags |= PATCH_FLIP;
            }
            d.patches.push(r);
        }
        rec.patch_count = blas.patches.len() as u32;
    }
    d.quadrics.push(quadrics);
    add_spec_part(
        &mut d.spec_parts,
        PartSpec {
            blas: p.blas,
            node_begin: rec.node_begin,
            nodes: rec.node_count,
            block_begin: rec.block_begin,
            blocks: rec.block_count,
            triangles: prims.len() as u64,
        },
    );
    d.parts.push(rec);
}

/// Add a piece to the manifest's parts of its treelet, merged into the last part when it
/// continues it (the same BLAS, the next nodes and blocks): the pieces of one BLAS in a
/// treelet are numbered one after the other, so a treelet packed with thousands of
/// small leftover pieces is described by one part per BLAS, not one per piece (the
/// manifest of a terrain of 8M triangles in 8 MiB treelets was 25 MB of such parts).
/// The blob keeps a record per piece; the manifest's parts only say which treelet
/// holds which nodes.
fn add_spec_part(parts: &mut Vec<PartSpec>, p: PartSpec) {
    if let Some(last) = parts.last_mut()
        && last.blas == p.blas
        && last.nodes > 0
        && p.nodes > 0
        && last.node_begin + last.nodes == p.node_begin
        && (p.blocks == 0 || last.blocks == 0 || last.block_begin + last.blocks == p.block_begin)
    {
        last.nodes += p.nodes;
        if p.blocks > 0 {
            if last.blocks == 0 {
                last.block_begin = p.block_begin;
            }
            last.blocks += p.blocks;
        }
        last.triangles += p.triangles;
        return;
    }
    parts.push(p);
}

fn entry_attrs(a: &PrimAttrs, tables: &mut SpecTables) -> (u32, u32, u32) {
    (
        a.material,
        none_or(a.light),
        a.alpha.as_ref().map(|t| tables.tex(t)).unwrap_or(NONE),
    )
}

/// Images a texture uses (recursively; depth-limited against malformed tables).
/// The texture tables a material refers into (of a manifest, or of one being written).
pub(crate) struct TexTables<'a> {
    pub(crate) float_textures: &'a [TexSpec<f32>],
    pub(crate) color_textures: &'a [TexSpec<Vec3>],
}

impl<'a> TexTables<'a> {
    fn of(t: &'a SpecTables) -> TexTables<'a> {
        TexTables {
            float_textures: &t.float_textures,
            color_textures: &t.color_textures,
        }
    }
}

/// The images texture `i` (float or color) reads, added to `out`.
pub(crate) fn tex_images(
    floats: &[TexSpec<f32>],
    colors: &[TexSpec<Vec3>],
    is_float: bool,
    i: u32,
    out: &mut BTreeSet<u32>,
    depth: u32,
) {
    if depth > 64 {
        return;
    }
    fn refs<T>(t: &TexSpec<T>) -> (Option<u32>, Vec<(bool, u32)>, bool) {
        // (image, [(is_float, index)], own kind is float?)
        match t {
            TexSpec::Constant(_) | TexSpec::Bilerp(..) => (None, vec![], false),
            TexSpec::Image { image, .. } => (Some(*image), vec![], false),
            TexSpec::Scale(a, s) => (None, vec![(false, *a), (true, *s)], false),
            TexSpec::Mix(a, b, m) => (None, vec![(false, *a), (false, *b), (true, *m)], false),
            TexSpec::DirectionMix(a, b, _) | TexSpec::Checkerboard(_, a, b) => {
                (None, vec![(false, *a), (false, *b)], false)
            }
        }
    }
    let (img, sub, _) = if is_float {
        match floats.get(i as usize) {
            Some(t) => refs(t),
            None => return,
        }
    } else {
        match colors.get(i as usize) {
            Some(t) => refs(t),
            None => return,
        }
    };
    if let Some(im) = img {
        out.insert(im);
    }
    for (f, j) in sub {
        // "false" above means "same kind as the parent"; amounts are always float.
        tex_images(floats, colors, f || is_float, j, out, depth + 1);
    }
}

/// The images material `m` (and, for a mix, its components) reads, added to `out`.
pub(crate) fn material_images(
    materials: &[MaterialSpec],
    t: &TexTables,
    m: u32,
    out: &mut BTreeSet<u32>,
    depth: u32,
) {
    let Some(spec) = materials.get(m as usize) else {
        return;
    };
    if depth > 16 {
        return;
    }
    let (f, c) = (&t.float_textures, &t.color_textures);
    let rough = |r: &RoughSpec, out: &mut BTreeSet<u32>| {
        tex_images(f, c, true, r.u, out, 0);
        tex_images(f, c, true, r.v, out, 0);
    };
    let coat = |k: &CoatingSpec, out: &mut BTreeSet<u32>| {
        rough(&k.roughness, out);
        tex_images(f, c, true, k.thickness, out, 0);
        tex_images(f, c, false, k.albedo, out, 0);
        tex_images(f, c, true, k.g, out, 0);
    };
    let cond = |s: &ConductorSpecS, out: &mut BTreeSet<u32>| match s {
        ConductorSpecS::EtaK(e, k) => {
            tex_images(f, c, false, *e, out, 0);
            tex_images(f, c, false, *k, out, 0);
        }
        ConductorSpecS::Reflectance(r) => tex_images(f, c, false, *r, out, 0),
    };
    match &spec.kind {
        MaterialKindSpec::Diffuse(r) => tex_images(f, c, false, *r, out, 0),
        MaterialKindSpec::Conductor(s, r) => {
            cond(s, out);
            rough(r, out);
        }
        MaterialKindSpec::Dielectric(_, r) => rough(r, out),
        MaterialKindSpec::ThinDielectric(_) | MaterialKindSpec::Interface => {}
        MaterialKindSpec::DiffuseTransmission(r, tr) => {
            tex_images(f, c, false, *r, out, 0);
            tex_images(f, c, false, *tr, out, 0);
        }
        MaterialKindSpec::CoatedDiffuse(r, k) => {
            tex_images(f, c, false, *r, out, 0);
            coat(k, out);
        }
        MaterialKindSpec::CoatedConductor(s, r, k) => {
            cond(s, out);
            rough(r, out);
            coat(k, out);
        }
        MaterialKindSpec::Mix(ids, a) => {
            tex_images(f, c, true, *a, out, 0);
            for &id in ids {
                material_images(materials, t, id, out, depth + 1);
            }
        }
    }
    if let Some(d) = spec.displacement {
        tex_images(f, c, true, d, out, 0);
    }
    if let Some(n) = spec.normal_map {
        out.insert(n);
    }
}

/// Expected treelet crossings of a ray: for every group whose parent lies in another
/// treelet (or a BLAS root entered from the root treelet), the probability that a ray
/// visits it, estimated by the surface-area ratio to its BLAS's root and, for instanced
/// objects, the instances' share of the scene's area.
fn expected_crossings(
    world: &dyn WorldSource,
    used: &UsedBlases,
    layout: &Layout,
    roots: &[u32],
) -> f64 {
    let UsedBlases {
        blases,
        new_id,
        trees,
        ..
    } = used;
    let area = |b: &crate::geometry::Bounds| {
        if b.is_empty() {
            return 0.0;
        }
        let d = b.max - b.min;
        2.0 * (d.x * d.y + d.y * d.z + d.z * d.x) as f64
    };
    let world_area = area(&world.bounds()).max(1e-30);
    let mut enter = vec![0.0f64; blases.len()];
    for inst in world.instances() {
        if let Some(&b) = new_id.get(&inst.blas) {
            let b = b as usize;
            let ib = blases[b].bounds.transformed(&inst.world_from_object);
            enter[b] += area(&ib) / world_area;
        }
    }
    let mut total = 0.0;
    // One BLAS at a time: which treelet holds each of its groups.
    let mut group_treelet: Vec<u32> = Vec::new();
    for (b, t) in trees.iter().enumerate() {
        if t.groups.is_empty() {
            continue;
        }
        group_treelet.clear();
        group_treelet.resize(t.groups.len(), 0);
        for (ti, p) in layout.pieces_of(b) {
            for &g in &p.groups {
                group_treelet[g as usize] = ti as u32;
            }
        }
        let root_area = (t.area[0] as f64).max(1e-30);
        if roots[b] != 0 {
            total += enter[b];
        }
        for g in 0..t.groups.len() {
            for &c in t.children(g as u32) {
                if group_treelet[c as usize] != group_treelet[g] {
                    total += enter[b] * (t.area[c as usize] as f64 / root_area).min(1.0);
                }
            }
        }
        used.release(world, b);
    }
    total
}

/// Hand a finished blob to the sink under its content name; returns the name.
fn store_blob(sink: &mut BlobSink, bytes: &[u8]) -> Result<String, PrepareError> {
    let name = content_name(bytes);
    sink(&name, bytes).map_err(|source| PrepareError::Store {
        name: name.clone(),
        source,
    })?;
    Ok(name)
}
