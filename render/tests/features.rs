//! Scene features checked by what they render: instancing, alpha cut-outs, crop windows,
//! bilinear patches, image textures, point and spot lights.

mod common;

use common::{render_scene, scene_from_str};
use rayfarm_render::builder::{Overrides, load_scene};
use rayfarm_render::diag::Diagnostics;
use rayfarm_render::imageio::write_png_srgb;

const HEAD: &str = r#"
LookAt 0 0 -6  0 0 0  0 1 0
Camera "perspective" "float fov" [ 40 ]
Film "rgb" "integer xresolution" [ 32 ] "integer yresolution" [ 24 ]
Sampler "independent" "integer pixelsamples" [ 8 ]
Integrator "path" "integer maxdepth" [ 3 ]
WorldBegin
LightSource "infinite" "rgb L" [ 0.5 0.6 0.7 ]
AttributeBegin
  AreaLightSource "diffuse" "rgb L" [ 4 4 4 ]
  Translate 0 4 -2
  Shape "sphere" "float radius" [ 0.7 ]
AttributeEnd
"#;

/// Two instances of an object render exactly like two copies of its geometry, and the
/// geometry is stored once.
#[test]
fn instances_render_like_copies_and_share_geometry() {
    let mesh = r#"Shape "trianglemesh" "point3 P" [ -1 -1 0  1 -1 0  0 1 0.5 ] "integer indices" [ 0 1 2 ]"#;
    let inst = format!(
        "{HEAD}Material \"diffuse\" \"rgb reflectance\" [ 0.7 0.3 0.2 ]\nObjectBegin \"tri\"\n{mesh}\nObjectEnd\n\
         AttributeBegin\nTranslate -1.2 0 0\nObjectInstance \"tri\"\nAttributeEnd\n\
         AttributeBegin\nTranslate 1.2 0.3 0\nRotate 30 0 0 1\nObjectInstance \"tri\"\nAttributeEnd\n"
    );
    let copies = format!(
        "{HEAD}Material \"diffuse\" \"rgb reflectance\" [ 0.7 0.3 0.2 ]\n\
         AttributeBegin\nTranslate -1.2 0 0\n{mesh}\nAttributeEnd\n\
         AttributeBegin\nTranslate 1.2 0.3 0\nRotate 30 0 0 1\n{mesh}\nAttributeEnd\n"
    );
    let a = scene_from_str(&inst);
    let b = scene_from_str(&copies);
    assert_eq!(
        a.world.unique_triangles(),
        1,
        "instanced geometry is stored once"
    );
    assert_eq!(b.world.unique_triangles(), 2);
    let (ia, _) = render_scene(&a, 0);
    let (ib, _) = render_scene(&b, 0);
    let max_diff = ia
        .rgb
        .iter()
        .zip(&ib.rgb)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max);
    // Same paths, same random numbers; only the float rounding of the transforms differs.
    assert!(max_diff < 1e-3, "instances and copies differ by {max_diff}");
    let covered = ia.rgb.chunks_exact(3).filter(|p| p[0] > p[2] * 1.5).count();
    assert!(covered > 20, "the triangles are visible: {covered} pixels");
}

