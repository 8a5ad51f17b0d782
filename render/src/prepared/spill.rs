//! Built BLASes spilled to a temporary file as they are built and read back through a
//! read-only mapping, so that `prepare` holds the figures of every BLAS but the arrays
//! of none, nor their group trees (written beside the arrays): filling a treelet
//! touches only its pieces' pages, which are dropped from the process again once it is
//! written ([`WorldSource::release`]). The cut's renumbering of every node and block is
//! spilled the same way (`Tables`). The files are unlinked from the start and go when
//! the process does.

use super::cut::GroupTree;
use super::view::{BlasFigures, BlasView, MeshView, WorldSource, group_tree};
use crate::builder::StreamedWorld;
use crate::geometry::Bounds;
use crate::geometry::bilinear::BilinearPatch;
use crate::geometry::quadric::Quadric;
use crate::world::{Blas, Instance, PrimAttrs, PrimMap, ShapePrim};
use bytemuck::Pod;
use memmap2::{Mmap, UncheckedAdvice};
use std::borrow::Cow;
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};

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
pub(crate) struct Span {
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
    /// Its group tree.
    tree: SpilledTree,
    /// All its arrays and its tree: the bytes to release.
    all: Span,
    nodes: Span,
    blocks: Span,
    prim_map: PrimMap,
    meshes: Vec<SpilledMesh>,
    quadrics: Vec<ShapePrim<Quadric>>,
    patches: Vec<ShapePrim<BilinearPatch>>,
}

/// An unlinked file written once, array after array, then mapped read-only: what
/// `prepare` keeps of the scene between building it and writing its treelets.
pub(crate) struct SpillFile {
    dir: PathBuf,
    out: BufWriter<std::fs::File>,
    at: u64,
}

impl SpillFile {
    /// A new unlinked file in `dir`.
    pub(crate) fn new(dir: &Path) -> Result<SpillFile, SpillError> {
        let file = tempfile::tempfile_in(dir).map_err(|source| SpillError::Io {
            dir: dir.display().to_string(),
            source,
        })?;
        let mut f = SpillFile {
            dir: dir.to_path_buf(),
            out: BufWriter::with_capacity(8 << 20, file),
            at: 0,
        };
        // Never an empty file (which cannot be mapped).
        f.put_bytes(b"rayfarm spill\n").map_err(|e| f.io(e))?;
        Ok(f)
    }

