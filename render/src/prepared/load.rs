//! Loading a prepared scene: fetch its blobs, validate them, and assemble the same scene
//! the renderer would have built from the scene file.

use super::blob::{Blob, BlobBytes, BlobError, BlobKind, SectionRange, section_in};
use super::sections::*;
use super::spec::*;
use super::write::QuadricEntry;
use crate::accel::{BvhNode, TriBlock, TriBvh};
use crate::geometry::Bounds;
use crate::geometry::bilinear::BilinearPatch;
use crate::geometry::mesh::TriangleMesh;
use crate::imageio::Image;
use crate::light::LightSampler;
use crate::scene::Scene;
use crate::world::{Blas, MeshPrim, PrimAttrs, PrimMap, ShapePrim, World};
use glam::{Vec2, Vec3};
use rayon::prelude::*;
use std::sync::Arc;

/// Why a prepared scene could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// The manifest is not one this build understands.
    #[error("manifest: {0}")]
    Manifest(String),
    /// A blob could not be fetched.
    #[error("blob '{name}': {source}")]
    Fetch {
        /// Blob name.
        name: String,
        /// What the store said.
        #[source]
        source: super::BlobIoError,
    },
    /// A blob is corrupt or malformed.
    #[error(transparent)]
    Blob(#[from] BlobError),
    /// The blobs do not fit the manifest or each other.
    #[error("blob '{name}': {msg}")]
    Inconsistent {
        /// Blob name.
        name: String,
        /// What does not fit.
        msg: String,
    },
    /// The manifest's tables do not resolve.
    #[error(transparent)]
    Spec(#[from] SpecError),
}

fn inconsistent(name: &str, msg: impl Into<String>) -> LoadError {
    LoadError::Inconsistent {
        name: name.to_string(),
        msg: msg.into(),
    }
}

/// Parse and check a manifest's JSON.
pub fn parse_manifest(json: &[u8], name: &str) -> Result<Manifest, LoadError> {
    let m: Manifest =
        serde_json::from_slice(json).map_err(|e| LoadError::Manifest(format!("{name}: {e}")))?;
    if m.format != MANIFEST_FORMAT {
        return Err(LoadError::Manifest(format!(
            "{name}: format \"{}\" is not \"{MANIFEST_FORMAT}\"",
            m.format
        )));
    }
    if m.version != MANIFEST_VERSION {
        return Err(LoadError::Manifest(format!(
            "{name}: version {} (this build reads {MANIFEST_VERSION})",
            m.version
        )));
    }
    Ok(m)
}

fn get<'a, T>(v: &'a [T], at: u32, n: u32, blob: &str, what: &str) -> Result<&'a [T], LoadError> {
    let (s, e) = (at as usize, at as usize + n as usize);
    v.get(s..e).ok_or_else(|| {
        inconsistent(
            blob,
            format!("{what} [{s}, {e}) lies outside its section ({})", v.len()),
        )
    })
}

fn opt(v: u32) -> Option<u32> {
    if v == NONE { None } else { Some(v) }
}

/// What the loader assembles for one BLAS.
struct BlasParts {
    nodes: Vec<BvhNode>,
    blocks: Vec<TriBlock>,
    filled_nodes: usize,
    filled_blocks: usize,
    meshes: Vec<MeshPrim>,
    table: Vec<(u32, u32, u32)>,
    quadrics: Vec<ShapePrim<crate::geometry::quadric::Quadric>>,
    patches: Vec<ShapePrim<BilinearPatch>>,
}

