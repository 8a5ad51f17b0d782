//! Loading a prepared scene: fetch its blobs, validate them, and assemble the same scene
//! the renderer would have built from the scene file.

use super::blob::{Blob, BlobBytes, BlobError, BlobKind, SectionRange, section_in};
use super::sections::*;
use super::spec::*;
use super::write::QuadricEntry;
use crate::accel::{BvhNode, BvhRun, PartedBvh, TriBlock};
use crate::geometry::Bounds;
use crate::geometry::bilinear::BilinearPatch;
use crate::geometry::mesh::TriangleMesh;
use crate::imageio::Image;
use crate::light::LightSampler;
use crate::scene::Scene;
use crate::shared::Shared;
use crate::world::{Blas, BlasBvh, MeshPrim, PrimAttrs, PrimMap, ShapePrim, World};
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

/// A primitive's material, light and alpha texture as the blobs number them, resolved
/// once every image has arrived.
#[derive(Clone, Copy)]
struct RawAttrs {
    material: u32,
    light: u32,
    alpha: u32,
}

/// Where one part of a BLAS lies: in which loaded treelet, at which nodes and blocks of
/// the BLAS's numbering and of the treelet's sections.
#[derive(Clone, Copy)]
struct Run {
    view: usize,
    node_begin: u32,
    nodes_at: u32,
    node_count: u32,
    block_begin: u32,
    blocks_at: u32,
    block_count: u32,
}

impl Run {
    /// Whether `next` continues this run in the BLAS's numbering and in the same blob, so
    /// that both are one range of it.
    fn continued_by(&self, next: &Run) -> bool {
        next.view == self.view
            && next.node_begin == self.node_begin + self.node_count
            && next.nodes_at == self.nodes_at + self.node_count
            && (next.block_count == 0
                || self.block_count == 0
                || (next.block_begin == self.block_begin + self.block_count
                    && next.blocks_at == self.blocks_at + self.block_count))
    }
}

/// What the loader assembles for one BLAS: where its parts lie, and its primitives, all
/// pointing into the loaded treelets.
#[derive(Default)]
struct BlasParts {
    runs: Vec<Run>,
    meshes: Vec<(TriangleMesh, Shared<u32>, RawAttrs)>,
    table: Vec<(u32, u32, u32)>,
    quadrics: Vec<(crate::geometry::quadric::Quadric, RawAttrs)>,
    patches: Vec<(BilinearPatch, RawAttrs)>,
}

impl BlasParts {
    /// Take the parts of this BLAS that treelet `v` (`view`) holds (part `pi` is `r`).
    fn take(
        &mut self,
        v: usize,
        view: &TreeletView,
        pi: usize,
        r: &PartRec,
    ) -> Result<(), LoadError> {
        if r.node_count > 0 || r.block_count > 0 {
            self.runs.push(Run {
                view: v,
                node_begin: r.node_begin,
                nodes_at: r.nodes_at,
                node_count: r.node_count,
                block_begin: r.block_begin,
                blocks_at: r.blocks_at,
                block_count: r.block_count,
            });
        }
        for f in view.frags(r) {
            let mesh_id = self.meshes.len() as u32;
            for (k, &p) in view.frag_prims(f).iter().enumerate() {
                self.table.push((p, mesh_id, k as u32));
            }
            let (mesh, source_tris) = view.frag_mesh_shared(f)?;
            let a = RawAttrs {
                material: f.material,
                light: f.light,
                alpha: f.alpha,
            };
            self.meshes.push((mesh, source_tris, a));
        }
        for q in view.quadrics(pi) {
            let a = RawAttrs {
                material: q.material,
                light: q.light,
                alpha: q.alpha,
            };
            self.quadrics.push((q.shape.clone(), a));
        }
        for pr in view.patches(r) {
            let a = RawAttrs {
                material: pr.material,
                light: pr.light,
                alpha: pr.alpha,
            };
            self.patches.push((TreeletView::patch_shape(pr), a));
        }
        Ok(())
    }