    fn io(&self, source: std::io::Error) -> SpillError {
        SpillError::Io {
            dir: self.dir.display().to_string(),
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

    /// Where the next array starts.
    fn next_at(&self) -> u64 {
        self.at.next_multiple_of(ALIGN)
    }

    /// Finish writing and map the file.
    fn finish(self) -> Result<Mapped, SpillError> {
        let dir = self.dir.display().to_string();
        let io = |source| SpillError::Io {
            dir: dir.clone(),
            source,
        };
        let mut file = self.out.into_inner().map_err(|e| io(e.into_error()))?;
        file.flush().map_err(io)?;
        file.rewind().map_err(io)?;
        // SAFETY: the file is this process's own, unlinked and never written again.
        let map = unsafe { Mmap::map(&file) }.map_err(io)?;
        Ok(Mapped(map))
    }
}

/// A finished spill file, mapped.
pub(crate) struct Mapped(Mmap);

impl Mapped {
    fn slice<T: Pod>(&self, s: Span) -> &[T] {
        bytemuck::cast_slice(&self.0[s.at as usize..(s.at + s.len) as usize])
    }

    /// Drop the pages of `span` from the process (whole pages around it: fault-around
    /// maps neighbours too).
    fn release(&self, Span { at, len }: Span) {
        let page = 4096u64;
        let from = at / page * page;
        let to = (at + len).next_multiple_of(page).min(self.0.len() as u64);
        if to <= from {
            return;
        }
        // SAFETY: a shared read-only mapping of a file: dropping its pages only makes the
        // next read fault them in again from the page cache (or the file), unchanged.
        let _ = unsafe {
            self.0.unchecked_advise_range(
                UncheckedAdvice::DontNeed,
                from as usize,
                (to - from) as usize,
            )
        };
    }
}

/// One `u32` table per BLAS, computed one BLAS at a time and read back later (the cut's
/// renumbering of every node and block: 4 bytes each, the scene's largest tables after
/// its geometry): in memory for a scene in memory, else spilled.
pub(crate) enum Tables {
    /// Held.
    Memory(Vec<Vec<u32>>),
    /// Spilled and mapped.
    Spilled {
        /// The file.
        map: Mapped,
        /// Each table's bytes.
        spans: Vec<Span>,
    },
}

/// Builds [`Tables`], table after table.
pub(crate) enum TablesWriter {
    /// Kept in memory.
    Memory(Vec<Vec<u32>>),
    /// Written to a spill file.
    Spilled(SpillFile, Vec<Span>),
}

impl TablesWriter {
    /// Tables spilled to a file in `dir`, or held if there is none.
    pub(crate) fn new(dir: Option<&Path>) -> Result<TablesWriter, SpillError> {
        Ok(match dir {
            Some(d) => TablesWriter::Spilled(SpillFile::new(d)?, Vec::new()),
            None => TablesWriter::Memory(Vec::new()),
        })
    }

    /// Add the next table.
    pub(crate) fn push(&mut self, table: Vec<u32>) -> Result<(), SpillError> {
        match self {
            TablesWriter::Memory(v) => v.push(table),
            TablesWriter::Spilled(f, spans) => {
                let span = f.put(&table).map_err(|e| f.io(e))?;
                spans.push(span);
            }
        }
        Ok(())
    }

    /// The tables, to read.
    pub(crate) fn finish(self) -> Result<Tables, SpillError> {
        Ok(match self {
            TablesWriter::Memory(v) => Tables::Memory(v),
            TablesWriter::Spilled(f, spans) => Tables::Spilled {
                map: f.finish()?,
                spans,
            },
        })
    }
}

impl Tables {
    /// Table `i`.
    pub(crate) fn get(&self, i: usize) -> &[u32] {
        match self {
            Tables::Memory(v) => &v[i],
            Tables::Spilled { map, spans } => map.slice(spans[i]),
        }
    }

    /// Drop the pages of table `i` that reading it mapped.
    pub(crate) fn release(&self, i: usize) {
        if let Tables::Spilled { map, spans } = self {
            map.release(spans[i]);
        }
    }
}

/// A BLAS's group tree in the file.
struct SpilledTree {
    groups: Span,
    child_start: Span,
    child_list: Span,
    bytes: Span,
    area: Span,
    node_blocks: Span,
}

/// Writes built BLASes to the spill file.
pub struct SpillWriter {
    file: SpillFile,
    blases: Vec<Option<SpilledBlas>>,
}

impl SpillWriter {
    /// A writer of a new unlinked file in `dir`.
    pub fn new(dir: &Path) -> Result<SpillWriter, SpillError> {
        Ok(SpillWriter {
            file: SpillFile::new(dir)?,
            blases: Vec::new(),
        })
    }

    /// Spill BLAS number `id` (its figures and groups are computed first) and drop it.
    pub fn spill(&mut self, id: u32, mut blas: Blas) -> Result<(), SpillError> {
        let spilled = self.write(&mut blas).map_err(|e| self.file.io(e))?;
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
        let f = &mut self.file;
        let start = f.next_at();
        let nodes = f.put(&view.nodes)?;
        let blocks = f.put(&view.blocks)?;
        let mut meshes = Vec::with_capacity(view.meshes.len());
        for m in &view.meshes {
            meshes.push(SpilledMesh {
                positions: f.put(m.positions)?,
                normals: f.put_opt(m.normals)?,
                uvs: f.put_opt(m.uvs)?,
                indices: f.put(m.indices)?,
                face_indices: f.put_opt(m.face_indices)?,
                source_tris: f.put_opt(m.source_tris)?,
                flip_normal: m.flip_normal,
                attrs: m.attrs.clone(),
            });
        }
        // Its group tree goes beside its arrays: the cut reads them BLAS by BLAS.
        let t = group_tree(&view);
        let tree = SpilledTree {
            groups: f.put(&t.groups)?,
            child_start: f.put(&t.child_start)?,
            child_list: f.put(&t.child_list)?,
            bytes: f.put(&t.bytes)?,
            area: f.put(&t.area)?,
            node_blocks: f.put(&t.node_blocks)?,
        };
        drop(t);
        let prim_map = view.prim_map.clone();
        drop(view);
        Ok(SpilledBlas {
            figures: BlasFigures::of(blas),
            tree,
            all: Span {
                at: start,
                len: f.at - start,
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
        self.file.at
    }

    /// Finish the file and map it: the world placed by `placed`.
    pub fn finish(self, placed: StreamedWorld) -> Result<SpilledWorld, SpillError> {
        if self.blases.len() != placed.blases {
            return Err(SpillError::Numbering(self.blases.len() as u32));
        }
        let blases = self
            .blases
            .into_iter()
            .enumerate()
            .map(|(i, b)| b.ok_or(SpillError::Numbering(i as u32)))
            .collect::<Result<Vec<_>, _>>()?;
        let dir = self.file.dir.clone();
        Ok(SpilledWorld {
            map: self.file.finish()?,
            dir,
            blases,
            instances: placed.instances,
            bounds: placed.bounds,
        })
    }
}

/// The scene's BLASes in the mapped spill file, as `prepare` reads them.
pub struct SpilledWorld {
    map: Mapped,
    /// Where the file is (and `prepare`'s other scratch files go).
    dir: PathBuf,
    blases: Vec<SpilledBlas>,
    instances: Vec<Instance>,
    bounds: Bounds,
}

impl SpilledWorld {
    fn slice<T: Pod>(&self, s: Span) -> &[T] {
        self.map.slice(s)
    }

    /// Bytes of the spill file.
    pub fn bytes(&self) -> u64 {
        self.map.0.len() as u64
    }
}

impl WorldSource for SpilledWorld {
    fn blas_count(&self) -> usize {
        self.blases.len()
    }

    fn figures(&self, b: u32) -> BlasFigures {
        self.blases[b as usize].figures.clone()
    }

    fn group_tree(&self, b: u32) -> GroupTree<'_> {
        let t = &self.blases[b as usize].tree;
        GroupTree {
            groups: Cow::Borrowed(self.slice(t.groups)),
            child_start: Cow::Borrowed(self.slice(t.child_start)),
            child_list: Cow::Borrowed(self.slice(t.child_list)),
            bytes: Cow::Borrowed(self.slice(t.bytes)),
            area: Cow::Borrowed(self.slice(t.area)),
            node_blocks: Cow::Borrowed(self.slice(t.node_blocks)),
        }
    }

    fn view(&self, b: u32) -> BlasView<'_> {
        let s = &self.blases[b as usize];
        BlasView {
            name: &s.figures.name,
            nodes: Cow::Borrowed(self.slice(s.nodes)),
            blocks: Cow::Borrowed(self.slice(s.blocks)),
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
        self.map.release(self.blases[b as usize].all);
    }

    fn scratch_dir(&self) -> Option<&Path> {
        Some(&self.dir)
    }
}
