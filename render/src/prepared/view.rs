//! What `prepare` reads of the scene's geometry, whether it is in memory (a built
//! [`World`]) or spilled to a file and mapped ([`super::spill::SpilledWorld`]): borrowed
//! views of each BLAS's arrays, so that cutting and writing treelets is one code path.

use super::cut::GroupTree;
use crate::accel::{BvhNode, EMPTY_PRIM, TriBlock};
use crate::geometry::Bounds;
use crate::geometry::bilinear::BilinearPatch;
use crate::geometry::quadric::Quadric;
use crate::world::{Blas, Instance, PrimAttrs, PrimMap, ShapePrim, World};
use glam::{Vec2, Vec3};
use std::borrow::Cow;

/// One mesh of a BLAS (or a fragment of one), borrowed.
#[derive(Clone, Copy)]
pub struct MeshView<'a> {
    /// Vertex positions.
    pub positions: &'a [Vec3],
    /// Shading normals.
    pub normals: Option<&'a [Vec3]>,
    /// Texture coordinates.
    pub uvs: Option<&'a [Vec2]>,
    /// Three vertex indices per triangle.
    pub indices: &'a [u32],
    /// Per-triangle face indices.
    pub face_indices: Option<&'a [i32]>,
    /// Flip the geometric normal.
    pub flip_normal: bool,
    /// Material, light and alpha.
    pub attrs: &'a PrimAttrs,
    /// Each triangle's index in its source mesh (`None`: the same).
    pub source_tris: Option<&'a [u32]>,
}

impl MeshView<'_> {
    /// Triangles.
    pub fn len(&self) -> usize {
        self.indices.len() / 3
    }

    /// Whether it has no triangles.
    pub fn is_empty(&self) -> bool {
        self.indices.is_empty()
    }

    /// The index in the source mesh of local triangle `t`.
    pub fn source_tri(&self, t: u32) -> u32 {
        self.source_tris.map_or(t, |s| s[t as usize])
    }
}

/// One BLAS, borrowed: everything `prepare` writes of it.
pub struct BlasView<'a> {
    /// Its name.
    pub name: &'a str,
    /// BVH nodes (node 0 is the root).
    pub nodes: Cow<'a, [BvhNode]>,
    /// Triangle blocks.
    pub blocks: Cow<'a, [TriBlock]>,
    /// Where each prim is stored.
    pub prim_map: &'a PrimMap,
    /// Its meshes.
    pub meshes: Vec<MeshView<'a>>,
    /// Quadrics.
    pub quadrics: &'a [ShapePrim<Quadric>],
    /// Bilinear patches.
    pub patches: &'a [ShapePrim<BilinearPatch>],
}