    /// The BVH from the runs, merged where they are one range of one blob (the pieces of
    /// a BVH a treelet holds are stored one after another): ranges of the blobs, not
    /// copies.
    fn bvh(
        &mut self,
        views: &[TreeletView],
        name: &str,
        nodes: u32,
        blocks: u32,
    ) -> Result<PartedBvh, LoadError> {
        self.runs.sort_unstable_by_key(|r| r.node_begin);
        let mut merged: Vec<Run> = Vec::new();
        for r in self.runs.drain(..) {
            match merged.last_mut() {
                Some(last) if last.continued_by(&r) => {
                    if last.block_count == 0 {
                        (last.block_begin, last.blocks_at) = (r.block_begin, r.blocks_at);
                    }
                    last.node_count += r.node_count;
                    last.block_count += r.block_count;
                }
                _ => merged.push(r),
            }
        }
        let runs = merged
            .iter()
            .map(|r| {
                let view = &views[r.view];
                Ok(BvhRun {
                    nodes: view.shared(view.node_range(r.nodes_at, r.node_count))?,
                    node_base: r.node_begin,
                    blocks: view.shared(view.block_range(r.blocks_at, r.block_count))?,
                    block_base: r.block_begin,
                })
            })
            .collect::<Result<Vec<_>, LoadError>>()?;
        PartedBvh::new(runs, nodes, blocks)
            .map_err(|e| LoadError::Manifest(format!("BLAS '{name}': {e}")))
    }
}

/// Analytic shapes with their attributes resolved.
fn shape_prims<S>(
    shapes: Vec<(S, RawAttrs)>,
    attrs: &mut impl FnMut(RawAttrs) -> Result<PrimAttrs, LoadError>,
) -> Result<Vec<ShapePrim<S>>, LoadError> {
    shapes
        .into_iter()
        .map(|(shape, a)| {
            Ok(ShapePrim {
                shape,
                attrs: attrs(a)?,
            })
        })
        .collect()
}

/// Bytes of blobs that [`load_prepared`] fetches and checks at once at most (or one blob,
/// if larger), in parallel.
pub const LOAD_WINDOW_BYTES: u64 = 64 << 20;

/// Consecutive runs of `items` whose `bytes` add up to at most [`LOAD_WINDOW_BYTES`] (a
/// larger item alone).
fn windows<T>(items: &[T], bytes: impl Fn(&T) -> u64) -> Vec<&[T]> {
    let mut out = Vec::new();
    let (mut start, mut sum) = (0, 0u64);
    for (i, it) in items.iter().enumerate() {
        let b = bytes(it);
        if i > start && sum + b > LOAD_WINDOW_BYTES {
            out.push(&items[start..i]);
            (start, sum) = (i, 0);
        }
        sum += b;
    }
    if start < items.len() {
        out.push(&items[start..]);
    }
    out
}

