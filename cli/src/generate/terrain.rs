//! A Terrace-like scene (R2E2 §6): a large displaced terrain, cut into tiles that are
//! each their own mesh, with rocks scattered over it, some instanced (a few prototypes
//! placed many times: memory barely grows) and some unique (each its own mesh).

use super::noise::{fbm, unit};
use super::ply::Mesh;
use super::{Generated, write_scene};
use anyhow::{Context, Result, bail};
use rayon::prelude::*;
use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::Path;

/// Side of the terrain in scene units.
pub const EXTENT: f64 = 1000.0;
/// Instanced rock prototypes.
const PROTOTYPES: u32 = 4;

/// What to generate.
#[derive(Clone, Debug)]
pub struct TerrainSpec {
    /// Terrain triangles (rounded to whole grid quads).
    pub triangles: u64,
    /// Largest triangle count of one terrain tile (one mesh).
    pub tile_triangles: u64,
    /// Instanced rocks.
    pub instances: u32,
    /// Unique rocks (each its own mesh).
    pub unique: u32,
    /// Icosphere subdivision level of a rock (20·4^level triangles).
    pub rock_level: u32,
    /// Seed of every random choice.
    pub seed: u64,
    /// Image size.
    pub resolution: (u32, u32),
    /// Samples per pixel.
    pub spp: u32,
}

/// Terrain height at `(x, z)`.
pub fn height(seed: u64, x: f64, z: f64) -> f64 {
    let s = 5.0 / EXTENT;
    let h = fbm(seed, x * s, z * s, 9);
    // Valleys flatter than peaks.
    EXTENT * 0.07 * (h + 0.35 * h.abs() * h)
}

/// Quads per side of the whole terrain, and tiles per side.
fn layout(spec: &TerrainSpec) -> Result<(u64, u64)> {
    if spec.triangles < 2 {
        bail!("--triangles must be at least 2");
    }
    if spec.tile_triangles < 2 {
        bail!("--tile-triangles must be at least 2");
    }
    let q = ((spec.triangles as f64 / 2.0).sqrt().round() as u64).max(1);
    let per_tile = ((spec.tile_triangles as f64 / 2.0).sqrt().floor() as u64).max(1);
    let t = q.div_ceil(per_tile);
    if q > 1 << 20 {
        bail!("--triangles {} is too many for one terrain", spec.triangles);
    }
    Ok((q, t))
}

/// The quad range `[a, b)` of tile `i` of `t` over `q` quads.
fn span(q: u64, t: u64, i: u64) -> (u64, u64) {
    (q * i / t, q * (i + 1) / t)
}

fn tile_mesh(seed: u64, q: u64, (x0, x1): (u64, u64), (z0, z1): (u64, u64)) -> Mesh {
    let step = EXTENT / q as f64;
    let (nx, nz) = ((x1 - x0 + 1) as usize, (z1 - z0 + 1) as usize);
    let mut m = Mesh::default();
    m.positions.reserve(nx * nz);
    for j in z0..=z1 {
        for i in x0..=x1 {
            let x = -EXTENT / 2.0 + i as f64 * step;
            let z = -EXTENT / 2.0 + j as f64 * step;
            m.positions
                .push([x as f32, height(seed, x, z) as f32, z as f32]);
        }
    }
    m.triangles.reserve(2 * (nx - 1) * (nz - 1));
    for j in 0..nz - 1 {
        for i in 0..nx - 1 {
            let a = (j * nx + i) as u32;
            let b = a + 1;
            let c = a + nx as u32;
            let d = c + 1;
            m.triangles.push([a, c, b]);
            m.triangles.push([b, c, d]);
        }
    }
    m
}

