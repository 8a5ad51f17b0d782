//! Loading a prepared scene: fetch its blobs, validate them, and assemble the same scene
//! the renderer would have built from the scene file.

use super::blob::{Blob, BlobError, BlobKind};
use super::records::*;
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
    #[error("blob '{name}': {msg}")]
    Fetch {
        /// Blob name.
        name: String,
        /// What the store said.
        msg: String,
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

fn vec3s(v: &[f32]) -> Vec<Vec3> {
    v.chunks_exact(3)
        .map(|c| Vec3::new(c[0], c[1], c[2]))
        .collect()
}

fn vec2s(v: &[f32]) -> Vec<Vec2> {
    v.chunks_exact(2).map(|c| Vec2::new(c[0], c[1])).collect()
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
pub fn load_prepared<B: AsRef<[u8]> + Send + Sync>(
    m: &Manifest,
    fetch: &(dyn Fn(&str) -> Result<B, String> + Sync),
) -> Result<Scene, LoadError> {
    let fetch_one = |name: &str| {
        fetch(name).map_err(|msg| LoadError::Fetch {
            name: name.to_string(),
            msg,
        })
    };
    let treelet_bufs: Vec<B> = m
        .treelets
        .par_iter()
        .map(|t| fetch_one(&t.blob))
        .collect::<Result<_, _>>()?;
    let part_bufs: Vec<B> = m
        .texture_partitions
        .par_iter()
        .map(|t| fetch_one(&t.blob))
        .collect::<Result<_, _>>()?;
    let treelets: Vec<Blob> = m
        .treelets
        .par_iter()
        .zip(&treelet_bufs)
        .map(|(t, b)| Blob::parse(b.as_ref(), &t.blob, BlobKind::Treelet))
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
    for blob in treelets.iter().chain(partitions.iter()) {
        let recs: &[ImageRec] = blob.section(SEC_IMAGES)?;
        let pixels: &[f32] = blob.section(SEC_PIXELS)?;
        for r in recs {
            let Some(img) = images.get_mut(r.image as usize) else {
                return Err(inconsistent(
                    blob.name(),
                    format!("holds image {} of {}", r.image, m.images.len()),
                ));
            };
            if r.width != img.width
                || r.channels != img.channels
                || r.y as u64 + r.rows as u64 > img.height as u64
            {
                return Err(inconsistent(
                    blob.name(),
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
                        blob.name(),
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
        if seen.iter().any(|&s| !s) {
            return Err(LoadError::Manifest(format!(
                "image {i}: some rows are in no blob"
            )));
        }
    }
    let images: Vec<Arc<Image>> = images.into_iter().map(Arc::new).collect();

    let mut resolver = Resolver::new(m, &images);
    let materials = resolver.materials()?;
    let lights = resolver.lights()?;
    let n_mat = materials.len() as u32;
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
    for blob in &treelets {
        let contents = decode_treelet(blob, m.blases.len(), n_mat)?;
        for part in contents.parts {
            let bp = &mut parts[part.rec.blas as usize];
            let r = &part.rec;
            let name = blob.name();
            let dst = bp
                .nodes
                .get_mut(r.node_begin as usize..r.node_begin as usize + r.node_count as usize)
                .ok_or_else(|| inconsistent(name, "a part's node range lies outside its BLAS"))?;
            dst.copy_from_slice(&part.nodes);
            bp.filled_nodes += part.nodes.len();
            let dst = bp
                .blocks
                .get_mut(r.block_begin as usize..r.block_begin as usize + r.block_count as usize)
                .ok_or_else(|| inconsistent(name, "a part's block range lies outside its BLAS"))?;
            dst.copy_from_slice(&part.blocks);
            bp.filled_blocks += part.blocks.len();
            for f in part.frags {
                let mesh_id = bp.meshes.len() as u32;
                for (k, &p) in f.prims.iter().enumerate() {
                    bp.table.push((p, mesh_id, k as u32));
                }
                bp.meshes.push(MeshPrim {
                    mesh: f.mesh,
                    attrs: attrs(f.rec.material, f.rec.light, f.rec.alpha, &mut resolver)?,
                    source_tris: Some(f.source_tris),
                });
            }
            for q in part.quadrics {
                let a = attrs(q.material, q.light, q.alpha, &mut resolver)?;
                bp.quadrics.push(ShapePrim {
                    shape: q.shape,
                    attrs: a,
                });
            }
            for (shape, pr) in part.patches {
                let a = attrs(pr.material, pr.light, pr.alpha, &mut resolver)?;
                bp.patches.push(ShapePrim { shape, attrs: a });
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
            PrimMap::Table(bp.table),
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

/// A mesh fragment decoded from a treelet.
pub struct LoadedFrag {
    /// Its record.
    pub rec: FragRec,
    /// The triangles and vertices.
    pub mesh: TriangleMesh,
    /// Index of each triangle in its source mesh.
    pub source_tris: Vec<u32>,
    /// BVH triangle id of each triangle.
    pub prims: Vec<u32>,
}

/// One part of a treelet, decoded.
pub struct LoadedPart {
    /// Its record.
    pub rec: PartRec,
    /// Its nodes (in the BVH's numbering, starting at `rec.node_begin`).
    pub nodes: Vec<BvhNode>,
    /// Its triangle blocks.
    pub blocks: Vec<TriBlock>,
    /// Its mesh fragments.
    pub frags: Vec<LoadedFrag>,
    /// Its quadrics (parts holding a BVH root).
    pub quadrics: Vec<QuadricEntry>,
    /// Its patches, with their records (for attributes).
    pub patches: Vec<(BilinearPatch, PatchRec)>,
}

/// A treelet's geometry, decoded and checked: what a worker holding it traces against.
pub struct TreeletContents {
    /// Its parts.
    pub parts: Vec<LoadedPart>,
}

/// Decode a validated treelet blob: every range is checked against its section, every
/// index against what it indexes (`n_blas` BVHs, `n_materials` materials).
pub fn decode_treelet(
    blob: &Blob,
    n_blas: usize,
    n_materials: u32,
) -> Result<TreeletContents, LoadError> {
    let name = blob.name();
    let recs: &[PartRec] = blob.section(SEC_PARTS)?;
    let nodes: &[BvhNode] = blob.section(SEC_NODES)?;
    let blocks: &[TriBlock] = blob.section(SEC_BLOCKS)?;
    let frags: &[FragRec] = blob.section(SEC_FRAGS)?;
    let f32s: &[f32] = blob.section(SEC_F32)?;
    let u32s: &[u32] = blob.section(SEC_U32)?;
    let i32s: &[i32] = blob.section(SEC_I32)?;
    let patches: &[PatchRec] = blob.section(SEC_PATCHES)?;
    let qjson: &[u8] = blob.section(SEC_QUADRICS_JSON)?;
    let mut quadrics: Vec<Vec<QuadricEntry>> = if qjson.is_empty() {
        vec![]
    } else {
        serde_json::from_slice(qjson)
            .map_err(|e| inconsistent(name, format!("quadric table: {e}")))?
    };
    let check_mat = |m: u32| {
        if m >= n_materials {
            Err(inconsistent(name, format!("material {m} of {n_materials}")))
        } else {
            Ok(())
        }
    };
    let mut out = Vec::with_capacity(recs.len());
    for (pi, r) in recs.iter().enumerate() {
        if r.blas as usize >= n_blas {
            return Err(inconsistent(
                name,
                format!("part {pi} names BLAS {} of {n_blas}", r.blas),
            ));
        }
        let part_nodes = get(nodes, r.nodes_at, r.node_count, name, "nodes")?.to_vec();
        let part_blocks = get(blocks, r.blocks_at, r.block_count, name, "blocks")?.to_vec();
        let mut part_frags = Vec::with_capacity(r.frag_count as usize);
        for f in get(frags, r.frag_begin, r.frag_count, name, "fragments")? {
            check_mat(f.material)?;
            let nv = f.n_verts;
            let nt = f.n_tris;
            let positions = vec3s(get(f32s, f.pos, nv * 3, name, "positions")?);
            let normals = if f.flags & FRAG_NORMALS != 0 {
                Some(vec3s(get(f32s, f.nrm, nv * 3, name, "normals")?))
            } else {
                None
            };
            let uvs = if f.flags & FRAG_UVS != 0 {
                Some(vec2s(get(f32s, f.uv, nv * 2, name, "uvs")?))
            } else {
                None
            };
            let indices = get(u32s, f.idx, nt * 3, name, "indices")?.to_vec();
            if indices.iter().any(|&i| i >= nv) {
                return Err(inconsistent(
                    name,
                    "a fragment's vertex index is out of range",
                ));
            }
            let source_tris = get(u32s, f.src, nt, name, "source triangles")?.to_vec();
            let prims = get(u32s, f.prim, nt, name, "prims")?.to_vec();
            let face_indices = if f.flags & FRAG_FACES != 0 {
                Some(get(i32s, f.face, nt, name, "face indices")?.to_vec())
            } else {
                None
            };
            part_frags.push(LoadedFrag {
                rec: *f,
                mesh: TriangleMesh {
                    positions,
                    normals,
                    uvs,
                    indices,
                    face_indices,
                    flip_normal: f.flags & FRAG_FLIP != 0,
                },
                source_tris,
                prims,
            });
        }
        let part_quadrics = if r.has_quadrics != 0 {
            quadrics.get_mut(pi).map(std::mem::take).unwrap_or_default()
        } else {
            vec![]
        };
        for q in &part_quadrics {
            check_mat(q.material)?;
        }
        let mut part_patches = Vec::with_capacity(r.patch_count as usize);
        for pr in get(patches, r.patch_begin, r.patch_count, name, "patches")? {
            check_mat(pr.material)?;
            let v3 = |a: &[f32], k: usize| Vec3::new(a[k * 3], a[k * 3 + 1], a[k * 3 + 2]);
            let shape = BilinearPatch {
                p: [0, 1, 2, 3].map(|k| v3(&pr.p, k)),
                n: (pr.flags & PATCH_NORMALS != 0).then(|| [0, 1, 2, 3].map(|k| v3(&pr.n, k))),
                uv: (pr.flags & PATCH_UVS != 0)
                    .then(|| [0, 1, 2, 3].map(|k| Vec2::new(pr.uv[k * 2], pr.uv[k * 2 + 1]))),
                flip: pr.flags & PATCH_FLIP != 0,
                face_index: pr.face_index,
            };
            part_patches.push((shape, *pr));
        }
        out.push(LoadedPart {
            rec: *r,
            nodes: part_nodes,
            blocks: part_blocks,
            frags: part_frags,
            quadrics: part_quadrics,
            patches: part_patches,
        });
    }
    Ok(TreeletContents { parts: out })
}
