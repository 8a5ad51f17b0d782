use super::*;
use crate::diag::Diagnostics;
use glam::{Mat4, Vec3};
use std::path::Path;

fn parse(s: &str) -> Result<(SceneDesc, Diagnostics), ParseError> {
    let mut d = Diagnostics::default();
    let desc = parse_str("scene.pbrt", s, Path::new("."), &mut d)?;
    Ok((desc, d))
}

#[test]
fn transforms_and_attributes() {
    let (d, _) = parse(
        r#"
LookAt 0 0 -5  0 0 0  0 1 0
Camera "perspective" "float fov" 45
WorldBegin
AttributeBegin
  Translate 1 2 3
  Scale 2 2 2
  Shape "sphere" "float radius" [ 0.5 ]
AttributeEnd
Shape "sphere"
"#,
    )
    .unwrap();
    assert_eq!(d.shapes.len(), 2);
    let m = d.shapes[0].world_from_object;
    assert!((m.transform_point3(Vec3::ONE) - Vec3::new(3.0, 4.0, 5.0)).length() < 1e-6);
    assert_eq!(d.shapes[1].world_from_object, Mat4::IDENTITY);
    let cam = d.camera.unwrap();
    // Camera at z = -5 looking down +z.
    let eye = cam.world_from_camera.transform_point3(Vec3::ZERO);
    assert!((eye - Vec3::new(0.0, 0.0, -5.0)).length() < 1e-5);
    let fwd = cam.world_from_camera.transform_vector3(Vec3::Z);
    assert!((fwd - Vec3::Z).length() < 1e-5);
    assert_eq!(cam.entity.params.float("fov", 90.0).unwrap(), 45.0);
}

#[test]
fn coordinate_systems_and_transform_matrix() {
    let (d, _) = parse(
        r#"
LookAt 1 2 3  1 2 4  0 1 0
Camera "perspective"
WorldBegin
Translate 5 0 0
CoordinateSystem "mine"
Identity
AttributeBegin
  CoordSysTransform "camera"
  LightSource "distant"
AttributeEnd
CoordSysTransform "mine"
Transform [ 1 0 0 0  0 1 0 0  0 0 1 0  7 8 9 1 ]
ConcatTransform [ 1 0 0 0  0 1 0 0  0 0 1 0  1 1 1 1 ]
Shape "sphere"
"#,
    )
    .unwrap();
    let lm = d.lights[0].world_from_light;
    assert!((lm.transform_point3(Vec3::ZERO) - Vec3::new(1.0, 2.0, 3.0)).length() < 1e-5);
    let sm = d.shapes[0].world_from_object;
    assert!((sm.transform_point3(Vec3::ZERO) - Vec3::new(8.0, 9.0, 10.0)).length() < 1e-6);
}

#[test]
fn materials_area_lights_objects() {
    let (d, diag) = parse(
        r#"
WorldBegin
MakeNamedMaterial "gold" "string type" "conductor"
AttributeBegin
  Material "diffuse" "rgb reflectance" [ 0.1 0.2 0.3 ]
  AreaLightSource "diffuse" "rgb L" [ 1 1 1 ]
  ReverseOrientation
  Shape "disk"
AttributeEnd
NamedMaterial "gold"
ObjectBegin "thing"
  Shape "sphere"
ObjectEnd
ObjectInstance "thing"
Translate 1 0 0
ObjectInstance "thing"
Shape "sphere"
"#,
    )
    .unwrap();
    assert!(diag.warnings().is_empty(), "{:?}", diag.warnings());
    assert_eq!(d.shapes.len(), 2);
    assert!(d.shapes[0].reverse_orientation);
    assert_eq!(d.shapes[0].area_light, Some(0));
    assert!(matches!(d.shapes[0].material, MaterialRef::Index(1)));
    assert!(!d.shapes[1].reverse_orientation);
    assert!(d.shapes[1].area_light.is_none());
    assert!(matches!(&d.shapes[1].material, MaterialRef::Named(n, _) if n == "gold"));
    assert_eq!(d.objects.len(), 1);
    assert_eq!(d.objects[0].shapes.len(), 1);
    assert_eq!(d.instances.len(), 2);
    assert_eq!(
        d.named_materials[0].1.params.string_or("type", "").unwrap(),
        "conductor"
    );
}

