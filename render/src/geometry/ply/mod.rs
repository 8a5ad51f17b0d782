//! Reader for the PLY meshes referenced by pbrt-v4 `Shape "plymesh"`.
//!
//! Supports ascii, binary little- and big-endian files, optionally gzip-compressed
//! (detected by the gzip magic bytes). Binary files are decoded with fixed-stride,
//! monomorphised loops: the layout of the vertex element is resolved once from the header,
//! and the usual packed all-`float` little-endian layouts and `uchar`/`int` face lists get
//! dedicated loops. Element and face numbers in errors are 0-based; line numbers 1-based.

mod ascii;
mod binary;
mod header;
#[cfg(test)]
mod tests;

use glam::{Vec2, Vec3};
use std::io::Read;
use std::path::Path;

use header::{Format, Layout};

/// A mesh as stored in a PLY file, before any transform or pbrt-specific processing.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PlyMesh {
    /// Vertex positions (`x y z`, any numeric type, converted to `f32`).
    pub positions: Vec<Vec3>,
    /// Per-vertex shading normals (`nx ny nz`), if the file has all three.
    pub normals: Option<Vec<Vec3>>,
    /// Per-vertex texture coordinates, from the first complete pair among
    /// `u v`, `s t`, `texture_u texture_v`, `texture_s texture_t`.
    pub uvs: Option<Vec<Vec2>>,
    /// Triangle vertex indices, 3 per triangle; includes fan-triangulated polygons.
    pub tri_indices: Vec<u32>,
    /// Quad vertex indices, 4 per quad, in file order. pbrt-v4 builds a bilinear patch from
    /// each quad using the vertex order (0, 1, 3, 2); that reordering is left to the caller.
    pub quad_indices: Vec<u32>,
    /// The optional per-face `face_indices` property (used by pbrt-v4 for Ptex lookups),
    /// one value per face in file order (not per triangle).
    pub face_indices: Option<Vec<i32>>,
    /// Number of faces with more than 4 vertices that were fan-triangulated into
    /// `tri_indices`; pbrt-v4 would skip them, so the caller may want to warn.
    pub polygons_triangulated: usize,
}

/// Everything that can go wrong reading a PLY file; each variant names the file and the place.
/// (Variant fields are the parts of the message and are not documented one by one.)
#[allow(missing_docs)]
#[derive(Debug, thiserror::Error)]
pub enum PlyError {
    /// The file could not be read from disk.
    #[error("{file}: cannot read: {source}")]
    Io {
        file: String,
        source: std::io::Error,
    },
    /// The file starts with gzip magic bytes but does not decompress.
    #[error("{file}: gzip decompression failed: {source}")]
    Gzip {
        file: String,
        source: std::io::Error,
    },
    /// The first line is not `ply`.
    #[error("{file}: not a PLY file (first line is not \"ply\")")]
    NotPly { file: String },
    /// A malformed or unsupported header; `line` is the 1-based header line.
    #[error("{file}: header line {line}: {msg}")]
    Header {
        file: String,
        line: usize,
        msg: String,
    },
    /// Binary data ends inside record `index` (0-based) of `element`.
    #[error("{file}: truncated: {element} {index} of {count} needs {needed} more bytes")]
    Truncated {
        file: String,
        element: String,
        index: usize,
        count: usize,
        needed: usize,
    },
    /// Ascii data that does not parse; `line` is the 1-based line in the file.
    #[error("{file}: ascii line {line}: {msg}")]
    Ascii {
        file: String,
        line: usize,
        msg: String,
    },
    /// Structurally invalid binary data in record `index` (0-based) of `element`, such as
    /// a negative list length.
    #[error("{file}: {element} {index}: {msg}")]
    BadData {
        file: String,
        element: String,
        index: usize,
        msg: String,
    },
    /// A face that cannot be used: fewer than 3 vertices or an index out of range.
    #[error("{file}: face {face}: {msg}")]
    BadFace {
        file: String,
        face: usize,
        msg: String,
    },
}

/// Reads a `.ply` or `.ply.gz` file from disk.
pub fn read_ply(path: &Path) -> Result<PlyMesh, PlyError> {
    let name = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| PlyError::Io {
        file: name.clone(),
        source,
    })?;
    read_ply_bytes(&bytes, &name)
}

