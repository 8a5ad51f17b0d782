//! Prepared output is a pure function of the scene and the treelet budget: the manifest
//! of every shared scene (whose blob names are the hashes of the blobs' bytes) is byte for
//! byte the one recorded here. A change to how scenes are cut, packed or stored changes
//! these digests, and must do so on purpose: a change that only makes `prepare` cheaper
//! (streaming, fewer copies) must leave them as they are.

mod common;

use common::{prepare_mem, prepare_streamed, scene_from_file, scenes_root};
use rayfarm_render::builder::Overrides;
use rayfarm_render::prepared::blob::content_name;
use xxhash_rust::xxh3::xxh3_128;

/// (scene, treelet budget, xxh3-128 of the manifest's JSON), recorded on 2026-12-22 from
/// the code of a5c32a2 (whose `rayfarm prepare` writes the very same blobs).
const RECORDED: &[(&str, u64, &str)] = &[
    (
        "cornell-box/scene.pbrt",
        256 << 10,
        "833da74421f9be791004d2ff28b43577",
    ),
    (
        "veach-mis/scene.pbrt",
        256 << 10,
        "0574bb8958e5572a19ca7b15d4d4e450",
    ),
    (
        "killeroo-simple/scene.pbrt",
        256 << 10,
        "1152ea6184399046ed12926835290dbc",
    ),
    (
        "killeroo-gold/scene.pbrt",
        256 << 10,
        "052e60ea23cc931d27b25181fc7cf1b9",
    ),
    (
        "shimmer-cornell-bunny/scene.pbrt",
        512 << 10,
        "9ca1ebdf895c693de483ee251649ec1f",
    ),
    (
        "shimmer-image-skybox/scene.pbrt",
        1 << 20,
        "4204b516fce2093d128016c610e10fde",
    ),
    (
        "bmw-m6/scene.pbrt",
        8 << 20,
        "eb5fd55c37fdff0c6211127cf3b1b1e7",
    ),
];

#[test]
fn prepared_shared_scenes_are_byte_identical_to_the_recorded_ones() {
    let Some(root) = scenes_root() else {
        return;
    };
    let mut wrong = Vec::new();
    for &(rel, budget, want) in RECORDED {
        let path = root.join(rel);
        let scene = scene_from_file(&path, &Overrides::default());
        let (m, blobs) = prepare_mem(&scene, budget);
        for (name, bytes) in &blobs {
            assert_eq!(
                &content_name(bytes),
                name,
                "{rel}: a blob's name is its hash"
            );
        }
        let listed = m.treelets.len() + m.texture_partitions.len();
        assert_eq!(blobs.len(), listed, "{rel}: every blob written is listed");
        let json = serde_json::to_vec(&m).expect("manifest serialises");
        let got = format!("{:032x}", xxh3_128(&json));
        eprintln!(
            "{rel} at {budget} bytes: {} treelets, {} partitions, manifest {got}",
            m.treelets.len(),
            m.texture_partitions.len()
        );
        if got != want {
            wrong.push(format!("(\"{rel}\", {budget}, \"{got}\")"));
        }
        // `rayfarm prepare`'s way (each BLAS spilled to a file as it is built) writes the
        // same blobs and manifest.
        let mut diag = rayfarm_render::diag::Diagnostics::default();
        let desc = rayfarm_render::parse::parse_file(&path, &mut diag).expect("parses");
        let (ms, streamed) = prepare_streamed(&desc, &Default::default(), budget);
        let json_s = serde_json::to_vec(&ms).expect("manifest serialises");
        assert_eq!(
            format!("{:032x}", xxh3_128(&json_s)),
            got,
            "{rel}: the streamed prepare's manifest differs from the in-memory one"
        );
        assert_eq!(
            streamed, blobs,
            "{rel}: the streamed prepare's blobs differ"
        );
    }
    assert!(
        wrong.is_empty(),
        "prepared output differs from the recorded one for:\n{}",
        wrong.join("\n")
    );
}
