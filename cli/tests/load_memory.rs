//! Memory as a user of a big scene meets it: `rayfarm prepare` holds a bounded working
//! set whatever the scene's size (each BLAS spilled to a file as it is built, treelets
//! filled from the mapped file one at a time), its peak reported by `--stats-json`; and a
//! prepared scene renders in one process at about its own size: its treelets are mapped
//! and traversed in place, so the process's own memory holds only what the blobs do not
//! (each triangle's entry in the prim map), not a copy of the scene (before, the peak
//! was about twice the scene, then the scene plus a window of blobs being copied).

mod common;

use common::{json, ok, tmpdir};

#[test]
fn a_prepared_scene_renders_from_its_mapped_treelets_at_about_its_size() {
    let d = tmpdir("load-memory");
    let gen_args = [
        "generate",
        "terrain",
        "-o",
        "t",
        "--triangles",
        "3M",
        "--tile-triangles",
        "256k",
        "--unique",
        "20",
        "--instances",
        "50",
        "--resolution",
        "32x18",
        "--spp",
        "1",
    ];
    ok(&gen_args, &d);
    ok(
        &[
            "prepare",
            "t/scene.pbrt",
            "--out",
            "p",
            "--treelet-bytes",
            "8MiB",
            "--quiet",
            "--stats-json",
            "prepare.json",
        ],
        &d,
    );
    let prep = json(&d.join("prepare.json"));
    let blobs = prep["blob_bytes"].as_u64().unwrap();
    assert!(blobs > 200 << 20, "the scene is {blobs} bytes");
    let prep_peak = prep["peak_rss_bytes"].as_u64().unwrap();
    assert!(
        prep_peak >= prep["loaded_peak_rss_bytes"].as_u64().unwrap(),
        "{prep}"
    );
    ok(
        &[
            "render",
            "p",
            "-o",
            "x.exr",
            "--quiet",
            "--stats",
            "render.json",
        ],
        &d,
    );
    let stats = json(&d.join("render.json"));
    let figure = |k: &str| stats[k].as_u64().unwrap_or_else(|| panic!("{k}: {stats}"));
    let (peak, anon, file) = (
        figure("peak_rss_bytes"),
        figure("anon_rss_bytes"),
        figure("file_rss_bytes"),
    );
    let m = json(&d.join("p/manifest.json"));
    let triangles: u64 = m["blases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|b| b["triangles"].as_u64().unwrap())
        .sum();
    // The treelets are mapped: they are file pages, not the process's own memory, which
    // holds the prim maps (at most 13 bytes a triangle) and the runtime (the allocator,
    // the threads' stacks, the film).
    let runtime = 48 << 20;
    assert!(
        file > blobs,
        "{file} bytes of mapped files for {blobs} bytes of treelets: {stats}"
    );
    assert!(
        anon < 13 * triangles + runtime,
        "{anon} bytes of the process's own for {triangles} triangles: the scene was copied? {stats}"
    );
    // The scene once, the table of one BLAS's prims beside the maps, and the binary.
    let bound = blobs + 25 * triangles + runtime;
    assert!(
        peak > blobs && peak < bound,
        "loading {blobs} bytes of treelets peaked at {peak} bytes (bound {bound})"
    );
}

/// Generate a terrain of `triangles` in tiles of 128K and prepare it into 8 MiB
/// treelets; its `--stats-json`.
fn prepare_terrain(d: &std::path::Path, name: &str, triangles: &str) -> serde_json::Value {
    let gen_args = [
        "generate",
        "terrain",
        "-o",
        name,
        "--triangles",
        triangles,
        "--tile-triangles",
        "128k",
        "--unique",
        "0",
        "--instances",
        "0",
        "--resolution",
        "32x18",
        "--spp",
        "1",
    ];
    ok(&gen_args, d);
    let out = format!("{name}-prepared");
    let stats = format!("{name}.json");
    let scene = format!("{name}/scene.pbrt");
    let args = [
        "prepare",
        scene.as_str(),
        "--out",
        out.as_str(),
        "--treelet-bytes",
        "8MiB",
        "--quiet",
        "--stats-json",
        stats.as_str(),
    ];
    ok(&args, d);
    // Only the blobs and the manifest are left (the spill file was never linked).
    for e in std::fs::read_dir(d.join(&out)).unwrap() {
        let n = e.unwrap().file_name().into_string().unwrap();
        assert!(n == "manifest.json" || n.ends_with(".blob"), "{out}: {n}");
    }
    json(&d.join(stats))
}

#[test]
fn prepare_holds_a_bounded_working_set_whatever_the_scenes_size() {
    let d = tmpdir("prepare-memory");
    let small = prepare_terrain(&d, "small", "1M");
    let large = prepare_terrain(&d, "large", "8M");
    let figure = |v: &serde_json::Value, k: &str| v[k].as_u64().unwrap();
    let (b_small, b_large) = (figure(&small, "blob_bytes"), figure(&large, "blob_bytes"));
    let (p_small, p_large) = (
        figure(&small, "peak_rss_bytes"),
        figure(&large, "peak_rss_bytes"),
    );
    assert!(
        b_large > 7 * b_small,
        "{b_small} and {b_large} bytes of blobs"
    );
    assert!(figure(&large, "spill_bytes") > b_large / 2, "{large}");
    // Holding the scene (as `prepare` did) would peak above its size; streaming it
    // peaks at the largest objects' builds, a few treelets and the cut's tables (a few
    // bytes a triangle), so eight times the scene costs a small part of the difference.
    assert!(
        p_large < b_large / 2,
        "preparing {b_large} bytes of blobs peaked at {p_large}"
    );
    assert!(
        p_large < p_small + (b_large - b_small) / 8,
        "the peak grew from {p_small} to {p_large} bytes for {b_small} -> {b_large} bytes of blobs"
    );
    // Cutting and writing (its own peak: VmHWM reset once the scene is built) reads the
    // BLASes, their group trees and the renumbering from mapped files one BLAS at a time,
    // and the manifest lists a treelet's nodes per BLAS, not per piece: what grows with
    // the scene is the list of pieces (this scene's 128K-triangle tiles in 8 MiB
    // treelets leave many small ones: measured 64 -> 89 MB for 8x the scene; the group
    // trees and renumbering held in memory were about 2.5 bytes a triangle, and the
    // manifest's 12,000 parts of a single treelet 1.2 MB of JSON).
    let (c_small, c_large) = (
        figure(&small, "cut_peak_rss_bytes"),
        figure(&large, "cut_peak_rss_bytes"),
    );
    eprintln!(
        "prepare peaks: {p_small} -> {p_large} bytes, cutting and writing {c_small} -> {c_large}, for {b_small} -> {b_large} bytes of blobs"
    );
    assert!(
        c_large < c_small + (b_large - b_small) / 12,
        "cutting and writing peaked at {c_small} then {c_large} bytes for {b_small} -> {b_large} bytes of blobs"
    );
}