/// Load the scene described by `m`, fetching blobs with `fetch(name)`.
///
/// The scene is held where the treelets hold it: each BLAS's BVH is traversed in place
/// in the blobs ([`PartedBvh`]) and its meshes read their arrays there ([`Shared`]),
/// so a scene whose blobs are mapped files costs their pages and little else (the
/// images, which are assembled from bands, and the tables from primitives to
/// fragments). Texture partitions are dropped once their bands are copied.
pub fn load_prepared(
    m: &Manifest,
    fetch: &(dyn Fn(&str) -> Result<BlobBytes, super::BlobIoError> + Sync),
) -> Result<Scene, LoadError> {
    let fetch_one = |name: &str| {
        fetch(name).map_err(|source| LoadError::Fetch {
            name: name.to_string(),
            source,
        })
    };
    let blas_sizes: Vec<(u32, u32)> = m.blases.iter().map(|b| (b.nodes, b.blocks)).collect();
    let n_materials = m.materials.len() as u32;
    // Which (treelet, part) pairs hold each BLAS, in treelet order: its primitives are
    // gathered one BLAS at a time once every treelet is open, so the table from which
    // its prim map is built exists for one BLAS at a time, not for the whole scene.
    let mut held: Vec<Vec<(usize, usize)>> = vec![Vec::new(); m.blases.len()];
    // Images arrive from the treelets they are copied into and from texture partitions;
    // every row must arrive.
    let mut images = ImageAssembly::new(m);
    let mut views: Vec<TreeletView> = Vec::with_capacity(m.treelets.len());
    for chunk in windows(&m.treelets, |t| t.bytes) {
        let opened: Vec<TreeletView> = chunk
            .par_iter()
            .map(|t| {
                let b = fetch_one(&t.blob)?;
                TreeletView::open(b, &t.blob, &blas_sizes, n_materials)
            })
            .collect::<Result<_, _>>()?;
        for (t, view) in chunk.iter().zip(opened) {
            if view.id() != t.id {
                return Err(inconsistent(
                    view.name(),
                    format!(
                        "is treelet {}, the manifest lists it as {}",
                        view.id(),
                        t.id
                    ),
                ));
            }
            let (recs, pixels) = view.images();
            images.add(view.name(), recs, pixels, &|_| true)?;
            // The pixels now live in the images; the treelet stays for its geometry.
            view.bytes.release(bytemuck::cast_slice(pixels));
            let v = views.len();
            for (pi, r) in view.parts().iter().enumerate() {
                held[r.blas as usize].push((v, pi));
            }
            views.push(view);
        }
    }
    for chunk in windows(&m.texture_partitions, |t| t.bytes) {
        let bufs: Vec<BlobBytes> = chunk
            .par_iter()
            .map(|t| fetch_one(&t.blob))
            .collect::<Result<_, _>>()?;
        for (t, b) in chunk.iter().zip(&bufs) {
            let p = Blob::parse(b.as_ref(), &t.blob, BlobKind::TexturePartition)?;
            images.add(
                p.name(),
                p.section(SEC_IMAGES)?,
                p.section(SEC_PIXELS)?,
                &|_| true,
            )?;
        }
    }
    let images: Vec<Arc<Image>> = images
        .finish(&|_| true)?
        .into_iter()
        .map(Arc::new)
        .collect();

    let mut resolver = Resolver::new(m, &images);
    let materials = resolver.materials()?;
    let lights = resolver.lights()?;
    let mut attrs = |a: RawAttrs| -> Result<PrimAttrs, LoadError> {
        Ok(PrimAttrs {
            material: a.material,
            light: opt(a.light),
            alpha: opt(a.alpha).map(|a| resolver.float(a)).transpose()?,
        })
    };
    let mut blases = Vec::with_capacity(m.blases.len());
    for (spec, held) in m.blases.iter().zip(&held) {
        let mut bp = BlasParts::default();
        for &(v, pi) in held {
            let view = &views[v];
            bp.take(v, view, pi, &view.parts()[pi])?;
        }
        if spec.root_node != 0 && spec.root_node != NONE {
            return Err(LoadError::Manifest(format!(
                "BLAS '{}': root node is {}, expected 0",
                spec.name, spec.root_node
            )));
        }
        let tris = bp.bvh(&views, &spec.name, spec.nodes, spec.blocks)?;
        bp.table.sort_unstable();
        let bounds = Bounds {
            min: spec.bounds[0],
            max: spec.bounds[1],
        };
        let meshes = bp
            .meshes
            .into_iter()
            .map(|(mesh, source_tris, a)| {
                Ok(MeshPrim {
                    mesh,
                    attrs: attrs(a)?,
                    source_tris: Some(source_tris),
                })
            })
            .collect::<Result<Vec<_>, LoadError>>()?;
        let quadrics = shape_prims(bp.quadrics, &mut attrs)?;
        let patches = shape_prims(bp.patches, &mut attrs)?;
        blases.push(Blas::from_parts(
            spec.name.clone(),
            BlasBvh::Parted(tris),
            meshes,
            PrimMap::from_table(bp.table),
            quadrics,
            patches,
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
    let mut a = ImageAssembly::new(m);
    for &(blob_name, recs, pixels) in sources {
        a.add(blob_name, recs, pixels, wanted)?;
    }
    a.finish(wanted)
}

/// A manifest's images as their bands arrive, blob by blob, so that a blob can be dropped
/// once its bands are copied.
pub(crate) struct ImageAssembly {
    images: Vec<Image>,
    rows_seen: Vec<Vec<bool>>,
}

impl ImageAssembly {
    /// No rows yet of the images of `m`.
    pub(crate) fn new(m: &Manifest) -> ImageAssembly {
        ImageAssembly {
            images: m
                .images
                .iter()
                .map(|s| Image {
                    width: s.width,
                    height: s.height,
                    channels: s.channels,
                    pixels: Vec::new(),
                })
                .collect(),
            rows_seen: m
                .images
                .iter()
                .map(|s| vec![false; s.height as usize])
                .collect(),
        }
    }

    /// Copy the bands of the images `wanted` selects that blob `blob_name` holds (its
    /// image records and pixel pool).
    pub(crate) fn add(
        &mut self,
        blob_name: &str,
        recs: &[ImageRec],
        pixels: &[f32],
        wanted: &dyn Fn(u32) -> bool,
    ) -> Result<(), LoadError> {
        let n_images = self.images.len();
        for r in recs {
            if !wanted(r.image) {
                continue;
            }
            let Some(img) = self.images.get_mut(r.image as usize) else {
                return Err(inconsistent(
                    blob_name,
                    format!("holds image {} of {n_images}", r.image),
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
                self.rows_seen[r.image as usize][y as usize] = true;
            }
        }
        Ok(())
    }

    /// The images, once every row of every wanted one has arrived.
    pub(crate) fn finish(self, wanted: &dyn Fn(u32) -> bool) -> Result<Vec<Image>, LoadError> {
        for (i, seen) in self.rows_seen.iter().enumerate() {
            if wanted(i as u32) && seen.iter().any(|&s| !s) {
                return Err(LoadError::Manifest(format!(
                    "image {i}: some rows are in no blob"
                )));
            }
        }
        Ok(self.images)
    }
}

/// A validated treelet whose sections are used in place: what a worker holding the
/// treelet traces against. Opening it checks both checksums, every range of every record
/// against its section and its BVH, and every vertex index against its fragment.
pub struct TreeletView {
    bytes: Arc<BlobBytes>,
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
            bytes: Arc::new(bytes),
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
            (*self.bytes).as_ref(),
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
        self.node_range(p.nodes_at, p.node_count)
    }

    /// A part's triangle blocks.
    pub fn blocks(&self, p: &PartRec) -> &[TriBlock] {
        self.block_range(p.blocks_at, p.block_count)
    }

    /// Nodes `at..at + n` of the node section (ranges of parts, checked when opened).
    fn node_range(&self, at: u32, n: u32) -> &[BvhNode] {
        &self.sec::<BvhNode>(SEC_NODES)[at as usize..(at + n) as usize]
    }

    /// Blocks `at..at + n` of the block section.
    fn block_range(&self, at: u32, n: u32) -> &[TriBlock] {
        &self.sec::<TriBlock>(SEC_BLOCKS)[at as usize..(at + n) as usize]
    }

    /// `items` (a range of one of this blob's sections) as an array that keeps the blob
    /// and points into it.
    pub fn shared<T: bytemuck::Pod>(&self, items: &[T]) -> Result<Shared<T>, LoadError> {
        Shared::in_blob(&self.bytes, items).map_err(|e| inconsistent(&self.name, e.to_string()))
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
        let r3 = |at: u32| -> Shared<Vec3> {
            bytemuck::cast_slice::<f32, Vec3>(&f32s[at as usize..at as usize + nv * 3])
                .to_vec()
                .into()
        };
        let mesh = TriangleMesh {
            positions: r3(f.pos),
            normals: (f.flags & FRAG_NORMALS != 0).then(|| r3(f.nrm)),
            uvs: (f.flags & FRAG_UVS != 0).then(|| {
                bytemuck::cast_slice::<f32, Vec2>(&f32s[f.uv as usize..f.uv as usize + nv * 2])
                    .to_vec()
                    .into()
            }),
            indices: u32s[f.idx as usize..f.idx as usize + nt * 3]
                .to_vec()
                .into(),
            face_indices: (f.flags & FRAG_FACES != 0)
                .then(|| i32s[f.face as usize..f.face as usize + nt].to_vec().into()),
            flip_normal: f.flags & FRAG_FLIP != 0,
        };
        (mesh, u32s[f.src as usize..f.src as usize + nt].to_vec())
    }

    /// A fragment as a mesh whose arrays are ranges of this blob (no copy), with its
    /// source-triangle indices: what a scene that keeps its treelets loaded holds.
    pub fn frag_mesh_shared(&self, f: &FragRec) -> Result<(TriangleMesh, Shared<u32>), LoadError> {
        let f32s: &[f32] = self.sec(SEC_F32);
        let u32s: &[u32] = self.sec(SEC_U32);
        let i32s: &[i32] = self.sec(SEC_I32);
        let (nv, nt) = (f.n_verts as usize, f.n_tris as usize);
        let r3 = |at: u32| -> Result<Shared<Vec3>, LoadError> {
            self.shared(bytemuck::cast_slice::<f32, Vec3>(
                &f32s[at as usize..at as usize + nv * 3],
            ))
        };
        let mesh = TriangleMesh {
            positions: r3(f.pos)?,
            normals: (f.flags & FRAG_NORMALS != 0)
                .then(|| r3(f.nrm))
                .transpose()?,
            uvs: (f.flags & FRAG_UVS != 0)
                .then(|| {
                    self.shared(bytemuck::cast_slice::<f32, Vec2>(
                        &f32s[f.uv as usize..f.uv as usize + nv * 2],
                    ))
                })
                .transpose()?,
            indices: self.shared(&u32s[f.idx as usize..f.idx as usize + nt * 3])?,
            face_indices: (f.flags & FRAG_FACES != 0)
                .then(|| self.shared(&i32s[f.face as usize..f.face as usize + nt]))
                .transpose()?,
            flip_normal: f.flags & FRAG_FLIP != 0,
        };
        Ok((
            mesh,
            self.shared(&u32s[f.src as usize..f.src as usize + nt])?,
        ))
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
                let [b0, bc] = super::cut::node_block_range(n);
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

#[cfg(test)]
mod tests {
    use super::{LOAD_WINDOW_BYTES, windows};

    #[test]
    fn load_windows_hold_at_most_their_bytes_or_one_larger_blob() {
        let w = LOAD_WINDOW_BYTES;
        let sizes = [w / 2, w / 2, w / 3, 3 * w, 1, w, w / 4];
        let runs = windows(&sizes, |&b| b);
        let lens: Vec<usize> = runs.iter().map(|r| r.len()).collect();
        assert_eq!(lens, vec![2, 1, 1, 1, 1, 1]);
        assert_eq!(runs.iter().map(|r| r.len()).sum::<usize>(), sizes.len());
        for r in &runs {
            assert!(r.len() == 1 || r.iter().sum::<u64>() <= w, "{r:?}");
        }
        assert!(windows(&[] as &[u64], |&b| b).is_empty());
    }
}
