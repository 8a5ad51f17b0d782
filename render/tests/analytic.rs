//! Analytic checks of the path tracer: cases whose exact answer is known in closed form.

mod common;

use common::{render_scene, scene_from_str};

/// A diffuse sphere of albedo ρ inside a constant environment of radiance 1 (a "white
/// furnace"): every bounce off a convex Lambertian sphere escapes, so its radiance is
/// exactly ρ, and with cosine-weighted BSDF sampling the estimator has zero variance.
/// The background is the environment itself.
#[test]
fn white_furnace_diffuse_sphere() {
    for rho in [1.0f32, 0.8, 0.5, 0.18] {
        let scene = scene_from_str(&format!(
            r#"
LookAt 0 0 -4  0 0 0  0 1 0
Camera "perspective" "float fov" [ 40 ]
Film "rgb" "integer xresolution" [ 48 ] "integer yresolution" [ 48 ]
Sampler "independent" "integer pixelsamples" [ 4 ]
Integrator "path" "integer maxdepth" [ 50 ]
WorldBegin
LightSource "infinite" "rgb L" [ 1 1 1 ]
Material "diffuse" "rgb reflectance" [ {rho} {rho} {rho} ]
Shape "sphere" "float radius" [ 1 ]
"#
        ));
        let (img, _) = render_scene(&scene, 0);
        let px = |x: usize, y: usize| &img.rgb[(y * img.width as usize + x) * 3..][..3];
        // The centre pixel sees only the sphere; the corner only the environment.
        for c in px(24, 24) {
            assert!((c - rho).abs() < 1e-5, "rho {rho}: centre {:?}", px(24, 24));
        }
        for c in px(0, 0) {
            assert!((c - 1.0).abs() < 1e-6, "background {:?}", px(0, 0));
        }
        // Every pixel lies between ρ (all sphere) and 1 (all background).
        for p in img.rgb.chunks_exact(3) {
            assert!(
                p[0] >= rho - 1e-5 && p[0] <= 1.0 + 1e-5,
                "rho {rho}: pixel {p:?}"
            );
        }
    }
}

/// A Lambertian plane of albedo ρ under a distant light of radiance E arriving at angle θ
/// from the normal: the reflected radiance is ρ/π · E · cos θ everywhere.
#[test]
fn lambertian_plane_under_distant_light() {
    for (rho, theta_deg, e) in [
        (0.5f32, 0.0f32, 3.0f32),
        (0.8, 30.0, 2.0),
        (0.3, 60.0, 5.0),
        (0.5, 80.0, 1.0),
    ] {
        let t = theta_deg.to_radians();
        // The light shines from `from` towards the origin.
        let (fx, fz) = (t.sin(), t.cos());
        let scene = scene_from_str(&format!(
            r#"
LookAt 0.3 0.2 5  0 0 0  0 1 0
Camera "perspective" "float fov" [ 20 ]
Film "rgb" "integer xresolution" [ 16 ] "integer yresolution" [ 16 ]
Sampler "independent" "integer pixelsamples" [ 2 ]
Integrator "path" "integer maxdepth" [ 1 ]
WorldBegin
LightSource "distant" "point3 from" [ {fx} 0 {fz} ] "point3 to" [ 0 0 0 ] "rgb L" [ {e} {e} {e} ]
Material "diffuse" "rgb reflectance" [ {rho} {rho} {rho} ]
Shape "trianglemesh" "point3 P" [ -50 -50 0  50 -50 0  50 50 0  -50 50 0 ]
    "integer indices" [ 0 1 2  0 2 3 ]
"#
        ));
        let (img, _) = render_scene(&scene, 0);
        let want = rho / std::f32::consts::PI * e * t.cos();
        for p in img.rgb.chunks_exact(3) {
            for c in p {
                assert!(
                    (c - want).abs() <= 1e-5 * want.max(1.0),
                    "rho {rho} theta {theta_deg}: {p:?} want {want}"
                );
            }
        }
    }
}

/// Irradiance from a spherical area light of radiance L, radius r at distance d, fully
/// above the horizon: E = π L (r/d)² cos θ. The estimate combines light and BSDF
/// sampling with MIS, so this checks both strategies' densities and their weights.
#[test]
fn sphere_light_irradiance() {
    let scene = scene_from_str(
        r#"
LookAt 0 0 10  0 0 0  0 1 0
Camera "perspective" "float fov" [ 2 ]
Film "rgb" "integer xresolution" [ 8 ] "integer yresolution" [ 8 ]
Sampler "independent" "integer pixelsamples" [ 1024 ]
Integrator "path" "integer maxdepth" [ 1 ]
PixelFilter "box"
WorldBegin
AttributeBegin
  AreaLightSource "diffuse" "rgb L" [ 10 10 10 ]
  Material "diffuse" "rgb reflectance" [ 0 0 0 ]
  Translate 3 0 5
  Shape "sphere" "float radius" [ 1 ]
AttributeEnd
Material "diffuse" "rgb reflectance" [ 0.5 0.5 0.5 ]
Shape "trianglemesh" "point3 P" [ -100 -100 0  100 -100 0  100 100 0  -100 100 0 ]
    "integer indices" [ 0 1 2  0 2 3 ]
"#,
    );
    let (img, _) = render_scene(&scene, 0);
    let mean: f64 = img.rgb.iter().map(|&v| v as f64).sum::<f64>() / img.rgb.len() as f64;
    let d2 = 34.0f64;
    let want = 0.5 * 10.0 / d2 * (5.0 / d2.sqrt());
    // 65536 samples; light sampling of a sphere seen within a cone has low variance:
    // the measured standard error is below 0.1 %.
    assert!((mean / want - 1.0).abs() < 5e-3, "mean {mean} want {want}");
}
