//! `rayfarm generate`: large pbrt-v4 test scenes, deterministic from a seed, in the
//! manner of the R2E2 paper's scenes: `terrain` (a Terrace-like displaced terrain with
//! instanced and unique rocks) and `grid` (Moana-XS…XL-like copies of a given scene).
//! Each prints the size the scene will take in memory (the bytes `prepare` cuts into
//! treelets), so a scene can be sized to a machine before it is prepared.

mod grid;
mod noise;
mod ply;
pub mod terrain;

use crate::size::show_size;
use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use std::path::{Path, PathBuf};

/// Stored bytes per triangle of a large grid mesh, beyond its vertices: the triangle
/// record (12 + 4 + 4), its share of the 8-wide triangle blocks (320 bytes, about 6.5
/// triangles each) and of the BVH nodes. Measured with `rayfarm prepare` on generated
/// terrains (the `estimate_matches_prepare` test keeps it honest).
pub const BYTES_PER_TRIANGLE: f64 = 85.0;
/// Stored bytes per vertex (a float position; shared between a mesh's triangles).
pub const BYTES_PER_VERTEX: f64 = 12.0 * 1.15;

/// Arguments of `rayfarm generate`.
#[derive(Args, Debug)]
pub struct GenerateArgs {
    /// Which scene to generate.
    #[command(subcommand)]
    pub kind: Kind,
}

/// The scene families.
#[derive(Subcommand, Debug)]
pub enum Kind {
    /// A displaced terrain in tiles with rocks, instanced and unique (like R2E2's Terrace).
    Terrain(TerrainArgs),
    /// Copies of a scene on a grid, each its own geometry (like R2E2's Moana XS…XL).
    Grid(GridArgs),
}

/// Arguments of `rayfarm generate terrain`.
#[derive(Args, Debug)]
pub struct TerrainArgs {
    /// Output directory (scene.pbrt and geometry/).
    #[arg(short, long)]
    pub output: PathBuf,
    /// Terrain triangles (e.g. 2M, 100M).
    #[arg(long, default_value = "2M", value_parser = parse_count)]
    pub triangles: u64,
    /// Triangles of one terrain tile at most (each tile is its own mesh).
    #[arg(long, default_value = "2M", value_parser = parse_count)]
    pub tile_triangles: u64,
    /// Instanced rocks (four prototypes placed this many times in all).
    #[arg(long, default_value_t = 2000)]
    pub instances: u32,
    /// Unique rocks, each its own mesh.
    #[arg(long, default_value_t = 200)]
    pub unique: u32,
    /// Subdivision level of a rock (20·4^level triangles).
    #[arg(long, default_value_t = 4)]
    pub rock_level: u32,
    /// Seed of every random choice (same seed, same scene, bit for bit).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Image size as WxH.
    #[arg(long, default_value = "480x270", value_parser = parse_wxh)]
    pub resolution: (u32, u32),
    /// Samples per pixel.
    #[arg(long, default_value_t = 16)]
    pub spp: u32,
    /// Replace a non-empty output directory.
    #[arg(long)]
    pub force: bool,
}

/// Arguments of `rayfarm generate grid`.
#[derive(Args, Debug)]
pub struct GridArgs {
    /// The scene to copy; the grid scene is written next to it as STEM-gridN.pbrt.
    pub scene: PathBuf,
    /// Number of copies.
    #[arg(long)]
    pub copies: u32,
    /// Gap between neighbouring copies, as a fraction of the scene's size.
    #[arg(long, default_value_t = 0.25)]
    pub gap: f64,
}

/// What a generator wrote.
#[derive(Debug, Default)]
pub struct Generated {
    /// The main scene file.
    pub scene: PathBuf,
    /// Other files written besides geometry.
    pub files: Vec<PathBuf>,
    /// Triangles stored (instanced ones once).
    pub triangles: u64,
    /// Vertices stored.
    pub vertices: u64,
    /// Triangles rendered through instances (beyond those stored).
    pub instanced_triangles: u64,
    /// Meshes stored.
    pub meshes: u64,
}