/// Load the scene described by `m`, fetching blobs with `fetch(name)` (in parallel).
pub fn load_prepared<B: AsRef<[u8]> + Send + Sync + 'static>(
    m: &Manifest,
    fetch: &(dyn Fn(&str) -> Result<B, super::BlobIoError> + Sync),
) -> Result<Scene, LoadError> {
    let fetch_one = |name: &str| {
        fetch(name).map_err(|source| LoadError::Fetch {
            name: name.to_string(),
            source,
        })
    };
    let blas_sizes: Vec<(u32, u32)> = m.blases.iter().map(|b| (b.nodes, b.blocks)).collect();
    let n_materials = m.materials.len() as u32;
    let treelets: Vec<TreeletView> = m
        .treelets
        .par_iter()
        .map(|t| {
            let b = fetch_one(&t.blob)?;
            TreeletView::open(
                BlobBytes::Owned(Box::new(b)),
                &t.blob,
                &blas_sizes,
                n_materials,
            )
        })
        .collect::<Result<_, _>>()?;
    let part_bufs: Vec<B> = m
        .texture_partitions
        .par_iter()
        .map(|t| fetch_one(&t.blob))
        .collect::<Result<_, _>>()?;
    let partitions: Vec<Blob> = m
        .texture_partitions
        .par_iter()
        .zip(&part_bufs)
        .map(|(t, b)| Blob::parse(b.as_ref(), &t.blob, BlobKind::TexturePartition))
        .collect::<Result<_, _>>()?;
    for (t, b) in m.treelets.iter().zip(&treelets) {
        if b.id() != t.id {
            return Err(inconsistent(
                b.name(),
                format!("is treelet {}, the manifest lists it as {}", b.id(), t.id),
            ));
        }
    }

    // Images: from copies or partition tiles; every row must arrive.
    let mut sources: Vec<(&str, &[ImageRec], &[f32])> = Vec::new();
    for t in &treelets {
        let (recs, pixels) = t.images();
        sources.push((t.name(), recs, pixels));
    }
    for p in &partitions {
        sources.push((p.name(), p.section(SEC_IMAGES)?, p.section(SEC_PIXELS)?));
    }
    let images = assemble_images(m, &sources, &|_| true)?;
    let images: Vec<Arc<Image>> = images.into_iter().map(Arc::new).collect();

    let mut resolver = Resolver::new(m, &images);
    let materials = resolver.materials()?;
    let lights = resolver.lights()?;
    let attrs = |material: u32,
                 light: u32,
                 alpha: u32,
                 resolver: &mut Resolver|
     -> Result<PrimAttrs, LoadError> {
        Ok(PrimAttrs {
            material,
            light: opt(light),
            alpha: opt(alpha).map(|a| resolver.float(a)).transpose()?,
        })
    };

    // BLASes from the treelets' parts.
    let mut parts: Vec<BlasParts> = m
        .blases
        .iter()
        .map(|b| BlasParts {
            nodes: vec![BvhNode::default(); b.nodes as usize],
            blocks: vec![TriBlock::default(); b.blocks as usize],
            filled_nodes: 0,
            filled_blocks: 0,
            meshes: Vec::new(),
            table: Vec::new(),
            quadrics: Vec::new(),
            patches: Vec::new(),
        })
        .collect();
    for view in &treelets {
        for (pi, r) in view.parts().iter().enumerate() {
            let bp = &mut parts[r.blas as usize];
            let nodes = view.nodes(r);
            bp.nodes[r.node_begin as usize..r.node_begin as usize + nodes.len()]
                .copy_from_slice(nodes);
            bp.filled_nodes += nodes.len();
            let blocks = view.blocks(r);
            bp.blocks[r.block_begin as usize..r.block_begin as usize + blocks.len()]
                .copy_from_slice(blocks);
            bp.filled_blocks += blocks.len();
            for f in view.frags(r) {
                let mesh_id = bp.meshes.len() as u32;
                for (k, &p) in view.frag_prims(f).iter().enumerate() {
                    bp.table.push((p, mesh_id, k as u32));
                }
                let (mesh, source_tris) = view.frag_mesh(f);
                bp.meshes.push(MeshPrim {
                    mesh,
                    attrs: attrs(f.material, f.light, f.alpha, &mut resolver)?,
                    source_tris: Some(source_tris),
                });
            }
            for q in view.quadrics(pi) {
                let a = attrs(q.material, q.light, q.alpha, &mut resolver)?;
                bp.quadrics.push(ShapePrim {
                    shape: q.shape.clone(),
                    attrs: a,
                });
            }
            for pr in view.patches(r) {
                let a = attrs(pr.material, pr.light, pr.alpha, &mut resolver)?;
                bp.patches.push(ShapePrim {
                    shape: TreeletView::patch_shape(pr),
                    attrs: a,
                });
            }
        }
    }
    let mut blases = Vec::with_capacity(parts.len());
    for (spec, mut bp) in m.blases.iter().zip(parts) {
        if bp.filled_nodes != bp.nodes.len() || bp.filled_blocks != bp.blocks.len() {
            return Err(LoadError::Manifest(format!(
                "BLAS '{}': the treelets hold {} of {} nodes and {} of {} blocks",
                spec.name,
                bp.filled_nodes,
                bp.nodes.len(),
                bp.filled_blocks,
                bp.blocks.len()
            )));
        }
        if spec.root_node != 0 && spec.root_node != NONE {
            return Err(LoadError::Manifest(format!(
                "BLAS '{}': root node is {}, expected 0",
                spec.name, spec.root_node
            )));
        }
        let tris = TriBvh::from_parts(bp.nodes, bp.blocks)
            .map_err(|e| LoadError::Manifest(format!("BLAS '{}': {e}", spec.name)))?;
        bp.table.sort_unstable();
        let bounds = Bounds {
            min: spec.bounds[0],
            max: spec.bounds[1],
        };
        blases.push(Blas::from_parts(
            spec.name.clone(),
            tris,
            bp.meshes,
            PrimMap::from_table(bp.table),
            bp.quadrics,
            bp.patches,
            bounds,
        ));
    }
    let instances = m
        .instances
        .iter()
        .map(|i| {
            if i.blas as usize >= blases.len() {
                Err(LoadError::Manifest(format!(
                    "instance of BLAS {} of {}",
                    i.blas,
                    blases.len()
                )))
            } else {
                Ok((i.blas, i.world_from_object))
            }
        })
        .collect::<Result<Vec<_>, _>>()?;
    let world = World::from_blases(blases, instances);
    let (center, radius) = world.bounds.bounding_sphere();
    let infinite_lights = lights
        .iter()
        .enumerate()
        .filter(|(_, l)| l.is_infinite())
        .map(|(i, _)| i as u32)
        .collect();
    let light_sampler = LightSampler::new(&lights, radius.max(1e-3));
    Ok(Scene {
        camera: m.camera.camera(),
        camera_spec: m.camera.clone(),
        film: film_from_spec(&m.film),
        settings: m.settings.clone(),
        world,
        materials,
        lights,
        light_sampler,
        infinite_lights,
        center,
        radius,
    })
}

