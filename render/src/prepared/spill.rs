//! Built BLASes spilled to a temporary file as they are built and read back through a
//! read-only mapping, so that `prepare` holds the figures of every BLAS but the arrays
//! of none: filling a treelet touches only its pieces' pages, which are dropped from
//! the process again once it is written ([`WorldSource::release`]). The file is
//! unlinked from the start and goes when the process does.

use super::cut::GroupTree;
use super::view::{BlasFigures, BlasView, MeshView, WorldSource, group_tree};
use crate::builder::StreamedWorld;
use crate::geometry::Bounds;
use crate::geometry::bilinear::BilinearPatch;
use crate::geometry::quadric::Quadric;
use crate::world::{Blas, Instance, PrimAttrs, PrimMap, ShapePrim};
use bytemuck::Pod;
use memmap2::{Mmap, UncheckedAdvice};
use std::io::{BufWriter, Seek, Write};
use std::path::Path;
use std::sync::Mutex;

/// Arrays in the file start at multiples of this (the alignment of a triangle block).
const ALIGN: u64 = 64;

/// Why spilling failed.
#[derive(Debug, thiserror::Error)]
pub enum SpillError {
    /// The temporary file could not be made, written or mapped.
    #[error("spill file in {dir}: {source}")]
    Io {
        /// The directory it is in.
        dir: String,
        /// The error.
        #[source]
        source: std::io::Error,
    },
    /// The same BLAS number was spilled twice, or one was missing.
    #[error("BLAS {0} was spilled twice or not at all")]
    Numbering(u32),
}

/// Bytes `at..at + len` of the file.
#[derive(Clone, Copy, Debug, Default)]
struct Span {
    at: u64,
    len: u64,
}

/// A mesh's arrays in the file.
struct SpilledMesh {
    positions: Span,
    normals: Option<Span>,
    uvs: Option<Span>,
    indices: Span,
    face_indices: Option<Span>,
    source_tris: Option<Span>,
    flip_normal: bool,
    attrs: PrimAttrs,
}

/// A BLAS in the file: its small parts in memory, its arrays as spans.
struct SpilledBlas {
    figures: BlasFigures,
    /// Taken by the first [`WorldSource::group_tree`].
    tree: Mutex<Option<GroupTree>>,
    /// All its arrays: the bytes to release.
    all: Span,
    nodes: Span,
    blocks: Span,
    prim_map: PrimMap,
    meshes: Vec<SpilledMesh>,
    quadrics: Vec<ShapePrim<Quadric>>,
    patches: Vec<ShapePrim<BilinearPatch>>,
}

/// Writes built BLASes to the spill file.
pub struct SpillWriter {
    dir: String,
    out: BufWriter<std::fs::File>,
    at: u64,
    blases: Vec<Option<SpilledBlas>>,
}

impl SpillWriter {
    /// A writer of a new unlinked file in `dir`.
    pub fn new(dir: &Path) -> Result<SpillWriter, SpillError> {
        let d = dir.display().to_string();
        let file = tempfile::tempfile_in(dir).map_err(|source| SpillError::Io {
            dir: d.clone(),
            source,
        })?;
        let mut w = SpillWriter {
            dir: d,
            out: BufWriter::with_capacity(8 << 20, file),
            at: 0,
            blases: Vec::new(),
        };
        // Never an empty file (which cannot be mapped).
        w.put_bytes(b"rayfarm spill\n").map_err(|e| w.io(e))?;
        Ok(w)
    }

    fn io(&self, source: std::io::Error) -> SpillError {
        SpillError::Io {
            dir: self.dir.clone(),
            source,
        }
    }

    fn put_bytes(&mut self, bytes: &[u8]) -> std::io::Result<Span> {
        let pad = self.at.next_multiple_of(ALIGN) - self.at;
        self.out.write_all(&[0u8; ALIGN as usize][..pad as usize])?;
        self.at += pad;
        let span = Span {
            at: self.at,
            len: bytes.len() as u64,
        };
        self.out.write_all(bytes)?;
        self.at += bytes.len() as u64;
        Ok(span)
    }

    fn put<T: Pod>(&mut self, v: &[T]) -> std::io::Result<Span> {
        self.put_bytes(bytemuck::cast_slice(v))
    }

    fn put_opt<T: Pod>(&mut self, v: Option<&[T]>) -> std::io::Result<Option<Span>> {
        v.map(|v| self.put(v)).transpose()
    }

    /// Spill BLAS number `id` (its figures and groups are computed first) and drop it.
    pub fn spill(&mut self, id: u32, mut blas: Blas) -> Result<(), SpillError> {
        let spilled = self.write(&mut blas).map_err(|e| self.io(e))?;
        let i = id as usize;
        if self.blases.len() <= i {
            self.blases.resize_with(i + 1, || None);
        }
        if self.blases[i].replace(spilled).is_some() {
            return Err(SpillError::Numbering(id));
        }
        Ok(())
    }

