//! `LightSource` directives: point, spot, distant and infinite lights.

use super::params::{Role, color_param};
use super::{Ctx, SceneError, invalid};
use crate::imageio::ColorEncoding;
use crate::light::{EnvMap, Light, LightKind};
use crate::math::equal_area::equal_area_square_to_sphere;
use crate::math::warp::coordinate_system;
use crate::spectrum::luminance;
use glam::{Mat3, Vec2, Vec3};
use std::f32::consts::PI;

/// A rotation taking world direction `axis` to +z.
fn frame_to_z(axis: Vec3) -> Mat3 {
    let z = axis.normalize_or(Vec3::Z);
    let (x, y) = coordinate_system(z);
    Mat3::from_cols(x, y, z).transpose()
}

/// Append the scene's `LightSource`s to `lights`.
pub(crate) fn build_lights(ctx: &mut Ctx, lights: &mut Vec<Light>) -> Result<(), SceneError> {
    for d in &ctx.desc.lights {
        let e = &d.entity;
        let ps = &e.params;
        let m = d.world_from_light;
        let scale = ps.float("scale", 1.0)?;
        let kind = match e.ty.as_str() {
            "point" => {
                let i = color_param(ctx, ps, "I", Role::Illuminant)?.unwrap_or(Vec3::ONE);
                let mut sc = scale;
                let power = ps.float("power", -1.0)?;
                if power > 0.0 {
                    sc *= power / (4.0 * PI * luminance(i).max(1e-12));
                }
                let from = ps.point3("from", Vec3::ZERO)?;
                Some(LightKind::Point {
                    p: m.transform_point3(from),
                    i: i * sc,
                })
            }
            "spot" => {
                let i = color_param(ctx, ps, "I", Role::Illuminant)?.unwrap_or(Vec3::ONE);
                let from = ps.point3("from", Vec3::ZERO)?;
                let to = ps.point3("to", Vec3::Z)?;
                let cone = ps.float("coneangle", 30.0)?;
                let delta = ps.float("conedelta", 5.0)?;
                let cos_end = cone.to_radians().cos();
                let cos_start = (cone - delta).to_radians().cos();
                let mut sc = scale;
                let power = ps.float("power", -1.0)?;
                if power > 0.0 {
                    let k = 2.0 * PI * ((1.0 - cos_start) + (cos_start - cos_end) / 2.0);
                    sc *= power / (k * luminance(i).max(1e-12));
                }
                let axis = m.transform_vector3(to - from);
                Some(LightKind::Spot {
                    p: m.transform_point3(from),
                    light_from_world: frame_to_z(axis),
                    i: i * sc,
                    cos_start,
                    cos_end,
                })
            }
            "distant" => {
                let l = color_param(ctx, ps, "L", Role::Illuminant)?.unwrap_or(Vec3::ONE);
                let from = ps.point3("from", Vec3::ZERO)?;
                let to = ps.point3("to", Vec3::Z)?;
                let mut sc = scale;
                let e_v = ps.float("illuminance", -1.0)?;
                if e_v > 0.0 {
                    sc *= e_v / luminance(l).max(1e-12);
                }
                let w = m.transform_vector3(from - to).normalize_or_zero();
                if w == Vec3::ZERO {
                    return Err(invalid(
                        &e.loc,
                        "distant light: \"from\" and \"to\" are the same point",
                    ));
                }
                Some(LightKind::Distant { w, l: l * sc })
            }
            "infinite" => {
                let l = color_param(ctx, ps, "L", Role::Illuminant)?;
                let file = ps
                    .string("filename")?
                    .map(|(f, loc)| (f.to_string(), loc.clone()));
                if ps.has("portal") {
                    let _ = ps.get_any("portal");
                    ctx.diag.warn("portal", &e.loc, "infinite light portals are not supported; the light is sampled without its portal");
                }
                let e_v = ps.float("illuminance", -1.0)?;
                match (l, file) {
                    (Some(_), Some((_, loc))) => {
                        return Err(invalid(
                            &loc,
                            "infinite light has both \"L\" and \"filename\"",
                        ));
                    }
                    (l, None) => {
                        let l = l.unwrap_or(Vec3::ONE);
                        let mut sc = scale;
                        if e_v > 0.0 {
                            // A constant environment gives an upward surface E = π L.
                            sc *= e_v / (PI * luminance(l).max(1e-12));
                        }
                        Some(LightKind::UniformInfinite { l: l * sc })
                    }
                    (None, Some((f, loc))) => {
                        let img = ctx.image(&f, ColorEncoding::Srgb, &loc)?;
                        if img.width != img.height {
                            return Err(invalid(
                                &loc,
                                format!(
                                    "{f}: environment maps must be square equal-area images ({}x{})",
                                    img.width, img.height
                                ),
                            ));
                        }
                        let world_from_light = Mat3::from_mat4(m);
                        let mut sc = scale;
                        if e_v > 0.0 {
                            // Illuminance of an upward-facing surface under the map.
                            let n = img.width;
                            let mut e = 0.0f64;
                            for y in 0..n {
                                for x in 0..n {
                                    let uv = Vec2::new(
                                        (x as f32 + 0.5) / n as f32,
                                        (y as f32 + 0.5) / n as f32,
                                    );
                                    let w = equal_area_square_to_sphere(uv);
                                    if w.z > 0.0 {
                                        e +=
                                            (luminance(img.rgb(x, y).max(Vec3::ZERO)) * w.z) as f64;
                                    }
                                }
                            }
                            let e = e * 4.0 * PI as f64 / (n as f64 * n as f64);
                            if e > 0.0 {
                                sc *= (e_v as f64 / e) as f32;
                            }
                        }
                        Some(LightKind::ImageInfinite(Box::new(EnvMap::new(
                            img,
                            sc,
                            world_from_light,
                        ))))
                    }
                }
            }
            "goniometric" | "projection" => {
                ctx.diag.warn(
                    format!("light:{}", e.ty),
                    &e.loc,
                    format!(
                        "light type \"{}\" is not supported; the light is skipped",
                        e.ty
                    ),
                );
                for p in &ps.params {
                    p.mark_used();
                }
                None
            }
            other => return Err(invalid(&e.loc, format!("unknown light type \"{other}\""))),
        };
        ctx.check_unused("LightSource", e);
        if let Some(kind) = kind {
            lights.push(Light { kind });
        }
    }
    Ok(())
}
