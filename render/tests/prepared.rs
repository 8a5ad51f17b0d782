//! Prepared scenes: cutting into treelets, storing as blobs and loading back renders the
//! very same image; instance policies; corruption is detected.

mod common;

use common::{
    desc_from_str, prepare_mem, prepare_streamed, render_scene, same_bits, scene_from_str,
    scene_from_str_with,
};
use rayfarm_render::prepared::{AlignedBuf, BlobBytes, Manifest, load_prepared};
use rayfarm_render::scene::Scene;
use rayfarm_render::world::BlasBvh;
use std::collections::HashMap;
use std::sync::Mutex;

fn load_mem(m: &Manifest, blobs: &HashMap<String, Vec<u8>>) -> Result<Scene, String> {
    let blobs = Mutex::new(blobs.clone());
    load_prepared(m, &|name| {
        blobs
            .lock()
            .unwrap()
            .get(name)
            .map(|b| BlobBytes::Owned(Box::new(AlignedBuf::from_slice(b))))
            .ok_or_else(|| "not found".into())
    })
    .map_err(|e| e.to_string())
}

/// A scene with many triangles (so it cuts into several treelets), normals, uvs, an
/// image texture, analytic shapes, an emissive mesh and an alpha-masked mesh.
fn busy_scene() -> String {
    let mut s = String::from(
        r#"
LookAt 0 6 -14  0 1 0  0 1 0
Camera "perspective" "float fov" [ 40 ]
Film "rgb" "integer xresolution" [ 48 ] "integer yresolution" [ 32 ]
Sampler "independent" "integer pixelsamples" [ 4 ]
Integrator "path" "integer maxdepth" [ 4 ]
WorldBegin
LightSource "infinite" "rgb L" [ 0.3 0.35 0.4 ]
AttributeBegin
  AreaLightSource "diffuse" "rgb L" [ 6 5 4 ]
  Shape "trianglemesh" "point3 P" [ -2 8 -2  2 8 -2  2 8 2  -2 8 2 ] "integer indices" [ 0 2 1 0 3 2 ]
AttributeEnd
Texture "checks" "spectrum" "checkerboard" "float uscale" [ 10 ] "float vscale" [ 10 ] "rgb tex1" [ 0.8 0.8 0.8 ] "rgb tex2" [ 0.1 0.1 0.1 ]
Material "diffuse" "texture reflectance" "checks"
Shape "trianglemesh" "point3 P" [ -20 0 -20  20 0 -20  20 0 20  -20 0 20 ] "integer indices" [ 0 1 2 0 2 3 ] "point2 uv" [ 0 0 1 0 1 1 0 1 ]
Material "coateddiffuse" "rgb reflectance" [ 0.6 0.2 0.1 ] "float roughness" [ 0.1 ]
AttributeBegin
  Translate 3 1 0
  Shape "sphere" "float radius" [ 1 ]
AttributeEnd
Material "conductor" "float roughness" [ 0.2 ]
"#,
    );
    // A bumpy tessellated surface: 2 x 60 x 60 triangles with normals.
    let n = 60;
    let mut p = Vec::new();
    let mut nrm = Vec::new();
    let mut idx = Vec::new();
    for j in 0..=n {
        for i in 0..=n {
            let (x, z) = (
                i as f32 / n as f32 * 8.0 - 4.0,
                j as f32 / n as f32 * 8.0 - 4.0,
            );
            let y = 1.5 + 0.3 * (x * 2.0).sin() * (z * 1.5).cos();
            p.push(format!("{x} {y} {z}"));
            nrm.push(format!(
                "{} 1 {}",
                -0.6 * (x * 2.0).cos() * (z * 1.5).cos(),
                0.45 * (x * 2.0).sin() * (z * 1.5).sin()
            ));
        }
    }
    for j in 0..n {
        for i in 0..n {
            let a = j * (n + 1) + i;
            idx.push(format!(
                "{} {} {} {} {} {}",
                a,
                a + 1,
                a + n + 2,
                a,
                a + n + 2,
                a + n + 1
            ));
        }
    }
    s += &format!(
        "Shape \"trianglemesh\" \"point3 P\" [ {} ] \"normal N\" [ {} ] \"integer indices\" [ {} ]\n",
        p.join(" "),
        nrm.join(" "),
        idx.join(" ")
    );
    s += "Texture \"holes\" \"float\" \"checkerboard\" \"float uscale\" [ 4 ] \"float vscale\" [ 4 ]\n";
    s += "Material \"diffuse\" \"rgb reflectance\" [ 0.2 0.5 0.2 ]\n";
    s += "Shape \"trianglemesh\" \"point3 P\" [ -6 0 6  6 0 6  6 5 6  -6 5 6 ] \"integer indices\" [ 0 1 2 0 2 3 ] \"point2 uv\" [ 0 0 1 0 1 1 0 1 ] \"texture alpha\" \"holes\"\n";
    s
}