/// An icosphere of `level` subdivisions, displaced into a rock shape by `seed`, resting
/// on y = 0 with radius about 1.
pub fn rock(seed: u64, level: u32) -> Mesh {
    let t = (1.0 + 5f64.sqrt()) / 2.0;
    let mut p: Vec<[f64; 3]> = vec![
        [-1.0, t, 0.0],
        [1.0, t, 0.0],
        [-1.0, -t, 0.0],
        [1.0, -t, 0.0],
        [0.0, -1.0, t],
        [0.0, 1.0, t],
        [0.0, -1.0, -t],
        [0.0, 1.0, -t],
        [t, 0.0, -1.0],
        [t, 0.0, 1.0],
        [-t, 0.0, -1.0],
        [-t, 0.0, 1.0],
    ];
    let mut f: Vec<[u32; 3]> = vec![
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    for _ in 0..level {
        let mut mid: HashMap<(u32, u32), u32> = HashMap::new();
        let mut next = Vec::with_capacity(f.len() * 4);
        let mut midpoint = |a: u32, b: u32, p: &mut Vec<[f64; 3]>| {
            *mid.entry((a.min(b), a.max(b))).or_insert_with(|| {
                let (u, v) = (p[a as usize], p[b as usize]);
                p.push([
                    (u[0] + v[0]) / 2.0,
                    (u[1] + v[1]) / 2.0,
                    (u[2] + v[2]) / 2.0,
                ]);
                (p.len() - 1) as u32
            })
        };
        for [a, b, c] in f {
            let ab = midpoint(a, b, &mut p);
            let bc = midpoint(b, c, &mut p);
            let ca = midpoint(c, a, &mut p);
            next.extend([[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
        }
        f = next;
    }
    let squash = 0.55 + 0.3 * unit(seed, &[1]);
    let positions = p
        .iter()
        .map(|v| {
            let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            let d = [v[0] / l, v[1] / l, v[2] / l];
            let r = 1.0
                + 0.28
                    * fbm(
                        seed,
                        d[0] * 1.7 + d[2] * 0.9 + 3.0,
                        d[1] * 1.7 - d[2] * 0.6,
                        5,
                    );
            let y = (d[1] * r * squash).max(-0.15);
            [(d[0] * r) as f32, (y + 0.1) as f32, (d[2] * r) as f32]
        })
        .collect();
    Mesh {
        positions,
        normals: Vec::new(),
        triangles: f,
    }
}

/// A rock's placement: `Translate`, `Rotate` about y, uniform `Scale`.
fn placement(seed: u64, kind: u64, i: u32) -> (f64, f64, f64, f64, f64) {
    let u = |k: u64| unit(seed, &[kind, i as u64, k]);
    let x = (u(0) - 0.5) * EXTENT * 0.9;
    let z = (u(1) - 0.5) * EXTENT * 0.9;
    let s = EXTENT * (0.002 + 0.006 * u(2) * u(2));
    (x, height(seed, x, z) - 0.15 * s, z, u(3) * 360.0, s)
}

/// Write the terrain scene into `dir` (which must be empty or absent).
pub fn generate(spec: &TerrainSpec, dir: &Path) -> Result<Generated> {
    let (q, t) = layout(spec)?;
    std::fs::create_dir_all(dir.join("geometry"))
        .with_context(|| format!("creating {}", dir.join("geometry").display()))?;
    // Terrain tiles, in parallel; each is its own mesh (and file).
    let tiles: Vec<(u64, u64)> = (0..t).flat_map(|j| (0..t).map(move |i| (i, j))).collect();
    let counts = tiles
        .par_iter()
        .map(|&(i, j)| {
            let m = tile_mesh(spec.seed, q, span(q, t, i), span(q, t, j));
            let path = dir.join(format!("geometry/terrain-{j:03}-{i:03}.ply"));
            m.write(&path)?;
            Ok((m.triangles.len() as u64, m.positions.len() as u64))
        })
        .collect::<Result<Vec<_>>>()?;
    let mut g = Generated::default();
    for (tris, verts) in counts {
        g.add_mesh(tris, verts);
    }
    // Rock meshes: prototypes (instanced) and unique ones.
    let protos = if spec.instances > 0 { PROTOTYPES } else { 0 };
    let rocks: Vec<(String, u64)> = (0..protos)
        .map(|k| (format!("geometry/proto-{k}.ply"), 1_000_000 + k as u64))
        .chain((0..spec.unique).map(|k| (format!("geometry/rock-{k:05}.ply"), k as u64)))
        .collect();
    let sizes = rocks
        .par_iter()
        .map(|(name, s)| {
            let m = rock(spec.seed ^ super::noise::mix(*s), spec.rock_level);
            m.write(&dir.join(name))?;
            Ok((m.triangles.len() as u64, m.positions.len() as u64))
        })
        .collect::<Result<Vec<_>>>()?;
    for (k, &(tris, verts)) in sizes.iter().enumerate() {
        if (k as u32) < protos {
            g.instanced_triangles += tris * spec.instances.div_ceil(protos.max(1)) as u64;
            g.add_mesh(tris, verts); // the prototype itself is stored once
        } else {
            g.add_mesh(tris, verts);
        }
    }
    // The scene file.
    let mut w = String::new();
    let cam_z = -EXTENT * 0.55;
    let cam_y = height(spec.seed, 0.0, cam_z).max(0.0) + EXTENT * 0.09;
    let _ = writeln!(
        w,
        "# rayfarm generate terrain: {} terrain triangles in {} tiles, {} instanced and {} unique \
         rocks, seed {}\n\
         LookAt 0 {cam_y:.3} {cam_z:.3}  0 {:.3} {:.3}  0 1 0\n\
         Camera \"perspective\" \"float fov\" [ 42 ]\n\
         Sampler \"zsobol\" \"integer pixelsamples\" [ {} ]\n\
         Integrator \"path\" \"integer maxdepth\" [ 5 ]\n\
         Film \"rgb\" \"integer xresolution\" [ {} ] \"integer yresolution\" [ {} ] \
         \"string filename\" [ \"terrain.exr\" ]\n\
         WorldBegin\n\
         LightSource \"distant\" \"point3 from\" [ 0.4 1 -0.5 ] \"point3 to\" [ 0 0 0 ] \
         \"rgb L\" [ 2.6 2.4 2.1 ]\n\
         LightSource \"infinite\" \"rgb L\" [ 0.35 0.45 0.65 ]",
        g.triangles,
        t * t,
        spec.instances,
        spec.unique,
        spec.seed,
        EXTENT * 0.02,
        EXTENT * 0.05,
        spec.spp,
        spec.resolution.0,
        spec.resolution.1,
    );
    // Every mesh is an object of its own, placed once (unique geometry, as production
    // scenes hold it): each gets its own BVH, built and cut on its own, instead of one
    // BVH over all the world's triangles (whose build alone would need several times
    // the scene's memory).
    for j in 0..t {
        for i in 0..t {
            let _ = writeln!(
                w,
                "ObjectBegin \"terrain-{j:03}-{i:03}\"\n  Material \"diffuse\" \"rgb reflectance\" \
                 [ 0.32 0.29 0.22 ]\n  Shape \"plymesh\" \"string filename\" \
                 [ \"geometry/terrain-{j:03}-{i:03}.ply\" ]\nObjectEnd\n\
                 ObjectInstance \"terrain-{j:03}-{i:03}\""
            );
        }
    }
    for k in 0..protos {
        let _ = writeln!(
            w,
            "ObjectBegin \"rock-{k}\"\n  Material \"diffuse\" \"rgb reflectance\" [ 0.42 0.41 0.4 ]\n  \
             Shape \"plymesh\" \"string filename\" [ \"geometry/proto-{k}.ply\" ]\nObjectEnd"
        );
    }
    for i in 0..spec.instances {
        let (x, y, z, r, s) = placement(spec.seed, 1, i);
        let _ = writeln!(
            w,
            "AttributeBegin Translate {x:.3} {y:.3} {z:.3} Rotate {r:.2} 0 1 0 Scale {s:.4} {s:.4} {s:.4} \
             ObjectInstance \"rock-{}\" AttributeEnd",
            i % protos
        );
    }
    for i in 0..spec.unique {
        let (x, y, z, r, s) = placement(spec.seed, 2, i);
        let _ = writeln!(
            w,
            "ObjectBegin \"rock-u{i:05}\"\n  Material \"diffuse\" \"rgb reflectance\" [ 0.5 0.47 0.43 ]\n  \
             Shape \"plymesh\" \"string filename\" [ \"geometry/rock-{i:05}.ply\" ]\nObjectEnd\n\
             AttributeBegin Translate {x:.3} {y:.3} {z:.3} Rotate {r:.2} 0 1 0 Scale {s:.4} {s:.4} {s:.4} \
             ObjectInstance \"rock-u{i:05}\" AttributeEnd"
        );
    }
    g.scene = write_scene(dir, "scene.pbrt", &w)?;
    Ok(g)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiles_cover_the_grid_exactly() {
        for (q, t) in [(10, 3), (7, 7), (1, 1), (100, 9)] {
            let mut covered = 0;
            for i in 0..t {
                let (a, b) = span(q, t, i);
                assert!(b > a);
                covered += b - a;
                if i > 0 {
                    assert_eq!(span(q, t, i - 1).1, a);
                }
            }
            assert_eq!(covered, q);
        }
        let spec = TerrainSpec {
            triangles: 2_000_000,
            tile_triangles: 100_000,
            instances: 0,
            unique: 0,
            rock_level: 2,
            seed: 1,
            resolution: (8, 8),
            spp: 1,
        };
        let (q, t) = layout(&spec).unwrap();
        assert_eq!(q, 1000);
        assert!(
            2 * (q / t + 1).pow(2) <= 2 * 224 * 224 + 2 * 2 * 224 + 2,
            "{q} {t}"
        );
    }

    #[test]
    fn rocks_are_closed_and_deterministic() {
        let a = rock(3, 2);
        assert_eq!(a.triangles.len(), 20 * 16);
        // A closed triangle mesh: V - E + F = 2 with E = 3F/2.
        assert_eq!(a.positions.len() as i64 - 3 * 320 / 2 + 320, 2);
        let b = rock(3, 2);
        assert_eq!(a.positions, b.positions);
        assert_ne!(a.positions, rock(4, 2).positions);
    }
}
