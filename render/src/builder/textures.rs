//! `Texture` directives: float and spectrum textures, in definition order.

use super::params::{Role, Textures, color_param, color_tex_or, float_tex};
use super::{Ctx, SceneError, invalid};
use crate::imageio::{WrapMode, parse_encoding};
use crate::parse::{ParamSet, TextureDesc, TextureKind};
use crate::texture::{Checks, ColorTex, FloatTex, ImageLookup, Mapping};
use glam::{Mat4, Vec3};
use std::sync::Arc;

fn mapping(ps: &ParamSet, d: &TextureDesc) -> Result<Mapping, SceneError> {
    let tex_from_world = d.world_from_texture.inverse();
    let kind = ps.string_or("mapping", "uv")?;
    Ok(match kind.as_str() {
        "uv" => Mapping::Uv {
            su: ps.float("uscale", 1.0)?,
            sv: ps.float("vscale", 1.0)?,
            du: ps.float("udelta", 0.0)?,
            dv: ps.float("vdelta", 0.0)?,
        },
        "spherical" => Mapping::Spherical { tex_from_world },
        "cylindrical" => Mapping::Cylindrical { tex_from_world },
        "planar" => Mapping::Planar {
            tex_from_world,
            vs: ps.vector3("v1", Vec3::X)?,
            vt: ps.vector3("v2", Vec3::Y)?,
            ds: ps.float("udelta", 0.0)?,
            dt: ps.float("vdelta", 0.0)?,
        },
        other => {
            return Err(invalid(
                &d.entity.loc,
                format!("unknown texture mapping \"{other}\""),
            ));
        }
    })
}

fn image_lookup(ctx: &mut Ctx, d: &TextureDesc) -> Result<ImageLookup, SceneError> {
    let ps = &d.entity.params;
    let Some((file, floc)) = ps.string("filename")? else {
        return Err(invalid(
            &d.entity.loc,
            "imagemap texture needs \"string filename\"",
        ));
    };
    let floc = floc.clone();
    let default_enc = if file.to_ascii_lowercase().ends_with(".png") {
        "sRGB"
    } else {
        "linear"
    };
    let enc_s = ps.string_or("encoding", default_enc)?;
    let enc = parse_encoding(&enc_s)
        .ok_or_else(|| invalid(&d.entity.loc, format!("unknown encoding \"{enc_s}\"")))?;
    let wrap_s = ps.string_or("wrap", "repeat")?;
    let wrap = WrapMode::parse(&wrap_s)
        .ok_or_else(|| invalid(&d.entity.loc, format!("unknown wrap mode \"{wrap_s}\"")))?;
    let filter = ps.string_or("filter", "bilinear")?;
    let point = match filter.as_str() {
        "point" => true,
        "bilinear" => false,
        "trilinear" | "ewa" | "EWA" => {
            ctx.diag.warn(
                "texture-filter",
                &d.entity.loc,
                format!("texture filter \"{filter}\" needs ray differentials; bilinear filtering is used"),
            );
            false
        }
        other => {
            return Err(invalid(
                &d.entity.loc,
                format!("unknown texture filter \"{other}\""),
            ));
        }
    };
    let _ = ps.get_any("maxanisotropy");
    let file = file.to_string();
    let image = ctx.image(&file, enc, &floc)?;
    Ok(ImageLookup {
        image,
        mapping: mapping(ps, d)?,
        wrap,
        scale: ps.float("scale", 1.0)?,
        invert: ps.boolean("invert", false)?,
        point,
    })
}

