//! The fixed-layout records stored in blob sections, and the section kinds.

use bytemuck::{Pod, Zeroable};

/// Treelet section: [`PartRec`]s.
pub const SEC_PARTS: u32 = 1;
/// Treelet section: BVH nodes of all parts, in part order.
pub const SEC_NODES: u32 = 2;
/// Treelet section: triangle blocks of all parts, in part order.
pub const SEC_BLOCKS: u32 = 3;
/// Treelet section: [`FragRec`]s (mesh fragments).
pub const SEC_FRAGS: u32 = 4;
/// Treelet section: f32 pool (fragment positions, normals, uvs).
pub const SEC_F32: u32 = 5;
/// Treelet section: u32 pool (fragment indices, source triangles, prims).
pub const SEC_U32: u32 = 6;
/// Treelet section: i32 pool (fragment face indices).
pub const SEC_I32: u32 = 7;
/// Treelet section: quadrics as JSON (few per scene, kept exact by the float printer).
pub const SEC_QUADRICS_JSON: u32 = 8;
/// Treelet section: [`PatchRec`]s.
pub const SEC_PATCHES: u32 = 9;
/// Treelet and partition section: [`ImageRec`]s (images or row bands of them).
pub const SEC_IMAGES: u32 = 10;
/// Treelet and partition section: f32 pixel pool.
pub const SEC_PIXELS: u32 = 11;

/// "No index" in u32 fields.
pub const NONE: u32 = u32::MAX;

/// One part of a treelet: a range of one BLAS's nodes and blocks with the geometry
/// they need. Ranges index the BLAS's whole (renumbered) arrays; `*_at` fields index
/// this blob's sections.
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
#[repr(C)]
pub struct PartRec {
    /// BLAS index.
    pub blas: u32,
    /// First node in the BLAS's node array.
    pub node_begin: u32,
    /// Nodes.
    pub node_count: u32,
    /// First block in the BLAS's block array.
    pub block_begin: u32,
    /// Blocks.
    pub block_count: u32,
    /// First node record in this blob's node section.
    pub nodes_at: u32,
    /// First block record in this blob's block section.
    pub blocks_at: u32,
    /// First fragment in this blob.
    pub frag_begin: u32,
    /// Fragments.
    pub frag_count: u32,
    /// First patch in this blob.
    pub patch_begin: u32,
    /// Patches.
    pub patch_count: u32,
    /// 1 if this part carries the BLAS's quadrics (the part holding its root).
    pub has_quadrics: u32,
}

/// Fragment flag: the geometric normal is flipped.
pub const FRAG_FLIP: u32 = 1;
/// Fragment flag: per-vertex normals present.
pub const FRAG_NORMALS: u32 = 2;
/// Fragment flag: per-vertex uvs present.
pub const FRAG_UVS: u32 = 4;
/// Fragment flag: per-triangle face indices present.
pub const FRAG_FACES: u32 = 8;

/// A mesh fragment: the triangles of one mesh that a part's blocks hold, with just the
/// vertices they use.
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
#[repr(C)]
pub struct FragRec {
    /// Material index.
    pub material: u32,
    /// Light index of the source mesh's first triangle, or [`NONE`].
    pub light: u32,
    /// Alpha float texture, or [`NONE`].
    pub alpha: u32,
    /// `FRAG_*` flags.
    pub flags: u32,
    /// Vertices.
    pub n_verts: u32,
    /// Triangles.
    pub n_tris: u32,
    /// Positions in the f32 pool (3 per vertex).
    pub pos: u32,
    /// Normals in the f32 pool (3 per vertex), if flagged.
    pub nrm: u32,
    /// Uvs in the f32 pool (2 per vertex), if flagged.
    pub uv: u32,
    /// Vertex indices in the u32 pool (3 per triangle).
    pub idx: u32,
    /// Source-mesh triangle index per triangle, in the u32 pool.
    pub src: u32,
    /// BVH prim id per triangle, in the u32 pool.
    pub prim: u32,
    /// Face index per triangle in the i32 pool, if flagged.
    pub face: u32,
    /// Zero.
    pub reserved: u32,
}

/// Patch flag: normals present.
pub const PATCH_NORMALS: u32 = 1;
/// Patch flag: uvs present.
pub const PATCH_UVS: u32 = 2;
/// Patch flag: normal flipped.
pub const PATCH_FLIP: u32 = 4;

/// A bilinear patch with its attributes.
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
#[repr(C)]
pub struct PatchRec {
    /// Corners p00, p10, p01, p11.
    pub p: [f32; 12],
    /// Corner normals.
    pub n: [f32; 12],
    /// Corner uvs.
    pub uv: [f32; 8],
    /// `PATCH_*` flags.
    pub flags: u32,
    /// Face index.
    pub face_index: i32,
    /// Material.
    pub material: u32,
    /// Light or [`NONE`].
    pub light: u32,
    /// Alpha texture or [`NONE`].
    pub alpha: u32,
    /// Zero.
    pub reserved: [u32; 3],
}

/// An image, or a band of its rows.
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
#[repr(C)]
pub struct ImageRec {
    /// Image index in the manifest.
    pub image: u32,
    /// First row.
    pub y: u32,
    /// Rows.
    pub rows: u32,
    /// Channels.
    pub channels: u32,
    /// Width.
    pub width: u32,
    /// Zero.
    pub reserved: u32,
    /// First float in the pixel pool.
    pub offset: u64,
}

impl ImageRec {
    /// A band of rows.
    pub fn new(image: u32, y: u32, rows: u32, channels: u32, width: u32, offset: u64) -> ImageRec {
        ImageRec {
            image,
            y,
            rows,
            channels,
            width,
            reserved: 0,
            offset,
        }
    }
}