/// An alpha texture cuts holes: where alpha is 0 the background shows through, where it
/// is 1 the surface is opaque; a constant alpha of 0.5 lets half the rays through.
#[test]
fn alpha_cutouts() {
    let plane = r#"Shape "trianglemesh" "point3 P" [ -3 -3 0  3 -3 0  3 3 0  -3 3 0 ] "integer indices" [ 0 1 2 0 2 3 ] "point2 uv" [ 0 0 1 0 1 1 0 1 ]"#;
    let tex = "Texture \"mask\" \"float\" \"checkerboard\" \"float uscale\" [ 2 ] \"float vscale\" [ 1 ] \"float tex1\" [ 1 ] \"float tex2\" [ 0 ]\n";
    let s = scene_from_str(&format!(
        "{HEAD}{tex}Material \"diffuse\" \"rgb reflectance\" [ 0 0 0 ]\n{} \"texture alpha\" \"mask\"\n",
        plane
    ));
    let (img, _) = render_scene(&s, 0);
    // Black surface where alpha = 1, the blue-ish environment where alpha = 0; the two
    // halves of the image (uscale 2 over the plane) alternate.
    let px = |x: u32, y: u32| {
        let i = ((y * img.width + x) * 3) as usize;
        [img.rgb[i], img.rgb[i + 1], img.rgb[i + 2]]
    };
    let left = px(4, 12);
    let right = px(27, 12);
    let (opaque, hole) = if left[2] < right[2] {
        (left, right)
    } else {
        (right, left)
    };
    assert!(opaque.iter().all(|&c| c < 1e-4), "opaque black: {opaque:?}");
    assert!(
        (hole[2] - 0.7).abs() < 1e-3 && (hole[0] - 0.5).abs() < 1e-3,
        "hole shows the environment: {hole:?}"
    );

    let half = scene_from_str(&format!(
        "{HEAD}Material \"diffuse\" \"rgb reflectance\" [ 0 0 0 ]\n{plane} \"float alpha\" [ 0.5 ]\n"
    ));
    let (img, _) = render_scene(&half, 0);
    let mean_b: f32 =
        img.rgb.chunks_exact(3).map(|p| p[2]).sum::<f32>() / (img.width * img.height) as f32;
    assert!(
        (mean_b - 0.35).abs() < 0.03,
        "half the environment gets through: {mean_b}"
    );
    let none = scene_from_str(&format!(
        "{HEAD}Material \"diffuse\" \"rgb reflectance\" [ 0 0 0 ]\n{plane} \"float alpha\" [ 0 ]\n"
    ));
    assert_eq!(
        none.world.unique_triangles(),
        0,
        "alpha 0 removes the shape"
    );
}

/// A crop window renders just that part of the image, with the same pixels.
#[test]
fn crop_window_renders_the_same_pixels() {
    let body = "Material \"diffuse\" \"rgb reflectance\" [ 0.5 0.5 0.5 ]\nShape \"sphere\" \"float radius\" [ 1.5 ]\n";
    let full = scene_from_str(&format!("{HEAD}{body}"));
    let crop = scene_from_str(&format!(
        "{}{body}",
        HEAD.replace("[ 24 ]", "[ 24 ] \"float cropwindow\" [ 0.25 0.75 0.5 1 ]")
    ));
    let (a, _) = render_scene(&full, 0);
    let (b, _) = render_scene(&crop, 0);
    assert_eq!((b.width, b.height), (16, 12));
    for y in 0..12u32 {
        for x in 0..16u32 {
            let i = (((y + 12) * 32 + x + 8) * 3) as usize;
            let j = ((y * 16 + x) * 3) as usize;
            assert_eq!(&a.rgb[i..i + 3], &b.rgb[j..j + 3], "pixel {x},{y}");
        }
    }
}

/// A planar bilinear patch renders like the two triangles it consists of (with a uv
/// mapping that is affine on both), and a curved patch is hit where the surface is.
#[test]
fn bilinear_patches() {
    let body = "Material \"diffuse\" \"rgb reflectance\" [ 0.6 0.6 0.6 ]\n";
    let patch = scene_from_str(&format!(
        "{HEAD}{body}Shape \"bilinearmesh\" \"point3 P\" [ -2 -1.5 0  2 -1.5 0  -2 1.5 0  2 1.5 0 ] \"point2 uv\" [ 0 0 1 0 0 1 1 1 ]\n"
    ));
    let tris = scene_from_str(&format!(
        "{HEAD}{body}Shape \"trianglemesh\" \"point3 P\" [ -2 -1.5 0  2 -1.5 0  2 1.5 0  -2 1.5 0 ] \"point2 uv\" [ 0 0 1 0 1 1 0 1 ] \"integer indices\" [ 0 1 2 0 2 3 ]\n"
    ));
    let (a, _) = render_scene(&patch, 0);
    let (b, _) = render_scene(&tris, 0);
    let max_diff = a
        .rgb
        .iter()
        .zip(&b.rgb)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max);
    assert!(max_diff < 1e-4, "{max_diff}");
    // A saddle (not planar) is kept as a true bilinear patch.
    let saddle = scene_from_str(&format!(
        "{HEAD}{body}Shape \"bilinearmesh\" \"point3 P\" [ -2 -2 0  2 -2 1  -2 2 1  2 2 0 ]\n"
    ));
    assert_eq!(saddle.world.unique_triangles(), 0);
    assert_eq!(
        saddle
            .world
            .blases
            .iter()
            .map(|b| b.patches.len())
            .sum::<usize>(),
        1
    );
    let (c, _) = render_scene(&saddle, 0);
    let centre = ((12 * 32 + 16) * 3) as usize;
    assert!(c.rgb[centre] > 0.05, "the saddle is visible at the centre");
}

