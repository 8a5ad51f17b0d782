//! `rayfarm generate`: terrains and grids that are deterministic from their seed, whose
//! printed in-memory size matches what `prepare` stores, and that render.

mod common;

use common::{json, ok, rayfarm, tmpdir};
use std::path::Path;

fn expected_bytes(stdout: &[u8]) -> f64 {
    let s = String::from_utf8_lossy(stdout);
    let line = s
        .lines()
        .find(|l| l.starts_with("expected in memory: "))
        .unwrap_or_else(|| panic!("no size in {s}"));
    let v: Vec<&str> = line["expected in memory: ".len()..]
        .split_whitespace()
        .collect();
    let n: f64 = v[0].parse().unwrap();
    n * match v[1] {
        "GiB" => (1u64 << 30) as f64,
        "MiB" => (1u64 << 20) as f64,
        "KiB" => 1024.0,
        u => panic!("unit {u}"),
    }
}

fn stored_bytes(prepared: &Path) -> (u64, u64) {
    let m = json(&prepared.join("manifest.json"));
    let t = m["treelets"].as_array().unwrap();
    (
        t.iter().map(|x| x["bytes"].as_u64().unwrap()).sum(),
        t.iter().map(|x| x["triangles"].as_u64().unwrap()).sum(),
    )
}

#[test]
fn a_terrain_is_deterministic_sized_as_printed_and_renders() {
    let d = tmpdir("terrain");
    let args = |out: &'static str, seed: &'static str| {
        vec![
            "generate",
            "terrain",
            "-o",
            out,
            "--triangles",
            "300k",
            "--tile-triangles",
            "100k",
            "--unique",
            "12",
            "--instances",
            "40",
            "--rock-level",
            "3",
            "--seed",
            seed,
            "--resolution",
            "40x24",
            "--spp",
            "1",
        ]
    };
    let out = ok(&args("a", "7"), &d);
    ok(&args("b", "7"), &d);
    ok(&args("c", "8"), &d);
    for f in [
        "scene.pbrt",
        "geometry/terrain-000-000.ply",
        "geometry/rock-00003.ply",
    ] {
        let a = std::fs::read(d.join("a").join(f)).unwrap();
        assert_eq!(
            a,
            std::fs::read(d.join("b").join(f)).unwrap(),
            "{f} differs for one seed"
        );
        if f != "scene.pbrt" {
            assert_ne!(
                a,
                std::fs::read(d.join("c").join(f)).unwrap(),
                "{f} ignores the seed"
            );
        }
    }
    // Tiles of at most 100k triangles: 2 × 2 of them (387 quads a side).
    assert!(d.join("a/geometry/terrain-001-001.ply").exists());
    assert!(!d.join("a/geometry/terrain-002-000.ply").exists());
    // Refuses to overwrite without --force.
    let again = rayfarm(&args("a", "7"), &d);
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("--force"));
    // The printed size is what prepare stores, within the estimate's margin.
    ok(
        &[
            "prepare",
            "a/scene.pbrt",
            "--out",
            "ap",
            "--treelet-bytes",
            "4MiB",
            "--quiet",
        ],
        &d,
    );
    let (bytes, tris) = stored_bytes(&d.join("ap"));
    let est = expected_bytes(&out.stdout);
    let ratio = est / bytes as f64;
    assert!(
        (0.85..1.15).contains(&ratio),
        "printed {est}, stored {bytes}"
    );
    // 300k terrain triangles + 4 prototypes and 12 unique rocks of 1280 (instances once).
    assert_eq!(tris, 2 * 387 * 387 + 16 * 1280);
    ok(&["render", "ap", "-o", "t.exr", "--quiet"], &d);
    assert!(d.join("t.exr").exists());
}

#[test]
fn a_grid_copies_the_scene_geometry_and_keeps_its_lights_once() {
    let d = tmpdir("grid");
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/subdiv-gallery/scene.pbrt");
    std::fs::copy(&src, d.join("scene.pbrt")).unwrap();
    let out = ok(&["generate", "grid", "scene.pbrt", "--copies", "4"], &d);
    assert!(String::from_utf8_lossy(&out.stdout).contains("scene-grid4.pbrt"));
    let copy = std::fs::read_to_string(d.join("scene-grid-copy.pbrt")).unwrap();
    let world = std::fs::read_to_string(d.join("scene-grid-world.pbrt")).unwrap();
    assert!(world.contains("LightSource"));
    let lights = |t: &str| {
        t.lines()
            .filter(|l| l.trim_start().starts_with("LightSource"))
            .count()
    };
    assert_eq!(lights(&world), 1);
    assert_eq!(lights(&copy), 0, "lights copied");
    assert_eq!(
        copy.matches("AreaLightSource").count(),
        world.matches("AreaLightSource").count()
    );
    let args = ["--treelet-bytes", "64MiB", "--quiet"];
    let mut one = vec!["prepare", "scene.pbrt", "--out", "one"];
    one.extend(args);
    ok(&one, &d);
    let mut four = vec!["prepare", "scene-grid4.pbrt", "--out", "four"];
    four.extend(args);
    ok(&four, &d);
    ok(&["generate", "grid", "scene.pbrt", "--copies", "2"], &d);
    let mut two = vec!["prepare", "scene-grid2.pbrt", "--out", "two"];
    two.extend(args);
    ok(&two, &d);
    let (b1, t1) = stored_bytes(&d.join("one"));
    let (_, t2) = stored_bytes(&d.join("two"));
    let (b4, t4) = stored_bytes(&d.join("four"));
    // Each copy adds its own triangles (its instanced objects, the pebbles and marbles,
    // stay shared, being redefined identically).
    assert!(t2 > t1, "{t2} vs {t1}");
    assert_eq!(t4 - t2, 2 * (t2 - t1), "{t1} {t2} {t4}");
    assert!(b4 > b1 + 3 * (b1 / 4), "{b4} vs {b1}");
    ok(
        &[
            "render",
            "scene-grid4.pbrt",
            "--spp",
            "1",
            "--resolution",
            "32x20",
            "-o",
            "g.exr",
            "--quiet",
        ],
        &d,
    );
    let bad = rayfarm(&["generate", "grid", "missing.pbrt", "--copies", "2"], &d);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("missing.pbrt"));
}
