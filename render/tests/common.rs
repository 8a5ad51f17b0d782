//! Helpers shared by the render core's integration tests.

#![allow(dead_code)]

use rayfarm_render::builder::{BuildOptions, Overrides, build_scene_with, load_scene};
use rayfarm_render::diag::Diagnostics;
use rayfarm_render::parse::parse_str;
use rayfarm_render::render::{Image, Progress, RenderStats, render};
use rayfarm_render::scene::Scene;
use std::path::{Path, PathBuf};

/// The shared pbrt-v4 scenes, if present (`$RAYFARM_SCENES` or `../shared/scenes`).
pub fn scenes_root() -> Option<PathBuf> {
    let p = match std::env::var_os("RAYFARM_SCENES") {
        Some(p) => PathBuf::from(p),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/scenes"),
    };
    if p.is_dir() {
        Some(p)
    } else {
        eprintln!(
            "skipping: shared test scenes not found at {} (set RAYFARM_SCENES)",
            p.display()
        );
        None
    }
}

/// Build a scene from inline text.
pub fn scene_from_str(text: &str) -> Scene {
    scene_from_str_with(text, &BuildOptions::default())
}

/// Build a scene from inline text with explicit build options.
pub fn scene_from_str_with(text: &str, build: &BuildOptions) -> Scene {
    let mut diag = Diagnostics::default();
    let desc =
        parse_str("test.pbrt", text, Path::new("."), &mut diag).unwrap_or_else(|e| panic!("{e}"));
    let (scene, _) = build_scene_with(&desc, &Overrides::default(), build, &mut diag)
        .unwrap_or_else(|e| panic!("{e}"));
    for w in diag.warnings() {
        eprintln!("warning: {w}");
    }
    scene
}

/// Load a scene file with overrides.
pub fn scene_from_file(path: &Path, ov: &Overrides) -> Scene {
    let mut diag = Diagnostics::default();
    let (scene, _) = load_scene(path, ov, &mut diag).unwrap_or_else(|e| panic!("{e}"));
    for w in diag.warnings() {
        eprintln!("warning: {w}");
    }
    scene
}

/// Whether two images are bit for bit the same: size and every channel value.
pub fn same_bits(a: &Image, b: &Image) -> bool {
    a.width == b.width
        && a.height == b.height
        && a.rgb.len() == b.rgb.len()
        && a.rgb
            .iter()
            .zip(&b.rgb)
            .all(|(x, y)| x.to_bits() == y.to_bits())
}

/// Render on `threads` threads (0: all).
pub fn render_scene(scene: &Scene, threads: usize) -> (Image, RenderStats) {
    render(scene, threads, &Progress::default()).expect("thread pool")
}

/// Rec.709 luminance.
pub fn lum(c: &[f32]) -> f64 {
    0.2126 * c[0] as f64 + 0.7152 * c[1] as f64 + 0.0722 * c[2] as f64
}

/// Prepare `scene` into memory with treelets of at most `bytes`: the manifest and the
/// blobs by name.
pub fn prepare_mem(
    scene: &Scene,
    bytes: u64,
) -> (
    rayfarm_render::prepared::Manifest,
    std::collections::HashMap<String, Vec<u8>>,
) {
    prepare_world_mem(scene, &scene.world, bytes)
}

/// Prepare `scene` with its geometry from `world` into memory: the manifest and the blobs.
fn prepare_world_mem(
    scene: &Scene,
    world: &dyn rayfarm_render::prepared::WorldSource,
    bytes: u64,
) -> (
    rayfarm_render::prepared::Manifest,
    std::collections::HashMap<String, Vec<u8>>,
) {
    let mut blobs = std::collections::HashMap::new();
    let m = rayfarm_render::prepared::prepare_world(
        scene,
        world,
        "test.pbrt",
        &rayfarm_render::prepared::PrepareOptions {
            treelet_bytes: bytes,
        },
        &mut |name, data| {
            blobs.insert(name.to_string(), data.to_vec());
            Ok(())
        },
    )
    .unwrap_or_else(|e| panic!("{e}"));
    (m, blobs)
}

/// Prepare the scene of `desc` as `rayfarm prepare` does: each BLAS spilled to a file as
/// it is built, the treelets cut from the mapped file (into memory, as [`prepare_mem`]).
pub fn prepare_streamed(
    desc: &rayfarm_render::parse::SceneDesc,
    build: &BuildOptions,
    bytes: u64,
) -> (
    rayfarm_render::prepared::Manifest,
    std::collections::HashMap<String, Vec<u8>>,
) {
    use rayfarm_render::prepared::SpillWriter;
    let mut diag = Diagnostics::default();
    let mut spill = SpillWriter::new(&std::env::temp_dir()).unwrap_or_else(|e| panic!("{e}"));
    let (scene, placed, _) = rayfarm_render::builder::build_scene_streamed(
        desc,
        &Overrides::default(),
        build,
        &mut diag,
        &mut |id, blas| spill.spill(id, blas).map_err(Into::into),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    assert!(
        scene.world.blases.is_empty(),
        "the BLASes went to the spill"
    );
    let world = spill.finish(placed).unwrap_or_else(|e| panic!("{e}"));
    prepare_world_mem(&scene, &world, bytes)
}

/// Parse inline scene text.
pub fn desc_from_str(text: &str) -> rayfarm_render::parse::SceneDesc {
    let mut diag = Diagnostics::default();
    parse_str("test.pbrt", text, Path::new("."), &mut diag).unwrap_or_else(|e| panic!("{e}"))
}