impl<'a> BlasView<'a> {
    /// A view of a BLAS in memory.
    pub fn of(b: &'a Blas) -> BlasView<'a> {
        let (nodes, blocks) = b.bvh().arrays();
        BlasView {
            name: &b.name,
            nodes,
            blocks,
            prim_map: b.prim_map(),
            meshes: b
                .meshes
                .iter()
                .map(|m| MeshView {
                    positions: &m.mesh.positions,
                    normals: m.mesh.normals.as_deref(),
                    uvs: m.mesh.uvs.as_deref(),
                    indices: &m.mesh.indices,
                    face_indices: m.mesh.face_indices.as_deref(),
                    flip_normal: m.mesh.flip_normal,
                    attrs: &m.attrs,
                    source_tris: m.source_tris.as_deref(),
                })
                .collect(),
            quadrics: &b.quadrics,
            patches: &b.patches,
        }
    }
}

/// The figures of a BLAS that the cut and the manifest need, held while its arrays are
/// not.
#[derive(Clone, Debug)]
pub struct BlasFigures {
    /// Its name.
    pub name: String,
    /// Bounds of everything in it.
    pub bounds: Bounds,
    /// Triangles.
    pub triangles: u64,
    /// Triangle blocks of its BVH.
    pub blocks: usize,
    /// Quadrics.
    pub quadrics: usize,
    /// Bilinear patches.
    pub patches: usize,
    /// Largest coordinate magnitude (the traversal's error bound).
    pub abs_max: f32,
    /// Traversal stack depth needed.
    pub stack_need: u32,
}

impl BlasFigures {
    /// The figures of a BLAS in memory.
    pub fn of(b: &Blas) -> BlasFigures {
        BlasFigures {
            name: b.name.clone(),
            bounds: b.bounds,
            triangles: b.triangles() as u64,
            blocks: b.bvh().block_count(),
            quadrics: b.quadrics.len(),
            patches: b.patches.len(),
            abs_max: b.bvh().abs_max(),
            stack_need: b.bvh().stack_need() as u32,
        }
    }
}

/// The scene's geometry as `prepare` reads it.
pub trait WorldSource {
    /// BLASes (numbered as instances refer to them).
    fn blas_count(&self) -> usize;
    /// Figures of BLAS `b`.
    fn figures(&self, b: u32) -> BlasFigures;
    /// BLAS `b`'s groups of nodes with their estimated bytes ([`group_tree`]).
    fn group_tree(&self, b: u32) -> GroupTree<'_>;
    /// A view of BLAS `b`'s arrays.
    fn view(&self, b: u32) -> BlasView<'_>;
    /// The instances placing the BLASes.
    fn instances(&self) -> &[Instance];
    /// Bounds of the whole world.
    fn bounds(&self) -> Bounds;
    /// Called once a view of BLAS `b` is done with: a mapped source drops the pages it
    /// touched from the process's memory (they stay in the page cache), so that what is
    /// mapped at any time is at most one BLAS's arrays.
    fn release(&self, _b: u32) {}
    /// Where `prepare` may write scratch files of its own (the directory of a spilled
    /// source; none for a world in memory, whose tables stay in memory too).
    fn scratch_dir(&self) -> Option<&std::path::Path> {
        None
    }
}

impl WorldSource for World {
    fn blas_count(&self) -> usize {
        self.blases.len()
    }
    fn figures(&self, b: u32) -> BlasFigures {
        BlasFigures::of(&self.blases[b as usize])
    }
    fn group_tree(&self, b: u32) -> GroupTree<'_> {
        group_tree(&BlasView::of(&self.blases[b as usize]))
    }
    fn view(&self, b: u32) -> BlasView<'_> {
        BlasView::of(&self.blases[b as usize])
    }
    fn instances(&self) -> &[Instance] {
        &self.instances
    }
    fn bounds(&self) -> Bounds {
        self.bounds
    }
}

/// BLAS `b`'s groups of nodes, each with its estimated stored bytes.
pub fn group_tree(b: &BlasView) -> GroupTree<'static> {
    let shares = vertex_shares(b);
    GroupTree::new(&b.nodes, &|i| {
        block_bytes(b, &b.blocks[i as usize], &shares)
    })
}

/// Estimated stored bytes of one triangle (its share of its fragment's data): vertices
/// are shared as in its mesh, plus a margin for those duplicated at fragment borders.
/// `prepare` checks the real sizes and cuts again, tighter, if an estimate was short.
fn tri_bytes(blas: &BlasView, prim: u32, vertex_share: &[f64]) -> u64 {
    let Some((m, _)) = blas.prim_map.locate(prim) else {
        return 0;
    };
    let mesh = &blas.meshes[m as usize];
    let per_vertex =
        12 + if mesh.normals.is_some() { 12 } else { 0 } + if mesh.uvs.is_some() { 8 } else { 0 };
    let verts = (per_vertex as f64 * vertex_share[m as usize]).ceil() as u64;
    verts + 12 + 4 + 4 + if mesh.face_indices.is_some() { 4 } else { 0 }
}

/// Vertices per triangle of each mesh of a BLAS, with a 15 % margin, at most 3.
fn vertex_shares(blas: &BlasView) -> Vec<f64> {
    blas.meshes
        .iter()
        .map(|m| {
            let t = m.len().max(1) as f64;
            (m.positions.len() as f64 / t * 1.15).min(3.0)
        })
        .collect()
}

fn block_bytes(blas: &BlasView, b: &TriBlock, shares: &[f64]) -> u64 {
    std::mem::size_of::<TriBlock>() as u64
        + b.prim
            .iter()
            .filter(|&&p| p != EMPTY_PRIM)
            .map(|&p| tri_bytes(blas, p, shares))
            .sum::<u64>()
}