/// Build every `Texture` in order; a texture may only use textures defined before it.
pub(crate) fn build_textures(ctx: &mut Ctx) -> Result<Textures, SceneError> {
    let mut t = Textures::default();
    for d in &ctx.desc.textures {
        let ps = &d.entity.params;
        let class = d.entity.ty.as_str();
        match d.kind {
            TextureKind::Float => {
                let tex = match class {
                    "constant" => FloatTex::Constant(ps.float("value", 1.0)?),
                    "scale" => FloatTex::Scale(
                        float_tex(&t, ps, "tex", 1.0)?,
                        float_tex(&t, ps, "scale", 1.0)?,
                    ),
                    "mix" => FloatTex::Mix(
                        float_tex(&t, ps, "tex1", 0.0)?,
                        float_tex(&t, ps, "tex2", 1.0)?,
                        float_tex(&t, ps, "amount", 0.5)?,
                    ),
                    "directionmix" => FloatTex::DirectionMix(
                        float_tex(&t, ps, "tex1", 0.0)?,
                        float_tex(&t, ps, "tex2", 1.0)?,
                        dir(ps, &d.world_from_texture)?,
                    ),
                    "checkerboard" => FloatTex::Checkerboard(
                        checks(ps, d)?,
                        float_tex(&t, ps, "tex1", 1.0)?,
                        float_tex(&t, ps, "tex2", 0.0)?,
                    ),
                    "bilerp" => FloatTex::Bilerp(
                        mapping(ps, d)?,
                        [
                            ps.float("v00", 0.0)?,
                            ps.float("v10", 1.0)?,
                            ps.float("v01", 0.0)?,
                            ps.float("v11", 1.0)?,
                        ],
                    ),
                    "imagemap" => FloatTex::Image(image_lookup(ctx, d)?),
                    _ => {
                        unsupported(ctx, d);
                        FloatTex::Constant(0.5)
                    }
                };
                t.float.insert(d.name.clone(), Arc::new(tex));
            }
            TextureKind::Spectrum => {
                let tex = match class {
                    "constant" => ColorTex::Constant(
                        color_param(ctx, ps, "value", Role::Unbounded)?.unwrap_or(Vec3::ONE),
                    ),
                    "scale" => ColorTex::Scale(
                        color_tex_or(ctx, &t, ps, "tex", Vec3::ONE, Role::Unbounded)?,
                        float_tex(&t, ps, "scale", 1.0)?,
                    ),
                    "mix" => ColorTex::Mix(
                        color_tex_or(ctx, &t, ps, "tex1", Vec3::ZERO, Role::Unbounded)?,
                        color_tex_or(ctx, &t, ps, "tex2", Vec3::ONE, Role::Unbounded)?,
                        float_tex(&t, ps, "amount", 0.5)?,
                    ),
                    "directionmix" => ColorTex::DirectionMix(
                        color_tex_or(ctx, &t, ps, "tex1", Vec3::ZERO, Role::Unbounded)?,
                        color_tex_or(ctx, &t, ps, "tex2", Vec3::ONE, Role::Unbounded)?,
                        dir(ps, &d.world_from_texture)?,
                    ),
                    "checkerboard" => ColorTex::Checkerboard(
                        checks(ps, d)?,
                        color_tex_or(ctx, &t, ps, "tex1", Vec3::ONE, Role::Unbounded)?,
                        color_tex_or(ctx, &t, ps, "tex2", Vec3::ZERO, Role::Unbounded)?,
                    ),
                    "bilerp" => {
                        let mut v = [Vec3::ZERO, Vec3::ONE, Vec3::ZERO, Vec3::ONE];
                        for (i, n) in ["v00", "v10", "v01", "v11"].iter().enumerate() {
                            if let Some(c) = color_param(ctx, ps, n, Role::Unbounded)? {
                                v[i] = c;
                            }
                        }
                        ColorTex::Bilerp(mapping(ps, d)?, v)
                    }
                    "imagemap" => ColorTex::Image(image_lookup(ctx, d)?),
                    _ => {
                        unsupported(ctx, d);
                        ColorTex::Constant(Vec3::splat(0.5))
                    }
                };
                t.color.insert(d.name.clone(), Arc::new(tex));
            }
        }
        ctx.check_unused("Texture", &d.entity);
    }
    Ok(t)
}

fn unsupported(ctx: &mut Ctx, d: &TextureDesc) {
    ctx.diag.warn(
        format!("texture-class:{}", d.entity.ty),
        &d.entity.loc,
        format!(
            "texture class \"{}\" is not supported; texture \"{}\" is a constant 0.5",
            d.entity.ty, d.name
        ),
    );
    for p in &d.entity.params.params {
        p.mark_used();
    }
}

fn dir(ps: &ParamSet, world_from_texture: &Mat4) -> Result<Vec3, SceneError> {
    let d = ps.vector3("dir", Vec3::Y)?;
    Ok(world_from_texture
        .transform_vector3(d)
        .normalize_or(Vec3::Y))
}

fn checks(ps: &ParamSet, d: &TextureDesc) -> Result<Checks, SceneError> {
    match ps.int("dimension", 2)? {
        2 => Ok(Checks::Planar(mapping(ps, d)?)),
        3 => Ok(Checks::Solid(d.world_from_texture.inverse())),
        n => Err(invalid(
            &d.entity.loc,
            format!("checkerboard dimension must be 2 or 3, not {n}"),
        )),
    }
}