#[test]
fn prepared_render_is_bit_identical() {
    let scene = scene_from_str(&busy_scene());
    let (direct, _) = render_scene(&scene, 2);
    let (m, blobs) = prepare_mem(&scene, 256 * 1024);
    assert!(
        m.treelets.len() >= 2,
        "cut into {} treelets",
        m.treelets.len()
    );
    for t in &m.treelets {
        assert!(
            t.bytes <= 256 * 1024,
            "treelet {} has {} bytes",
            t.id,
            t.bytes
        );
        assert_eq!(t.bytes as usize, blobs[&t.blob].len());
    }
    let loaded = load_mem(&m, &blobs).unwrap();
    let (img, _) = render_scene(&loaded, 2);
    assert!(
        same_bits(&img, &direct),
        "prepared render differs from the direct render"
    );
    // Round trip of the manifest through JSON changes nothing either.
    let json = serde_json::to_vec(&m).unwrap();
    let m2: Manifest = serde_json::from_slice(&json).unwrap();
    let (img2, _) = render_scene(&load_mem(&m2, &blobs).unwrap(), 1);
    assert!(same_bits(&img2, &direct));
}

/// A prepared scene loaded from files renders from its mapped treelets in place: every
/// BVH is held as ranges of the blobs (several parts where a BVH spans treelets) and
/// every mesh reads its arrays there, nothing copied out; the image is bit for bit the
/// direct render's.
#[test]
fn a_prepared_scene_renders_in_place_from_its_mapped_treelets() {
    let scene = scene_from_str(&busy_scene());
    let (direct, _) = render_scene(&scene, 2);
    let (m, blobs) = prepare_mem(&scene, 256 * 1024);
    let dir = std::env::temp_dir().join(format!("rayfarm-mapped-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for (name, b) in &blobs {
        std::fs::write(dir.join(name), b).unwrap();
    }
    let loaded = load_prepared(&m, &|name| {
        BlobBytes::map_file(&dir.join(name)).map_err(|e| e.to_string().into())
    })
    .unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    let (mut parted, mut split, mut meshes) = (0, 0, 0);
    for b in &loaded.world.blases {
        let BlasBvh::Parted(p) = b.bvh() else {
            panic!("BLAS '{}' was copied into one array", b.name)
        };
        assert_eq!(
            b.bvh().memory_bytes(),
            0,
            "BLAS '{}' owns its nodes",
            b.name
        );
        parted += 1;
        split += (p.parts().len() > 1) as u32;
        for mp in &b.meshes {
            assert_eq!(
                mp.mesh.memory_bytes(),
                0,
                "a mesh of '{}' was copied",
                b.name
            );
            assert!(mp.mesh.positions.is_shared() && mp.mesh.indices.is_shared());
            assert!(mp.source_tris.as_ref().is_some_and(|s| s.is_shared()));
            meshes += 1;
        }
    }
    assert!(parted > 0 && meshes > 0);
    assert!(
        split > 0,
        "no BVH spans treelets: the crossing from part to part is untested"
    );
    let (img, _) = render_scene(&loaded, 2);
    assert!(
        same_bits(&img, &direct),
        "the render from mapped treelets differs from the direct render"
    );
}

/// The busy scene's world is cut into pieces of at most 1000 triangles (as a huge mesh
/// is, at millions): the image is bit for bit the one from one world BLAS, rendered
/// directly and prepared.
#[test]
fn a_world_split_into_pieces_renders_the_same_image() {
    let text = busy_scene();
    let whole = scene_from_str(&text);
    let split = scene_from_str_with(
        &text,
        &rayfarm_render::builder::BuildOptions {
            max_blas_triangles: 1000,
        },
    );
    let pieces = split
        .world
        .blases
        .iter()
        .filter(|b| b.name.starts_with("world"))
        .count();
    assert!(pieces >= 8, "the world is in {pieces} BLASes");
    assert!(split.world.blases.iter().all(|b| b.triangles() <= 1000));
    assert_eq!(
        split.world.unique_triangles(),
        whole.world.unique_triangles()
    );
    let (a, _) = render_scene(&whole, 2);
    let (b, _) = render_scene(&split, 2);
    let same = |x: &[f32], y: &[f32]| x.iter().zip(y).all(|(p, q)| p.to_bits() == q.to_bits());
    assert!(same(&a.rgb, &b.rgb), "the split world renders differently");
    let (m, blobs) = prepare_mem(&split, 256 * 1024);
    assert!(m.blases.len() >= pieces);
    // Built one BLAS at a time and spilled (as `rayfarm prepare` does), the pieces are
    // numbered and cut the same.
    let (ms, streamed) = prepare_streamed(
        &desc_from_str(&text),
        &rayfarm_render::builder::BuildOptions {
            max_blas_triangles: 1000,
        },
        256 * 1024,
    );
    assert_eq!(
        serde_json::to_string(&ms).unwrap(),
        serde_json::to_string(&m).unwrap(),
        "the streamed prepare of the split world differs"
    );
    assert_eq!(streamed, blobs);
    let (c, _) = render_scene(&load_mem(&m, &blobs).unwrap(), 2);
    assert!(
        same(&a.rgb, &c.rgb),
        "the prepared split world renders differently"
    );
}

#[test]
fn instance_policies() {
    let obj = busy_scene().split("WorldBegin").nth(1).unwrap().to_string();
    let head = busy_scene().split("WorldBegin").next().unwrap().to_string();
    // A big object (the tessellated surface) instanced twice, and a small one (a
    // sphere and a triangle) instanced three times.
    let text = format!(
        "{head}WorldBegin\nLightSource \"infinite\" \"rgb L\" [ 1 1 1 ]\nObjectBegin \"big\"\n{}\nObjectEnd\n\
         ObjectBegin \"small\"\nShape \"sphere\" \"float radius\" [ 0.3 ]\nShape \"trianglemesh\" \"point3 P\" [ 0 0 0 1 0 0 0 1 0 ] \"integer indices\" [ 0 1 2 ]\nObjectEnd\n\
         AttributeBegin\nTranslate -3 0 0\nObjectInstance \"big\"\nAttributeEnd\nAttributeBegin\nTranslate 3 0 2\nObjectInstance \"big\"\nAttributeEnd\n\
         AttributeBegin\nTranslate 0 3 0\nObjectInstance \"small\"\nTranslate 1 0 0\nObjectInstance \"small\"\nTranslate 1 0 0\nObjectInstance \"small\"\nAttributeEnd\n",
        obj.replace("LightSource \"infinite\" \"rgb L\" [ 0.3 0.35 0.4 ]", "")
            .replace("AreaLightSource \"diffuse\" \"rgb L\" [ 6 5 4 ]", "")
    );
    let scene = scene_from_str(&text);
    let (direct, _) = render_scene(&scene, 0);
    let copied = |m: &Manifest| -> Vec<String> {
        m.blases
            .iter()
            .filter(|b| b.copied)
            .map(|b| b.name.clone())
            .collect()
    };
    // Small budget: the big object gets treelets of its own, the small one is copied.
    let (m, blobs) = prepare_mem(&scene, 256 * 1024);
    assert_eq!(copied(&m), vec!["small".to_string()]);
    let big = m.blases.iter().position(|b| b.name == "big").unwrap() as u32;
    assert!(
        m.treelets
            .iter()
            .filter(|t| t.parts.iter().any(|p| p.blas == big))
            .count()
            >= 2
    );
    assert!(
        m.treelets[0]
            .instances_copied
            .contains(&"small".to_string())
    );
    // Objects built one at a time and spilled (as `rayfarm prepare` does): the same.
    let (ms, streamed) = prepare_streamed(&desc_from_str(&text), &Default::default(), 256 * 1024);
    assert_eq!(
        serde_json::to_string(&ms).unwrap(),
        serde_json::to_string(&m).unwrap(),
        "the streamed prepare of objects and instances differs"
    );
    assert_eq!(streamed, blobs);
    let (a, _) = render_scene(&load_mem(&m, &blobs).unwrap(), 0);
    // Large budget: both are copied into the root treelet.
    let (m, blobs) = prepare_mem(&scene, 64 * 1024 * 1024);
    let mut c = copied(&m);
    c.sort();
    assert_eq!(c, vec!["big".to_string(), "small".to_string()]);
    assert_eq!(m.treelets.len(), 1);
    let (b, _) = render_scene(&load_mem(&m, &blobs).unwrap(), 0);
    for img in [&a, &b] {
        assert!(same_bits(img, &direct), "images agree");
    }
}

#[test]
fn corruption_is_detected_and_named() {
    let scene = scene_from_str(&busy_scene());
    let (m, blobs) = prepare_mem(&scene, 256 * 1024);
    let victim = m.treelets[1].blob.clone();
    let mut flipped = blobs.clone();
    let b = flipped.get_mut(&victim).unwrap();
    let mid = b.len() / 2;
    b[mid] ^= 1;
    let e = load_mem(&m, &flipped)
        .err()
        .expect("flipped byte must fail");
    assert!(e.contains(&victim) && e.contains("checksum"), "{e}");
    let mut cut = blobs.clone();
    cut.get_mut(&victim).unwrap().truncate(1000);
    let e = load_mem(&m, &cut).err().expect("truncation must fail");
    assert!(e.contains(&victim) && e.contains("truncated"), "{e}");
    let mut missing = blobs.clone();
    missing.remove(&victim);
    let e = load_mem(&m, &missing)
        .err()
        .expect("missing blob must fail");
    assert!(e.contains(&victim) && e.contains("not found"), "{e}");
}

/// bmw-m6 cut at 4 MiB: at least 8 treelets, none above the budget, and the same image.
#[test]
fn bmw_m6_at_4_mib() {
    let Some(root) = common::scenes_root() else {
        return;
    };
    let ov = rayfarm_render::builder::Overrides {
        spp: Some(2),
        resolution: Some(glam::UVec2::new(120, 68)),
        ..Default::default()
    };
    let scene = common::scene_from_file(&root.join("bmw-m6/scene.pbrt"), &ov);
    let (direct, _) = render_scene(&scene, 2);
    let (m, blobs) = prepare_mem(&scene, 4 << 20);
    eprintln!(
        "bmw-m6: {} treelets, {:.3} expected crossings per ray",
        m.treelets.len(),
        m.expected_crossings_per_ray
    );
    assert!(m.treelets.len() >= 8, "{} treelets", m.treelets.len());
    assert!(m.treelets.iter().all(|t| t.bytes <= 4 << 20));
    let mut loaded = load_mem(&m, &blobs).unwrap();
    loaded.apply_overrides(&ov);
    let (img, _) = render_scene(&loaded, 2);
    assert!(
        same_bits(&img, &direct),
        "prepared bmw-m6 renders differently"
    );
}
