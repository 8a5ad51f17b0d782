//! Binary PLY meshes as pbrt-v4's `plymesh` reads them: float positions, optional
//! float normals, triangles as `uchar 3` + `int` indices, little endian.

use anyhow::{Context, Result};
use std::io::{BufWriter, Write};
use std::path::Path;

/// A triangle mesh being generated.
#[derive(Default)]
pub struct Mesh {
    /// Vertex positions.
    pub positions: Vec<[f32; 3]>,
    /// Per-vertex normals (empty: none).
    pub normals: Vec<[f32; 3]>,
    /// Triangles as vertex indices.
    pub triangles: Vec<[u32; 3]>,
}

impl Mesh {
    /// Write the mesh to `path` as binary little-endian PLY.
    pub fn write(&self, path: &Path) -> Result<()> {
        let f =
            std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let mut w = BufWriter::with_capacity(1 << 20, f);
        let normals = !self.normals.is_empty();
        let mut header = format!(
            "ply\nformat binary_little_endian 1.0\ncomment rayfarm generate\nelement vertex {}\n\
             property float x\nproperty float y\nproperty float z\n",
            self.positions.len()
        );
        if normals {
            header.push_str("property float nx\nproperty float ny\nproperty float nz\n");
        }
        header.push_str(&format!(
            "element face {}\nproperty list uchar int vertex_indices\nend_header\n",
            self.triangles.len()
        ));
        let io = |e| anyhow::Error::new(e).context(format!("writing {}", path.display()));
        w.write_all(header.as_bytes()).map_err(io)?;
        let mut buf = Vec::with_capacity(24);
        for (i, p) in self.positions.iter().enumerate() {
            buf.clear();
            for c in p {
                buf.extend_from_slice(&c.to_le_bytes());
            }
            if normals {
                for c in &self.normals[i] {
                    buf.extend_from_slice(&c.to_le_bytes());
                }
            }
            w.write_all(&buf).map_err(io)?;
        }
        for t in &self.triangles {
            buf.clear();
            buf.push(3u8);
            for &v in t {
                buf.extend_from_slice(&(v as i32).to_le_bytes());
            }
            w.write_all(&buf).map_err(io)?;
        }
        w.flush().map_err(io)?;
        Ok(())
    }
}
