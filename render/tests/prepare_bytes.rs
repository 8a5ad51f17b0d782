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

/// (scene, treelet budget, xxh3-128 of the manifest's JSON, xxh3-128 of the sorted blob
/// names joined by commas). The blob digests were recorded on 2026-12-24 from the code
/// that wrote the manifests of a5c32a2 (2026-12-22), so the blobs are byte for byte
/// those; the manifests were recorded again on 2026-12-24 when the manifest's parts of a
/// treelet were merged per BLAS (`write.rs`, `add_spec_part`: the same nodes in far
/// fewer entries), which changed the manifests of the scenes with several pieces of a
/// BLAS in one treelet and no blob.
const RECORDED: &[(&str, u64, &str, &str)] = &[
    (
        "cornell-box/scene.pbrt",
        256 << 10,
        "833da74421f9be791004d2ff28b43577",
        "0d105290ebcae5ebb26f3891a12ce536",
    ),
    (
        "veach-mis/scene.pbrt",
        256 << 10,
        "0574bb8958e5572a19ca7b15d4d4e450",
        "fc0210029c1a354fb682a88b73f016b7",
    ),
    (
        "killeroo-simple/scene.pbrt",
        256 << 10,
        "c017bdf45927af0f8a32aedace0d1d00",
        "a9de27f27c3f0cc0a4c4a92bd8461bef",
    ),
    (
        "killeroo-gold/scene.pbrt",
        256 << 10,
        "0bbc505b6ab4254490fb76a12300c58b",
        "3d06c3ee99150b28b7e91e460c3aa9dc",
    ),
    (
        "shimmer-cornell-bunny/scene.pbrt",
        512 << 10,
        "1b2a8ce4ce16dd29517b7c5dbca50b0f",
        "3475c482acacf575b1812f394d5fda54",
    ),
    (
        "shimmer-image-skybox/scene.pbrt",
        1 << 20,
        "4204b516fce2093d128016c610e10fde",
        "445821e9919d460d1a0e34168475940a",
    ),
    (
        "bmw-m6/scene.pbrt",
        8 << 20,
        "78464761460e3b2a6094e09ad061cae0",
        "c5af1e0203cb3002c46fd3a308e4cfa0",
    ),
];

#[test]
fn prepared_shared_scenes_are_byte_identical_to_the_recorded_ones() {
    let Some(root) = scenes_root() else {
        return;
    };
    let mut wrong = Vec::new();
    for &(rel, budget, want, want_blobs) in RECORDED {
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
        let mut names: Vec<&str> = blobs.keys().map(|n| n.as_str()).collect();
        names.sort_unstable();
        let blob_digest = format!("{:032x}", xxh3_128(names.join(",").as_bytes()));
        if blob_digest != want_blobs {
            wrong.push(format!("{rel}: blobs {blob_digest}, recorded {want_blobs}"));
        }
        let json = serde_json::to_vec(&m).expect("manifest serialises");
        let got = format!("{:032x}", xxh3_128(&json));
        eprintln!(
            "{rel} at {budget} bytes: {} treelets, {} partitions, manifest {got}",
            m.treelets.len(),
            m.texture_partitions.len()
        );
        if got != want {
            wrong.push(format!("{rel}: manifest {got}, recorded {want}"));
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