/// Assemble the images of `m` that `wanted` selects from the bands that `sources` (blob
/// name, image records, pixel pool) hold; every row of a wanted image must arrive. Images
/// not wanted are returned without pixels.
pub(crate) fn assemble_images(
    m: &Manifest,
    sources: &[(&str, &[ImageRec], &[f32])],
    wanted: &dyn Fn(u32) -> bool,
) -> Result<Vec<Image>, LoadError> {
    let mut images: Vec<Image> = m
        .images
        .iter()
        .map(|s| Image {
            width: s.width,
            height: s.height,
            channels: s.channels,
            pixels: Vec::new(),
        })
        .collect();
    let mut rows_seen: Vec<Vec<bool>> = m
        .images
        .iter()
        .map(|s| vec![false; s.height as usize])
        .collect();
    for &(blob_name, recs, pixels) in sources {
        for r in recs {
            if !wanted(r.image) {
                continue;
            }
            let Some(img) = images.get_mut(r.image as usize) else {
                return Err(inconsistent(
                    blob_name,
                    format!("holds image {} of {}", r.image, m.images.len()),
                ));
            };
            if r.width != img.width
                || r.channels != img.channels
                || r.y as u64 + r.rows as u64 > img.height as u64
            {
                return Err(inconsistent(
                    blob_name,
                    format!("image {} has a band that does not fit its size", r.image),
                ));
            }
            let stride = (img.width * img.channels) as usize;
            if img.pixels.is_empty() {
                img.pixels = vec![0.0; stride * img.height as usize];
            }
            let n = stride * r.rows as usize;
            let src = pixels
                .get(r.offset as usize..r.offset as usize + n)
                .ok_or_else(|| {
                    inconsistent(
                        blob_name,
                        format!("pixels of image {} lie outside the pool", r.image),
                    )
                })?;
            img.pixels[r.y as usize * stride..r.y as usize * stride + n].copy_from_slice(src);
            for y in r.y..r.y + r.rows {
                rows_seen[r.image as usize][y as usize] = true;
            }
        }
    }
    for (i, seen) in rows_seen.iter().enumerate() {
        if wanted(i as u32) && seen.iter().any(|&s| !s) {
            return Err(LoadError::Manifest(format!(
                "image {i}: some rows are in no blob"
            )));
        }
    }
    Ok(images)
}