impl Generated {
    fn add_mesh(&mut self, triangles: u64, vertices: u64) {
        self.triangles += triangles;
        self.vertices += vertices;
        self.meshes += 1;
    }

    /// Expected in-memory bytes of the prepared scene's geometry.
    pub fn expected_bytes(&self) -> u64 {
        (self.triangles as f64 * BYTES_PER_TRIANGLE + self.vertices as f64 * BYTES_PER_VERTEX)
            as u64
    }
}

/// Write `text` to `dir/name`.
fn write_scene(dir: &Path, name: &str, text: &str) -> Result<PathBuf> {
    let p = dir.join(name);
    std::fs::write(&p, text).with_context(|| format!("writing {}", p.display()))?;
    Ok(p)
}

/// A count with an optional decimal suffix: `500`, `250k`, `2M`, `1.5G`.
pub fn parse_count(s: &str) -> Result<u64, String> {
    let t = s.trim();
    let (num, mult) = match t.char_indices().last() {
        Some((i, 'k' | 'K')) => (&t[..i], 1e3),
        Some((i, 'm' | 'M')) => (&t[..i], 1e6),
        Some((i, 'g' | 'G')) => (&t[..i], 1e9),
        _ => (t, 1.0),
    };
    let v: f64 = num
        .parse()
        .map_err(|_| format!("'{s}' is not a count (e.g. 500, 250k, 2M)"))?;
    let n = v * mult;
    if !n.is_finite() || !(0.0..=1e12).contains(&n) {
        return Err(format!("count '{s}' is out of range"));
    }
    Ok(n.round() as u64)
}

/// An image size `WxH`.
pub fn parse_wxh(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s
        .split_once('x')
        .ok_or_else(|| format!("'{s}' is not WxH (e.g. 480x270)"))?;
    let p = |v: &str| v.trim().parse::<u32>().ok().filter(|&n| n > 0);
    match (p(w), p(h)) {
        (Some(w), Some(h)) => Ok((w, h)),
        _ => Err(format!("'{s}' is not WxH (e.g. 480x270)")),
    }
}

/// Run `rayfarm generate`.
pub fn run(args: &GenerateArgs) -> Result<()> {
    let t0 = std::time::Instant::now();
    let g = match &args.kind {
        Kind::Terrain(a) => {
            if a.output.exists()
                && std::fs::read_dir(&a.output)
                    .with_context(|| format!("reading {}", a.output.display()))?
                    .next()
                    .is_some()
            {
                if !a.force {
                    bail!(
                        "{} is not empty (pass --force to replace it)",
                        a.output.display()
                    );
                }
                std::fs::remove_dir_all(&a.output)
                    .with_context(|| format!("removing {}", a.output.display()))?;
            }
            terrain::generate(
                &terrain::TerrainSpec {
                    triangles: a.triangles,
                    tile_triangles: a.tile_triangles,
                    instances: a.instances,
                    unique: a.unique,
                    rock_level: a.rock_level,
                    seed: a.seed,
                    resolution: a.resolution,
                    spp: a.spp,
                },
                &a.output,
            )?
        }
        Kind::Grid(a) => grid::generate(&grid::GridSpec {
            scene: a.scene.clone(),
            copies: a.copies,
            gap: a.gap,
        })?,
    };
    println!(
        "wrote {} ({} meshes, {} triangles stored, {} more through instances) in {:.1} s",
        g.scene.display(),
        g.meshes,
        g.triangles,
        g.instanced_triangles,
        t0.elapsed().as_secs_f64()
    );
    println!(
        "expected in memory: {} of geometry (cut it with `rayfarm prepare --treelet-bytes`)",
        show_size(g.expected_bytes())
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_and_sizes_parse() {
        assert_eq!(parse_count("500").unwrap(), 500);
        assert_eq!(parse_count("250k").unwrap(), 250_000);
        assert_eq!(parse_count("1.5M").unwrap(), 1_500_000);
        assert!(parse_count("lots").is_err());
        assert_eq!(parse_wxh("480x270").unwrap(), (480, 270));
        assert!(parse_wxh("480").is_err());
    }
}
