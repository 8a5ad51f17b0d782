//! Reading colour, spectrum and texture-valued parameters, the way pbrt-v4 interprets
//! them for each role (reflectance, unbounded quantity, emission).

use super::{Ctx, SceneError, invalid};
use crate::parse::{Param, ParamSet, ParamType, Values};
use crate::spectrum::{
    Blackbody, Clamp01, PiecewiseLinear, Spectrum, blackbody_rgb, illuminant_to_rgb,
    named_spectrum, read_spd_file, reflectance_to_rgb,
};
use crate::texture::{ColorTex, FloatTex};
use glam::Vec3;
use std::collections::HashMap;
use std::sync::Arc;

/// How a spectrum parameter is used, which decides its conversion to RGB.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Role {
    /// Reflectance or transmittance: clamped to [0, 1].
    Albedo,
    /// An unbounded quantity (conductor eta/k, scale factors).
    Unbounded,
    /// Emission: spectra are normalised to unit luminance, as pbrt's lights do.
    Illuminant,
}

/// Named textures defined so far.
#[derive(Default)]
pub(crate) struct Textures {
    pub float: HashMap<String, Arc<FloatTex>>,
    pub color: HashMap<String, Arc<ColorTex>>,
}

fn convert<S: Spectrum>(s: &S, role: Role) -> Vec3 {
    match role {
        Role::Albedo => reflectance_to_rgb(&Clamp01(s)),
        Role::Unbounded => reflectance_to_rgb(s),
        Role::Illuminant => illuminant_to_rgb(s),
    }
}

/// Turn a spectrum-like parameter into RGB.
fn param_rgb(ctx: &mut Ctx, p: &Param, role: Role) -> Result<Vec3, SceneError> {
    match (p.ty, &p.values) {
        (ParamType::Rgb, Values::Nums(n)) => {
            if n.len() != 3 {
                return Err(invalid(
                    &p.loc,
                    format!("'{}' needs one rgb triple", p.name),
                ));
            }
            let v = Vec3::new(n[0] as f32, n[1] as f32, n[2] as f32);
            if v.min_element() < 0.0 {
                return Err(invalid(
                    &p.loc,
                    format!("rgb value {v} of '{}' is negative", p.name),
                ));
            }
            if role == Role::Albedo && v.max_element() > 1.0 {
                ctx.diag.warn(
                    format!("albedo>1:{}", p.name),
                    &p.loc,
                    format!(
                        "rgb reflectance {v} of '{}' has a component above 1; clamped",
                        p.name
                    ),
                );
                return Ok(v.min(Vec3::ONE));
            }
            Ok(v)
        }
        (ParamType::Blackbody, Values::Nums(n)) => {
            if n.len() != 1 || n[0] <= 0.0 {
                return Err(invalid(
                    &p.loc,
                    format!("blackbody '{}' needs one positive temperature", p.name),
                ));
            }
            let t = n[0] as f32;
            Ok(match role {
                Role::Illuminant => blackbody_rgb(t),
                _ => convert(&Blackbody::new(t), role),
            })
        }
        (ParamType::Spectrum, Values::Nums(n)) => {
            let v: Vec<f32> = n.iter().map(|&x| x as f32).collect();
            let s = PiecewiseLinear::from_interleaved(&v).map_err(|e| SceneError::Spectrum {
                loc: p.loc.clone(),
                source: e,
            })?;
            Ok(convert(&s, role))
        }
        (ParamType::Spectrum, Values::Strs(s)) => {
            let [name] = s.as_slice() else {
                return Err(invalid(
                    &p.loc,
                    format!("spectrum '{}' needs one name or file", p.name),
                ));
            };
            if let Some(ns) = named_spectrum(name) {
                return Ok(convert(ns, role));
            }
            let path = ctx.desc.resolve(name);
            let s = read_spd_file(&path).map_err(|e| SceneError::Spectrum {
                loc: p.loc.clone(),
                source: e,
            })?;
            Ok(convert(&s, role))
        }
        _ => Err(invalid(
            &p.loc,
            format!("parameter '{}' is not a colour", p.name),
        )),
    }
}

/// A constant colour parameter (`rgb`, `blackbody` or `spectrum`), if present.
pub(crate) fn color_param(
    ctx: &mut Ctx,
    ps: &ParamSet,
    name: &str,
    role: Role,
) -> Result<Option<Vec3>, SceneError> {
    match ps.find(
        name,
        &[ParamType::Rgb, ParamType::Blackbody, ParamType::Spectrum],
    )? {
        None => Ok(None),
        Some(p) => Ok(Some(param_rgb(ctx, p, role)?)),
    }
}

