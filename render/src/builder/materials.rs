//! `Material` and `MakeNamedMaterial` directives.

use super::params::{Role, Textures, color_tex_or, float_tex, float_tex_opt, scalar_eta};
use super::{Ctx, SceneError, invalid};
use crate::imageio::ColorEncoding;
use crate::material::{Coating, ConductorSpec, Material, MaterialKind, Roughness};
use crate::parse::{Entity, Loc, MaterialRef, ParamSet};
use crate::spectrum::named_spectrum;
use crate::texture::ColorTex;
use glam::Vec3;
use std::collections::HashMap;
use std::sync::Arc;

/// All materials, and how shapes refer to them.
pub(crate) struct Materials {
    pub materials: Vec<Material>,
    /// `MakeNamedMaterial` name → material id (the last definition).
    named: HashMap<String, u32>,
}

impl Materials {
    /// The material id of a shape's reference.
    pub fn resolve(&self, r: &MaterialRef) -> Result<u32, SceneError> {
        match r {
            MaterialRef::Index(i) => Ok(*i as u32),
            MaterialRef::Named(n, loc) => self
                .named
                .get(n)
                .copied()
                .ok_or_else(|| invalid(loc, format!("unknown named material \"{n}\""))),
        }
    }

    /// Whether a material id is pbrt's `interface` (no surface).
    pub fn is_interface(&self, id: u32) -> bool {
        matches!(self.materials[id as usize].kind, MaterialKind::Interface)
    }
}

fn roughness(tex: &Textures, ps: &ParamSet, prefix: &str) -> Result<Roughness, SceneError> {
    let r = float_tex(tex, ps, &format!("{prefix}roughness"), 0.0)?;
    let u = float_tex_opt(tex, ps, &format!("{prefix}uroughness"))?.unwrap_or_else(|| r.clone());
    let v = float_tex_opt(tex, ps, &format!("{prefix}vroughness"))?.unwrap_or(r);
    Ok(Roughness {
        u,
        v,
        remap: ps.boolean("remaproughness", true)?,
    })
}

fn cu(name: &str) -> Vec3 {
    named_spectrum(name).map(|s| s.rgb()).unwrap_or(Vec3::ONE)
}

fn conductor_spec(
    ctx: &mut Ctx,
    tex: &Textures,
    ps: &ParamSet,
    prefix: &str,
    loc: &Loc,
) -> Result<ConductorSpec, SceneError> {
    let refl = super::params::color_tex(ctx, tex, ps, "reflectance", None, Role::Albedo)?;
    let eta =
        super::params::color_tex(ctx, tex, ps, &format!("{prefix}eta"), None, Role::Unbounded)?;
    let k = super::params::color_tex(ctx, tex, ps, &format!("{prefix}k"), None, Role::Unbounded)?;
    Ok(match (refl, eta, k) {
        (Some(r), None, None) => ConductorSpec::Reflectance(r),
        (Some(r), _, _) => {
            ctx.diag.warn(
                "conductor-both",
                loc,
                "conductor has both reflectance and eta/k; reflectance is used",
            );
            ConductorSpec::Reflectance(r)
        }
        (None, eta, k) => ConductorSpec::EtaK(
            eta.unwrap_or_else(|| Arc::new(ColorTex::Constant(cu("metal-Cu-eta")))),
            k.unwrap_or_else(|| Arc::new(ColorTex::Constant(cu("metal-Cu-k")))),
        ),
    })
}

fn coating(
    ctx: &mut Ctx,
    tex: &Textures,
    ps: &ParamSet,
    prefix: &str,
) -> Result<Coating, SceneError> {
    let eta_name = format!("{prefix}eta");
    let eta = scalar_eta(ctx, ps, &eta_name, 1.5)?;
    Ok(Coating {
        roughness: roughness(tex, ps, prefix)?,
        eta: if eta == 0.0 { 1.0 } else { eta },
        thickness: float_tex(tex, ps, "thickness", 0.01)?,
        albedo: color_tex_or(ctx, tex, ps, "albedo", Vec3::ZERO, Role::Albedo)?,
        g: float_tex(tex, ps, "g", 0.0)?,
        max_depth: ps.int("maxdepth", 10)?.clamp(1, 1000) as u32,
        n_samples: ps.int("nsamples", 1)?.clamp(1, 1000) as u32,
    })
}