#[test]
fn syntax_errors_name_file_line_column() {
    let cases = [
        (
            "WorldBegin\nShape \"sphere\" \"float radius\" [ 1 \n",
            "scene.pbrt:2:16: unterminated '['",
        ),
        (
            "WorldBegin\n  Frobnicate 1 2\n",
            "scene.pbrt:2:3: unknown directive 'Frobnicate'",
        ),
        (
            "Translate 1 2\n",
            "scene.pbrt:1:1: Translate needs 3 numbers",
        ),
        (
            "WorldBegin\nShape \"sphere\" \"floot radius\" 1\n",
            "scene.pbrt:2:16: unknown parameter type 'floot'",
        ),
        (
            "WorldBegin\nAttributeEnd\n",
            "scene.pbrt:2:1: AttributeEnd without a matching AttributeBegin",
        ),
        (
            "WorldBegin\nAttributeBegin\n",
            "scene.pbrt:2:1: AttributeBegin without a matching end",
        ),
        (
            "Shape \"sphere\"\n",
            "scene.pbrt:1:1: Shape is only allowed after WorldBegin",
        ),
        (
            "WorldBegin\nInclude \"does/not/exist.pbrt\"\n",
            "scene.pbrt:2:9: cannot read",
        ),
        (
            "WorldBegin\nShape \"sphere\" \"float radius\" [ 1 \"a\" ]\n",
            "mixes numbers",
        ),
    ];
    for (src, want) in cases {
        let e = parse(src).unwrap_err().to_string();
        assert!(e.contains(want), "for {src:?}: got {e:?}, want {want:?}");
    }
}

#[test]
fn include_relative_and_gzip() {
    let dir = std::env::temp_dir().join(format!("rayfarm-parse-{}", std::process::id()));
    std::fs::create_dir_all(dir.join("sub")).unwrap();
    std::fs::write(
        dir.join("sub/a.pbrt"),
        "Shape \"sphere\" \"float radius\" 2\n",
    )
    .unwrap();
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    std::io::Write::write_all(&mut gz, b"Translate 0 1 0\nShape \"sphere\"\n").unwrap();
    std::fs::write(dir.join("b.pbrt.gz"), gz.finish().unwrap()).unwrap();
    std::fs::write(
        dir.join("main.pbrt"),
        "WorldBegin\nInclude \"sub/a.pbrt\"\nImport \"b.pbrt.gz\"\nShape \"disk\"\n",
    )
    .unwrap();
    let mut diag = Diagnostics::default();
    let d = parse_file(&dir.join("main.pbrt"), &mut diag).unwrap();
    assert_eq!(d.shapes.len(), 3);
    assert_eq!(d.shapes[0].entity.params.float("radius", 1.0).unwrap(), 2.0);
    assert_eq!(
        d.shapes[1].entity.loc.file.file_name().unwrap(),
        "b.pbrt.gz"
    );
    assert_eq!(d.shapes[1].entity.loc.line, 2);
    // The Translate of the included file stays in effect afterwards, as in pbrt.
    assert!((d.shapes[2].world_from_object.transform_point3(Vec3::ZERO).y - 1.0).abs() < 1e-6);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn parses_all_shared_scenes() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/scenes");
    if !root.exists() {
        eprintln!("skipping: {} not found", root.display());
        return;
    }
    for entry in std::fs::read_dir(&root).unwrap() {
        let p = entry.unwrap().path().join("scene.pbrt");
        if !p.exists() {
            continue;
        }
        let mut diag = Diagnostics::default();
        let d = parse_file(&p, &mut diag).unwrap_or_else(|e| panic!("{e}"));
        assert!(d.camera.is_some(), "{}", p.display());
        assert!(!d.shapes.is_empty(), "{}", p.display());
    }
}