/// A validated treelet whose sections are used in place: what a worker holding the
/// treelet traces against. Opening it checks both checksums, every range of every record
/// against its section and its BVH, and every vertex index against its fragment.
pub struct TreeletView {
    bytes: BlobBytes,
    name: String,
    id: u32,
    ranges: Vec<SectionRange>,
    quadrics: Vec<Vec<QuadricEntry>>,
}

impl TreeletView {
    /// Validate `bytes` as treelet `name` of a scene whose BVHs have `blas_sizes`
    /// (nodes, blocks) and which has `n_materials` materials.
    pub fn open(
        bytes: BlobBytes,
        name: &str,
        blas_sizes: &[(u32, u32)],
        n_materials: u32,
    ) -> Result<TreeletView, LoadError> {
        let (id, ranges) = {
            let blob = Blob::parse(bytes.as_ref(), name, BlobKind::Treelet)?;
            (blob.id(), blob.ranges())
        };
        let mut v = TreeletView {
            bytes,
            name: name.to_string(),
            id,
            ranges,
            quadrics: Vec::new(),
        };
        let qjson: &[u8] = v.section(SEC_QUADRICS_JSON)?;
        if !qjson.is_empty() {
            v.quadrics = serde_json::from_slice(qjson)
                .map_err(|e| inconsistent(name, format!("quadric table: {e}")))?;
        }
        v.check(blas_sizes, n_materials)?;
        Ok(v)
    }

    fn section<T: bytemuck::Pod>(&self, kind: u32) -> Result<&[T], LoadError> {
        Ok(section_in(
            self.bytes.as_ref(),
            &self.ranges,
            kind,
            &self.name,
        )?)
    }

    fn sec<T: bytemuck::Pod>(&self, kind: u32) -> &[T] {
        // Element sizes and bounds were checked when the view was opened.
        self.section(kind).unwrap_or(&[])
    }

    /// The treelet's id (from its header).
    pub fn id(&self) -> u32 {
        self.id
    }

    /// The blob's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Its parts.
    pub fn parts(&self) -> &[PartRec] {
        self.sec(SEC_PARTS)
    }

    /// A part's nodes (the BVH's nodes `rec.node_begin..` in its numbering).
    pub fn nodes(&self, p: &PartRec) -> &[BvhNode] {
        &self.sec::<BvhNode>(SEC_NODES)[p.nodes_at as usize..(p.nodes_at + p.node_count) as usize]
    }

    /// A part's triangle blocks.
    pub fn blocks(&self, p: &PartRec) -> &[TriBlock] {
        &self.sec::<TriBlock>(SEC_BLOCKS)
            [p.blocks_at as usize..(p.blocks_at + p.block_count) as usize]
    }