/// Build one material. `named` resolves the names used by `mix`.
fn material(
    ctx: &mut Ctx,
    tex: &Textures,
    e: &Entity,
    ty: &str,
    ty_loc: &Loc,
    named: &HashMap<String, u32>,
) -> Result<Material, SceneError> {
    let ps = &e.params;
    let kind = match ty {
        "diffuse" => MaterialKind::Diffuse(color_tex_or(
            ctx,
            tex,
            ps,
            "reflectance",
            Vec3::splat(0.5),
            Role::Albedo,
        )?),
        "conductor" => MaterialKind::Conductor(
            conductor_spec(ctx, tex, ps, "", &e.loc)?,
            roughness(tex, ps, "")?,
        ),
        "dielectric" => {
            let eta = scalar_eta(ctx, ps, "eta", 1.5)?;
            MaterialKind::Dielectric(if eta == 0.0 { 1.0 } else { eta }, roughness(tex, ps, "")?)
        }
        "thindielectric" => MaterialKind::ThinDielectric(scalar_eta(ctx, ps, "eta", 1.5)?),
        "diffusetransmission" => {
            let s = ps.float("scale", 1.0)?;
            let r = color_tex_or(ctx, tex, ps, "reflectance", Vec3::splat(0.25), Role::Albedo)?;
            let t = color_tex_or(
                ctx,
                tex,
                ps,
                "transmittance",
                Vec3::splat(0.25),
                Role::Albedo,
            )?;
            let sc = Arc::new(crate::texture::FloatTex::Constant(s));
            MaterialKind::DiffuseTransmission(
                Arc::new(ColorTex::Scale(r, sc.clone())),
                Arc::new(ColorTex::Scale(t, sc)),
            )
        }
        "coateddiffuse" => MaterialKind::CoatedDiffuse(
            color_tex_or(ctx, tex, ps, "reflectance", Vec3::splat(0.5), Role::Albedo)?,
            coating(ctx, tex, ps, "")?,
        ),
        "coatedconductor" => {
            let spec = conductor_spec(ctx, tex, ps, "conductor.", &e.loc)?;
            let r = roughness(tex, ps, "conductor.")?;
            MaterialKind::CoatedConductor(spec, r, coating(ctx, tex, ps, "interface.")?)
        }
        "mix" => {
            let Some((names, loc)) = ps.strings("materials")? else {
                return Err(invalid(
                    &e.loc,
                    "mix material needs \"string materials\" [ \"a\" \"b\" ]",
                ));
            };
            let [a, b] = names else {
                return Err(invalid(
                    loc,
                    "mix material needs exactly two material names",
                ));
            };
            let id = |n: &String| {
                named
                    .get(n)
                    .copied()
                    .ok_or_else(|| invalid(loc, format!("unknown named material \"{n}\" in mix")))
            };
            MaterialKind::Mix([id(a)?, id(b)?], float_tex(tex, ps, "amount", 0.5)?)
        }
        "interface" | "" | "none" => MaterialKind::Interface,
        "measured" | "hair" | "subsurface" => {
            ctx.diag.warn(
                format!("material:{ty}"),
                ty_loc,
                format!("material \"{ty}\" is not supported; rendered as diffuse 0.5"),
            );
            for p in &ps.params {
                p.mark_used();
            }
            MaterialKind::Diffuse(Arc::new(ColorTex::Constant(Vec3::splat(0.5))))
        }
        other => {
            return Err(invalid(
                ty_loc,
                format!("unknown material type \"{other}\""),
            ));
        }
    };
    let displacement = float_tex_opt(tex, ps, "displacement")?;
    let normal_map = match ps.string("normalmap")? {
        Some((f, loc)) => {
            let (f, loc) = (f.to_string(), loc.clone());
            Some(ctx.image(&f, ColorEncoding::Linear, &loc)?)
        }
        None => None,
    };
    let _ = ps.get_any("type");
    Ok(Material {
        kind,
        displacement,
        normal_map,
    })
}

/// Build every material: anonymous ones keep their index, named ones follow.
pub(crate) fn build_materials(ctx: &mut Ctx, tex: &Textures) -> Result<Materials, SceneError> {
    let desc = ctx.desc;
    let n_anon = desc.materials.len() as u32;
    let mut named = HashMap::new();
    for (j, (name, _)) in desc.named_materials.iter().enumerate() {
        named.insert(name.clone(), n_anon + j as u32);
    }
    let mut materials = Vec::with_capacity(desc.materials.len() + desc.named_materials.len());
    for e in &desc.materials {
        materials.push(material(ctx, tex, e, &e.ty, &e.loc, &named)?);
        ctx.check_unused("Material", e);
    }
    for (_, e) in &desc.named_materials {
        let (ty, loc) = match e.params.string("type")? {
            Some((t, l)) => (t.to_string(), l.clone()),
            None => return Err(invalid(&e.loc, "MakeNamedMaterial needs \"string type\"")),
        };
        materials.push(material(ctx, tex, e, &ty, &loc, &named)?);
        for p in e.params.unused() {
            ctx.diag.warn(
                format!("unused:Material:{ty}:{}", p.name),
                &p.loc,
                format!(
                    "parameter \"{} {}\" of material \"{ty}\" is not supported and was ignored",
                    p.ty.name(),
                    p.name
                ),
            );
        }
    }
    // A mix whose choices lead back to itself would loop forever.
    for (i, m) in materials.iter().enumerate() {
        if let MaterialKind::Mix(ids, _) = &m.kind
            && ids.contains(&(i as u32))
        {
            let loc = match i.checked_sub(n_anon as usize) {
                Some(j) => desc.named_materials[j].1.loc.clone(),
                None => desc.materials[i].loc.clone(),
            };
            return Err(invalid(&loc, "mix material refers to itself"));
        }
    }
    Ok(Materials { materials, named })
}