/// Decodes a PLY file already in memory (optionally gzip-compressed); `name_for_errors` is
/// only used in error messages.
pub fn read_ply_bytes(bytes: &[u8], name_for_errors: &str) -> Result<PlyMesh, PlyError> {
    if bytes.starts_with(&[0x1f, 0x8b]) {
        let mut out = Vec::with_capacity(bytes.len().saturating_mul(3));
        flate2::read::MultiGzDecoder::new(bytes)
            .read_to_end(&mut out)
            .map_err(|source| PlyError::Gzip {
                file: name_for_errors.to_string(),
                source,
            })?;
        return decode(&out, name_for_errors);
    }
    decode(bytes, name_for_errors)
}

fn decode(bytes: &[u8], file: &str) -> Result<PlyMesh, PlyError> {
    let h = header::parse_header(bytes, file)?;
    let layout = Layout::new(&h, file)?;
    let data = &bytes[h.data_start..];
    match h.format {
        Format::Ascii => ascii::decode(data, &h, &layout, file),
        Format::BinaryLe => binary::decode::<false>(data, &h, &layout, file),
        Format::BinaryBe => binary::decode::<true>(data, &h, &layout, file),
    }
}

/// Collects face data and applies the triangle / quad / fan rules shared by all formats.
pub(super) struct FaceSink<'a> {
    pub tri: Vec<u32>,
    pub quad: Vec<u32>,
    pub face_index: Option<Vec<i32>>,
    pub fans: usize,
    /// Vertex count from the header; every index must be below it.
    pub nv: usize,
    pub file: &'a str,
}

impl<'a> FaceSink<'a> {
    pub(super) fn new(nv: usize, has_face_index: bool, file: &'a str) -> Self {
        Self {
            tri: Vec::new(),
            quad: Vec::new(),
            face_index: has_face_index.then(Vec::new),
            fans: 0,
            nv,
            file,
        }
    }

    /// Reserves room for about `faces` triangles (bounded by the caller by the data size).
    pub(super) fn reserve(&mut self, faces: usize) {
        self.tri.reserve(faces.saturating_mul(3));
        if let Some(fi) = &mut self.face_index {
            fi.reserve(faces);
        }
    }

    pub(super) fn bad_face(&self, face: usize, msg: String) -> PlyError {
        PlyError::BadFace {
            file: self.file.to_string(),
            face,
            msg,
        }
    }

    /// Checks one vertex index read as a wide integer and narrows it.
    #[inline]
    pub(super) fn check_index(&self, face: usize, v: i64) -> Result<u32, PlyError> {
        if v >= 0 && (v as u64) < self.nv as u64 {
            Ok(v as u32)
        } else {
            Err(self.index_error(face, v))
        }
    }

    #[cold]
    pub(super) fn index_error(&self, face: usize, v: i64) -> PlyError {
        self.bad_face(
            face,
            format!("vertex index {v} out of range (vertex count {})", self.nv),
        )
    }

    /// Adds a face whose indices are already range-checked.
    #[inline]
    pub(super) fn push_face(&mut self, face: usize, idx: &[u32]) -> Result<(), PlyError> {
        match idx.len() {
            3 => self.tri.extend_from_slice(idx),
            4 => self.quad.extend_from_slice(idx),
            n if n > 4 => {
                for w in idx[1..].windows(2) {
                    self.tri.extend_from_slice(&[idx[0], w[0], w[1]]);
                }
                self.fans += 1;
            }
            n => return Err(self.bad_face(face, format!("has {n} vertices (need at least 3)"))),
        }
        Ok(())
    }

    /// Records the `face_indices` value of a face.
    #[inline]
    pub(super) fn push_face_index(&mut self, face: usize, v: i64) -> Result<(), PlyError> {
        let Ok(v) = i32::try_from(v) else {
            return Err(self.bad_face(face, format!("face_indices value {v} does not fit i32")));
        };
        if let Some(fi) = &mut self.face_index {
            fi.push(v);
        }
        Ok(())
    }

    pub(super) fn finish(
        self,
        positions: Vec<Vec3>,
        normals: Option<Vec<Vec3>>,
        uvs: Option<Vec<Vec2>>,
    ) -> PlyMesh {
        PlyMesh {
            positions,
            normals,
            uvs,
            tri_indices: self.tri,
            quad_indices: self.quad,
            face_indices: self.face_index,
            polygons_triangulated: self.fans,
        }
    }
}