/// An image texture from a PNG file colours the surface with its texels (sRGB decoded).
#[test]
fn png_image_texture() {
    let dir = std::env::temp_dir().join(format!("rayfarm-tex-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // 2x1 image: left red, right green (as sRGB 8-bit, exactly 0.5 linear would be 188).
    write_png_srgb(&dir.join("t.png"), 2, 1, &[0.5, 0.0, 0.0, 0.0, 0.5, 0.0]).unwrap();
    let scene = r#"
LookAt 0 0 -3  0 0 0  0 1 0
Camera "perspective" "float fov" [ 30 ]
Film "rgb" "integer xresolution" [ 16 ] "integer yresolution" [ 8 ]
Sampler "independent" "integer pixelsamples" [ 4 ]
Integrator "path" "integer maxdepth" [ 1 ]
WorldBegin
LightSource "infinite" "rgb L" [ 1 1 1 ]
Texture "t" "spectrum" "imagemap" "string filename" "t.png" "string filter" "point"
Material "diffuse" "texture reflectance" "t"
Shape "trianglemesh" "point3 P" [ 5 -5 0  -5 -5 0  -5 5 0  5 5 0 ] "integer indices" [ 0 1 2 0 2 3 ] "point2 uv" [ 0 0 1 0 1 1 0 1 ]
"#;
    std::fs::write(dir.join("scene.pbrt"), scene).unwrap();
    let mut diag = Diagnostics::default();
    let (s, _) = load_scene(&dir.join("scene.pbrt"), &Overrides::default(), &mut diag).unwrap();
    let (img, _) = render_scene(&s, 0);
    // Under a white furnace of radiance 1, a diffuse surface shows its albedo. The 8-bit
    // round trip of 0.5 is within 0.003.
    let px = |x: u32| &img.rgb[((4 * 16 + x) * 3) as usize..][..3];
    let (a, b) = (px(2), px(13));
    let (red, green) = if a[0] > b[0] { (a, b) } else { (b, a) };
    assert!((red[0] - 0.5).abs() < 0.004 && red[1] < 1e-4, "{red:?}");
    assert!(
        (green[1] - 0.5).abs() < 0.004 && green[0] < 1e-4,
        "{green:?}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// Point and spot lights: a Lambertian plane below them reflects ρ/π · I cos θ / r².
#[test]
fn point_and_spot_lights() {
    for light in [
        r#"LightSource "point" "point3 from" [ 0 0 2 ] "rgb I" [ 8 8 8 ]"#,
        r#"LightSource "spot" "point3 from" [ 0 0 2 ] "point3 to" [ 0 0 0 ] "float coneangle" [ 60 ] "rgb I" [ 8 8 8 ]"#,
    ] {
        let s = scene_from_str(&format!(
            r#"
LookAt 0 0 6  0 0 0  0 1 0
Camera "perspective" "float fov" [ 0.1 ]
Film "rgb" "integer xresolution" [ 4 ] "integer yresolution" [ 4 ]
Sampler "independent" "integer pixelsamples" [ 1 ]
Integrator "path" "integer maxdepth" [ 1 ]
WorldBegin
{light}
Material "diffuse" "rgb reflectance" [ 0.5 0.5 0.5 ]
Shape "trianglemesh" "point3 P" [ -9 -9 0  9 -9 0  9 9 0  -9 9 0 ] "integer indices" [ 0 1 2 0 2 3 ]
"#
        ));
        let (img, _) = render_scene(&s, 0);
        let want = 0.5 / std::f32::consts::PI * 8.0 / 4.0;
        for p in img.rgb.chunks_exact(3) {
            assert!(
                (p[0] / want - 1.0).abs() < 2e-3,
                "{light}: {p:?} want {want}"
            );
        }
    }
}
