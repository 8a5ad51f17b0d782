//! Memory as a user of a big scene meets it: `rayfarm prepare --stats-json` reports its
//! peak, and a prepared scene loads into one process at about its own size, its treelets
//! copied into the scene a window at a time and dropped rather than all held beside it
//! (before, the peak was about twice the scene).

mod common;

use common::{json, ok, tmpdir};
use rayfarm_render::prepared::LOAD_WINDOW_BYTES;

#[test]
fn a_prepared_scene_loads_at_about_its_size_not_twice_it() {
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
        prep_peak >= blobs && prep_peak >= prep["loaded_peak_rss_bytes"].as_u64().unwrap(),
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
    let peak = json(&d.join("render.json"))["peak_rss_bytes"]
        .as_u64()
        .unwrap();
    // The scene once, the window of blobs in flight, and a quarter of the scene for its
    // in-memory form, the runtime and the allocator.
    let bound = blobs + LOAD_WINDOW_BYTES + blobs / 4;
    assert!(
        peak > blobs && peak < bound,
        "loading {blobs} bytes of treelets peaked at {peak} bytes (bound {bound})"
    );
}