    fn write(&mut self, blas: &mut Blas) -> std::io::Result<SpilledBlas> {
        let view = BlasView::of(blas);
        let tree = group_tree(&view);
        let start = self.at.next_multiple_of(ALIGN);
        let nodes = self.put(view.nodes)?;
        let blocks = self.put(view.blocks)?;
        let mut meshes = Vec::with_capacity(view.meshes.len());
        for m in &view.meshes {
            meshes.push(SpilledMesh {
                positions: self.put(m.positions)?,
                normals: self.put_opt(m.normals)?,
                uvs: self.put_opt(m.uvs)?,
                indices: self.put(m.indices)?,
                face_indices: self.put_opt(m.face_indices)?,
                source_tris: self.put_opt(m.source_tris)?,
                flip_normal: m.flip_normal,
                attrs: m.attrs.clone(),
            });
        }
        let prim_map = view.prim_map.clone();
        drop(view);
        Ok(SpilledBlas {
            figures: BlasFigures::of(blas),
            tree: Mutex::new(Some(tree)),
            all: Span {
                at: start,
                len: self.at - start,
            },
            nodes,
            blocks,
            prim_map,
            meshes,
            quadrics: std::mem::take(&mut blas.quadrics),
            patches: std::mem::take(&mut blas.patches),
        })
    }

    /// Bytes written so far.
    pub fn bytes(&self) -> u64 {
        self.at
    }

    /// Finish the file and map it: the world placed by `placed`.
    pub fn finish(self, placed: StreamedWorld) -> Result<SpilledWorld, SpillError> {
        let dir = self.dir.clone();
        let io = |source| SpillError::Io {
            dir: dir.clone(),
            source,
        };
        if self.blases.len() != placed.blases {
            return Err(SpillError::Numbering(self.blases.len() as u32));
        }
        let blases = self
            .blases
            .into_iter()
            .enumerate()
            .map(|(i, b)| b.ok_or(SpillError::Numbering(i as u32)))
            .collect::<Result<Vec<_>, _>>()?;
        let mut file = self.out.into_inner().map_err(|e| io(e.into_error()))?;
        file.flush().map_err(io)?;
        file.rewind().map_err(io)?;
        // SAFETY: the file is this process's own, unlinked and never written again.
        let map = unsafe { Mmap::map(&file) }.map_err(io)?;
        Ok(SpilledWorld {
            map,
            blases,
            instances: placed.instances,
            bounds: placed.bounds,
        })
    }
}

/// The scene's BLASes in the mapped spill file, as `prepare` reads them.
pub struct SpilledWorld {
    map: Mmap,
    blases: Vec<SpilledBlas>,
    instances: Vec<Instance>,
    bounds: Bounds,
}

impl SpilledWorld {
    fn slice<T: Pod>(&self, s: Span) -> &[T] {
        bytemuck::cast_slice(&self.map[s.at as usize..(s.at + s.len) as usize])
    }

    /// Bytes of the spill file.
    pub fn bytes(&self) -> u64 {
        self.map.len() as u64
    }
}

impl WorldSource for SpilledWorld {
    fn blas_count(&self) -> usize {
        self.blases.len()
    }

    fn figures(&self, b: u32) -> BlasFigures {
        self.blases[b as usize].figures.clone()
    }

    fn group_tree(&self, b: u32) -> GroupTree {
        let taken = self.blases[b as usize]
            .tree
            .lock()
            .map(|mut t| t.take())
            .unwrap_or(None);
        taken.unwrap_or_else(|| group_tree(&self.view(b)))
    }

    fn view(&self, b: u32) -> BlasView<'_> {
        let s = &self.blases[b as usize];
        BlasView {
            name: &s.figures.name,
            nodes: self.slice(s.nodes),
            blocks: self.slice(s.blocks),
            prim_map: &s.prim_map,
            meshes: s
                .meshes
                .iter()
                .map(|m| MeshView {
                    positions: self.slice(m.positions),
                    normals: m.normals.map(|x| self.slice(x)),
                    uvs: m.uvs.map(|x| self.slice(x)),
                    indices: self.slice(m.indices),
                    face_indices: m.face_indices.map(|x| self.slice(x)),
                    flip_normal: m.flip_normal,
                    attrs: &m.attrs,
                    source_tris: m.source_tris.map(|x| self.slice(x)),
                })
                .collect(),
            quadrics: &s.quadrics,
            patches: &s.patches,
        }
    }

    fn instances(&self) -> &[Instance] {
        &self.instances
    }

    fn bounds(&self) -> Bounds {
        self.bounds
    }

    fn release(&self, b: u32) {
        let Span { at, len } = self.blases[b as usize].all;
        // Whole pages around the BLAS's bytes (fault-around maps neighbours too).
        let page = 4096u64;
        let from = at / page * page;
        let to = (at + len).next_multiple_of(page).min(self.map.len() as u64);
        if to <= from {
            return;
        }
        // SAFETY: a shared read-only mapping of a file: dropping its pages only makes the
        // next read fault them in again from the page cache (or the file), unchanged.
        let _ = unsafe {
            self.map.unchecked_advise_range(
                UncheckedAdvice::DontNeed,
                from as usize,
                (to - from) as usize,
            )
        };
    }
}