    /// A part's mesh fragments.
    pub fn frags(&self, p: &PartRec) -> &[FragRec] {
        &self.sec::<FragRec>(SEC_FRAGS)
            [p.frag_begin as usize..(p.frag_begin + p.frag_count) as usize]
    }

    /// A part's quadrics (parts that hold a BVH's root).
    pub fn quadrics(&self, part_index: usize) -> &[QuadricEntry] {
        match self.parts().get(part_index) {
            Some(p) if p.has_quadrics != 0 => self
                .quadrics
                .get(part_index)
                .map(|q| q.as_slice())
                .unwrap_or(&[]),
            _ => &[],
        }
    }

    /// A part's patches.
    pub fn patches(&self, p: &PartRec) -> &[PatchRec] {
        &self.sec::<PatchRec>(SEC_PATCHES)
            [p.patch_begin as usize..(p.patch_begin + p.patch_count) as usize]
    }

    /// Images copied into this treelet, with the pixel pool.
    pub fn images(&self) -> (&[ImageRec], &[f32]) {
        (self.sec(SEC_IMAGES), self.sec(SEC_PIXELS))
    }

    /// A fragment's BVH triangle ids.
    pub fn frag_prims(&self, f: &FragRec) -> &[u32] {
        &self.sec::<u32>(SEC_U32)[f.prim as usize..(f.prim + f.n_tris) as usize]
    }

    /// A fragment as a mesh (copied), with its source-triangle indices.
    pub fn frag_mesh(&self, f: &FragRec) -> (TriangleMesh, Vec<u32>) {
        let f32s: &[f32] = self.sec(SEC_F32);
        let u32s: &[u32] = self.sec(SEC_U32);
        let i32s: &[i32] = self.sec(SEC_I32);
        let (nv, nt) = (f.n_verts as usize, f.n_tris as usize);
        let r3 = |at: u32| -> Vec<Vec3> {
            bytemuck::cast_slice::<f32, Vec3>(&f32s[at as usize..at as usize + nv * 3]).to_vec()
        };
        let mesh = TriangleMesh {
            positions: r3(f.pos),
            normals: (f.flags & FRAG_NORMALS != 0).then(|| r3(f.nrm)),
            uvs: (f.flags & FRAG_UVS != 0).then(|| {
                bytemuck::cast_slice::<f32, Vec2>(&f32s[f.uv as usize..f.uv as usize + nv * 2])
                    .to_vec()
            }),
            indices: u32s[f.idx as usize..f.idx as usize + nt * 3].to_vec(),
            face_indices: (f.flags & FRAG_FACES != 0)
                .then(|| i32s[f.face as usize..f.face as usize + nt].to_vec()),
            flip_normal: f.flags & FRAG_FLIP != 0,
        };
        (mesh, u32s[f.src as usize..f.src as usize + nt].to_vec())
    }

    /// A patch record as a shape.
    pub fn patch_shape(pr: &PatchRec) -> BilinearPatch {
        let v3 = |a: &[f32], k: usize| Vec3::new(a[k * 3], a[k * 3 + 1], a[k * 3 + 2]);
        BilinearPatch {
            p: [0, 1, 2, 3].map(|k| v3(&pr.p, k)),
            n: (pr.flags & PATCH_NORMALS != 0).then(|| [0, 1, 2, 3].map(|k| v3(&pr.n, k))),
            uv: (pr.flags & PATCH_UVS != 0)
                .then(|| [0, 1, 2, 3].map(|k| Vec2::new(pr.uv[k * 2], pr.uv[k * 2 + 1]))),
            flip: pr.flags & PATCH_FLIP != 0,
            face_index: pr.face_index,
        }
    }