/// A colour texture parameter: a constant, or `"texture name"` naming a texture.
pub(crate) fn color_tex(
    ctx: &mut Ctx,
    tex: &Textures,
    ps: &ParamSet,
    name: &str,
    default: Option<Vec3>,
    role: Role,
) -> Result<Option<Arc<ColorTex>>, SceneError> {
    match ps.find(
        name,
        &[
            ParamType::Rgb,
            ParamType::Blackbody,
            ParamType::Spectrum,
            ParamType::Texture,
        ],
    )? {
        None => Ok(default.map(|v| Arc::new(ColorTex::Constant(v)))),
        Some(p) if p.ty == ParamType::Texture => {
            let [tname] = p.strs() else {
                return Err(invalid(
                    &p.loc,
                    format!("texture parameter '{}' needs one texture name", p.name),
                ));
            };
            match tex.color.get(tname) {
                Some(t) => Ok(Some(t.clone())),
                None if tex.float.contains_key(tname) => Err(invalid(
                    &p.loc,
                    format!(
                        "texture \"{tname}\" is a float texture, but '{}' needs a spectrum texture",
                        p.name
                    ),
                )),
                None => Err(invalid(&p.loc, format!("unknown texture \"{tname}\""))),
            }
        }
        Some(p) => Ok(Some(Arc::new(ColorTex::Constant(param_rgb(ctx, p, role)?)))),
    }
}

/// A colour texture parameter with a default.
pub(crate) fn color_tex_or(
    ctx: &mut Ctx,
    tex: &Textures,
    ps: &ParamSet,
    name: &str,
    default: Vec3,
    role: Role,
) -> Result<Arc<ColorTex>, SceneError> {
    Ok(color_tex(ctx, tex, ps, name, None, role)?
        .unwrap_or_else(|| Arc::new(ColorTex::Constant(default))))
}

/// A float texture parameter with a default.
pub(crate) fn float_tex(
    tex: &Textures,
    ps: &ParamSet,
    name: &str,
    default: f32,
) -> Result<Arc<FloatTex>, SceneError> {
    Ok(float_tex_opt(tex, ps, name)?.unwrap_or_else(|| Arc::new(FloatTex::Constant(default))))
}

/// A float texture parameter, if present.
pub(crate) fn float_tex_opt(
    tex: &Textures,
    ps: &ParamSet,
    name: &str,
) -> Result<Option<Arc<FloatTex>>, SceneError> {
    match ps.find(name, &[ParamType::Float, ParamType::Texture])? {
        None => Ok(None),
        Some(p) if p.ty == ParamType::Texture => {
            let [tname] = p.strs() else {
                return Err(invalid(
                    &p.loc,
                    format!("texture parameter '{}' needs one texture name", p.name),
                ));
            };
            match tex.float.get(tname) {
                Some(t) => Ok(Some(t.clone())),
                None if tex.color.contains_key(tname) => Err(invalid(
                    &p.loc,
                    format!(
                        "texture \"{tname}\" is a spectrum texture, but '{}' needs a float texture",
                        p.name
                    ),
                )),
                None => Err(invalid(&p.loc, format!("unknown texture \"{tname}\""))),
            }
        }
        Some(p) => match p.nums() {
            [v] => Ok(Some(Arc::new(FloatTex::Constant(*v as f32)))),
            _ => Err(invalid(
                &p.loc,
                format!("parameter '{}' must have exactly one value", p.name),
            )),
        },
    }
}

/// A dielectric's index of refraction: a float, or a spectrum (evaluated at 550 nm:
/// rayfarm does not render dispersion, and says so).
pub(crate) fn scalar_eta(
    ctx: &mut Ctx,
    ps: &ParamSet,
    name: &str,
    default: f32,
) -> Result<f32, SceneError> {
    match ps.find(name, &[ParamType::Float, ParamType::Spectrum])? {
        None => Ok(default),
        Some(p) if p.ty == ParamType::Float => match p.nums() {
            [v] => Ok(*v as f32),
            _ => Err(invalid(
                &p.loc,
                format!("parameter '{}' must have exactly one value", p.name),
            )),
        },
        Some(p) => {
            let s: Box<dyn Spectrum> = match &p.values {
                Values::Strs(s) if s.len() == 1 => match named_spectrum(&s[0]) {
                    Some(ns) => Box::new(ns),
                    None => Box::new(read_spd_file(&ctx.desc.resolve(&s[0])).map_err(|e| {
                        SceneError::Spectrum {
                            loc: p.loc.clone(),
                            source: e,
                        }
                    })?),
                },
                Values::Nums(n) => {
                    let v: Vec<f32> = n.iter().map(|&x| x as f32).collect();
                    Box::new(PiecewiseLinear::from_interleaved(&v).map_err(|e| {
                        SceneError::Spectrum {
                            loc: p.loc.clone(),
                            source: e,
                        }
                    })?)
                }
                _ => {
                    return Err(invalid(
                        &p.loc,
                        format!("spectrum '{}' needs one name or file", p.name),
                    ));
                }
            };
            let (lo, hi) = (s.eval(400.0), s.eval(700.0));
            if (lo - hi).abs() > 1e-4 {
                ctx.diag.warn(
                    "dispersion",
                    &p.loc,
                    "a wavelength-dependent index of refraction is rendered at 550 nm (no dispersion)",
                );
            }
            Ok(s.eval(550.0))
        }
    }
}