    fn check(&self, blas_sizes: &[(u32, u32)], n_materials: u32) -> Result<(), LoadError> {
        let name = self.name.as_str();
        let parts: &[PartRec] = self.section(SEC_PARTS)?;
        let nodes: &[BvhNode] = self.section(SEC_NODES)?;
        let blocks: &[TriBlock] = self.section(SEC_BLOCKS)?;
        let frags: &[FragRec] = self.section(SEC_FRAGS)?;
        let f32s: &[f32] = self.section(SEC_F32)?;
        let u32s: &[u32] = self.section(SEC_U32)?;
        let i32s: &[i32] = self.section(SEC_I32)?;
        let patches: &[PatchRec] = self.section(SEC_PATCHES)?;
        let mat = |m: u32| {
            if m < n_materials {
                Ok(())
            } else {
                Err(inconsistent(name, format!("material {m} of {n_materials}")))
            }
        };
        for (pi, p) in parts.iter().enumerate() {
            let Some(&(bn, bb)) = blas_sizes.get(p.blas as usize) else {
                return Err(inconsistent(
                    name,
                    format!("part {pi} names BLAS {} of {}", p.blas, blas_sizes.len()),
                ));
            };
            get(nodes, p.nodes_at, p.node_count, name, "nodes")?;
            get(blocks, p.blocks_at, p.block_count, name, "blocks")?;
            if p.node_begin as u64 + p.node_count as u64 > bn as u64
                || p.block_begin as u64 + p.block_count as u64 > bb as u64
            {
                return Err(inconsistent(
                    name,
                    format!("part {pi}: node or block range outside its BLAS"),
                ));
            }
            for n in &nodes[p.nodes_at as usize..(p.nodes_at + p.node_count) as usize] {
                let children = n.imask.count_ones();
                let (b0, bc) = super::cut::node_block_range(n);
                if n.child_base as u64 + children as u64 > bn as u64
                    || (bc > 0
                        && (b0 < p.block_begin
                            || b0 as u64 + bc as u64 > p.block_begin as u64 + p.block_count as u64))
                {
                    return Err(inconsistent(
                        name,
                        format!("part {pi}: a node's children or triangle blocks are out of range"),
                    ));
                }
            }
            for f in get(frags, p.frag_begin, p.frag_count, name, "fragments")? {
                mat(f.material)?;
                let (nv, nt) = (f.n_verts, f.n_tris);
                get(f32s, f.pos, nv * 3, name, "positions")?;
                if f.flags & FRAG_NORMALS != 0 {
                    get(f32s, f.nrm, nv * 3, name, "normals")?;
                }
                if f.flags & FRAG_UVS != 0 {
                    get(f32s, f.uv, nv * 2, name, "uvs")?;
                }
                if get(u32s, f.idx, nt * 3, name, "indices")?
                    .iter()
                    .any(|&i| i >= nv)
                {
                    return Err(inconsistent(
                        name,
                        "a fragment's vertex index is out of range",
                    ));
                }
                get(u32s, f.src, nt, name, "source triangles")?;
                get(u32s, f.prim, nt, name, "prims")?;
                if f.flags & FRAG_FACES != 0 {
                    get(i32s, f.face, nt, name, "face indices")?;
                }
            }
            for pr in get(patches, p.patch_begin, p.patch_count, name, "patches")? {
                mat(pr.material)?;
            }
            if p.has_quadrics != 0 {
                for q in self.quadrics.get(pi).map(|q| q.as_slice()).unwrap_or(&[]) {
                    mat(q.material)?;
                }
            }
        }
        let (recs, pixels) = (
            self.section::<ImageRec>(SEC_IMAGES)?,
            self.section::<f32>(SEC_PIXELS)?,
        );
        for r in recs {
            let n = r.width as u64 * r.channels as u64 * r.rows as u64;
            if r.offset
                .checked_add(n)
                .is_none_or(|e| e > pixels.len() as u64)
            {
                return Err(inconsistent(
                    name,
                    format!("pixels of image {} lie outside the pool", r.image),
                ));
            }
        }
        Ok(())
    }
}
