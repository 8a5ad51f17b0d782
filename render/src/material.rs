//! Materials: pbrt-v4's material types with their (textured) parameters, turned into a
//! BSDF at a surface point, including bump and normal mapping and the stochastic choice
//! of a `mix` material.

use crate::bsdf::{Bsdf, Bxdf, LayeredParams, TrowbridgeReitz};
use crate::geometry::SurfaceGeom;
use crate::imageio::{Image, WrapMode};
use crate::math::hash::{hash_floats, hash_to_unit};
use crate::texture::{ColorTex, FloatTex, TexCtx};
use glam::{Vec2, Vec3};
use std::sync::Arc;

/// Microfacet roughness as textures, with pbrt's `remaproughness` flag.
#[derive(Clone, Debug)]
pub struct Roughness {
    /// Roughness along ∂p/∂u.
    pub u: Arc<FloatTex>,
    /// Roughness along ∂p/∂v.
    pub v: Arc<FloatTex>,
    /// Map roughness to alpha with sqrt (pbrt-v4's default) instead of using it as alpha.
    pub remap: bool,
}

impl Roughness {
    fn distribution(&self, ctx: &TexCtx) -> TrowbridgeReitz {
        let (mut u, mut v) = (self.u.eval(ctx), self.v.eval(ctx));
        if self.remap {
            u = TrowbridgeReitz::roughness_to_alpha(u);
            v = TrowbridgeReitz::roughness_to_alpha(v);
        }
        TrowbridgeReitz::new(u, v)
    }
}

/// A conductor's optical constants: complex index or an artist-friendly reflectance.
#[derive(Clone, Debug)]
pub enum ConductorSpec {
    /// eta and k (relative to the outside).
    EtaK(Arc<ColorTex>, Arc<ColorTex>),
    /// Normal-incidence reflectance, converted as pbrt does.
    Reflectance(Arc<ColorTex>),
}

impl ConductorSpec {
    fn eval(&self, ctx: &TexCtx) -> (Vec3, Vec3) {
        match self {
            ConductorSpec::EtaK(e, k) => (e.eval(ctx).max(Vec3::ZERO), k.eval(ctx).max(Vec3::ZERO)),
            ConductorSpec::Reflectance(r) => {
                crate::bsdf::conductor_eta_k_from_reflectance(r.eval_albedo(ctx))
            }
        }
    }
}

/// The parameters of a coated (layered) material other than its base.
#[derive(Clone, Debug)]
pub struct Coating {
    /// Interface roughness.
    pub roughness: Roughness,
    /// Interface index of refraction.
    pub eta: f32,
    /// Layer thickness.
    pub thickness: Arc<FloatTex>,
    /// Medium albedo between the layers.
    pub albedo: Arc<ColorTex>,
    /// Medium asymmetry.
    pub g: Arc<FloatTex>,
    /// Random-walk depth.
    pub max_depth: u32,
    /// Random walks per evaluation.
    pub n_samples: u32,
}

impl Coating {
    fn params(&self, ctx: &TexCtx) -> LayeredParams {
        LayeredParams {
            interface_eta: self.eta,
            interface: self.roughness.distribution(ctx),
            thickness: self.thickness.eval(ctx).max(f32::MIN_POSITIVE),
            albedo: self.albedo.eval_albedo(ctx),
            g: self.g.eval(ctx).clamp(-0.99, 0.99),
            max_depth: self.max_depth,
            n_samples: self.n_samples,
            ..LayeredParams::default()
        }
    }
}

/// What kind of material, with its parameters.
#[derive(Clone, Debug)]
pub enum MaterialKind {
    /// Lambertian.
    Diffuse(Arc<ColorTex>),
    /// Metal.
    Conductor(ConductorSpec, Roughness),
    /// Glass (scalar index).
    Dielectric(f32, Roughness),
    /// Thin glass sheet.
    ThinDielectric(f32),
    /// Diffuse reflection and transmission (already multiplied by `scale`).
    DiffuseTransmission(Arc<ColorTex>, Arc<ColorTex>),
    /// Dielectric coat over a diffuse base.
    CoatedDiffuse(Arc<ColorTex>, Coating),
    /// Dielectric coat over a conductor.
    CoatedConductor(ConductorSpec, Roughness, Coating),
    /// Stochastic blend of two materials (indices into the scene's material table).
    Mix([u32; 2], Arc<FloatTex>),
    /// No surface at all: rays pass through (pbrt's `interface`, "" or `none`).
    Interface,
}

/// A material with its shading-normal perturbation.
#[derive(Clone, Debug)]
pub struct Material {
    /// The scattering model.
    pub kind: MaterialKind,
    /// Bump map (`displacement`).
    pub displacement: Option<Arc<FloatTex>>,
    /// Tangent-space normal map (`normalmap`), linear RGB.
    pub normal_map: Option<Arc<Image>>,
}

/// For the `mix` choice: pbrt hashes the point and outgoing direction.
pub fn mix_choice(amount: f32, p: Vec3, wo: Vec3, ids: [u32; 2]) -> u32 {
    if amount <= 0.0 {
        return ids[0];
    }
    if amount >= 1.0 {
        return ids[1];
    }
    let u = hash_to_unit(hash_floats(&[
        p.x,
        p.y,
        p.z,
        wo.x,
        wo.y,
        wo.z,
        ids[0] as f32,
        ids[1] as f32,
    ]));
    if amount < u { ids[0] } else { ids[1] }
}

impl Material {
    /// The BSDF at `geom` (whose shading frame may be changed by bump or normal mapping),
    /// or `None` for interface materials.
    pub fn bsdf(&self, geom: &mut SurfaceGeom) -> Option<Bsdf> {
        if matches!(self.kind, MaterialKind::Interface | MaterialKind::Mix(..)) {
            return None;
        }
        if let Some(img) = &self.normal_map {
            normal_map(img, geom);
        } else if let Some(d) = &self.displacement {
            bump_map(d, geom);
        }
        let ctx = TexCtx {
            p: geom.p,
            uv: geom.uv,
            n: geom.ns,
        };
        let bxdf = match &self.kind {
            MaterialKind::Diffuse(r) => Bxdf::diffuse(r.eval_albedo(&ctx)),
            MaterialKind::Conductor(spec, r) => {
                let (eta, k) = spec.eval(&ctx);
                Bxdf::conductor(eta, k, r.distribution(&ctx))
            }
            MaterialKind::Dielectric(eta, r) => Bxdf::dielectric(*eta, r.distribution(&ctx)),
            MaterialKind::ThinDielectric(eta) => Bxdf::thin_dielectric(*eta),
            MaterialKind::DiffuseTransmission(r, t) => {
                Bxdf::diffuse_transmission(r.eval_albedo(&ctx), t.eval_albedo(&ctx))
            }
            MaterialKind::CoatedDiffuse(r, c) => {
                Bxdf::coated_diffuse(r.eval_albedo(&ctx), &c.params(&ctx))
            }
            MaterialKind::CoatedConductor(spec, r, c) => {
                let (eta, k) = spec.eval(&ctx);
                Bxdf::coated_conductor(eta, k, r.distribution(&ctx), &c.params(&ctx))
            }
            MaterialKind::Mix(..) | MaterialKind::Interface => return None,
        };
        Some(Bsdf::new(geom.ns, geom.dpdus, bxdf))
    }
}

/// pbrt-v4's bump mapping: displace along the shading normal and differentiate
/// numerically (pbrt's step when no ray differentials are available).
fn bump_map(d: &FloatTex, g: &mut SurfaceGeom) {
    let du = 0.0005;
    let dv = 0.0005;
    let base = TexCtx {
        p: g.p,
        uv: g.uv,
        n: g.ns,
    };
    let disp = d.eval(&base);
    let u_disp = d.eval(&TexCtx {
        p: g.p + du * g.dpdus,
        uv: g.uv + Vec2::new(du, 0.0),
        n: g.ns,
    });
    let v_disp = d.eval(&TexCtx {
        p: g.p + dv * g.dpdvs,
        uv: g.uv + Vec2::new(0.0, dv),
        n: g.ns,
    });
    let dpdu = g.dpdus + (u_disp - disp) / du * g.ns + disp * g.dndus;
    let dpdv = g.dpdvs + (v_disp - disp) / dv * g.ns + disp * g.dndvs;
    let ns = dpdu.cross(dpdv).normalize_or_zero();
    if ns != Vec3::ZERO && ns.is_finite() {
        let (dndu, dndv) = (g.dndus, g.dndvs);
        g.set_shading(ns, dpdu, dpdv, dndu, dndv, false);
    }
}

/// pbrt-v4's tangent-space normal mapping.
fn normal_map(img: &Image, g: &mut SurfaceGeom) {
    let st = Vec2::new(g.uv.x, 1.0 - g.uv.y);
    let c = Vec3::new(
        img.bilerp_channel(st, 0, WrapMode::Repeat),
        img.bilerp_channel(st, 1.min(img.channels as usize - 1), WrapMode::Repeat),
        img.bilerp_channel(st, 2.min(img.channels as usize - 1), WrapMode::Repeat),
    );
    let nl = (2.0 * c - Vec3::ONE).normalize_or_zero();
    if nl == Vec3::ZERO {
        return;
    }
    let frame = crate::bsdf::Frame::from_xz(g.dpdus, g.ns);
    let ns = frame.from_local(nl);
    let (ulen, vlen) = (g.dpdus.length(), g.dpdvs.length());
    let dpdu = (g.dpdus - ns * ns.dot(g.dpdus)).normalize_or_zero() * ulen;
    let dpdv = ns.cross(dpdu).normalize_or_zero() * vlen;
    let (dndu, dndv) = (g.dndus, g.dndvs);
    g.set_shading(ns, dpdu, dpdv, dndu, dndv, false);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flat() -> SurfaceGeom {
        SurfaceGeom {
            p: Vec3::ZERO,
            n: Vec3::Z,
            uv: Vec2::new(0.3, 0.3),
            dpdu: Vec3::X,
            dpdv: Vec3::Y,
            ns: Vec3::Z,
            dpdus: Vec3::X,
            dpdvs: Vec3::Y,
            ..Default::default()
        }
    }

    #[test]
    fn bump_tilts_normal_against_the_gradient() {
        // Height h = 0.5·u: the bumped normal is (-0.5, 0, 1) normalised.
        let d = FloatTex::Bilerp(
            crate::texture::Mapping::Uv {
                su: 1.0,
                sv: 1.0,
                du: 0.0,
                dv: 0.0,
            },
            [0.0, 0.5, 0.0, 0.5],
        );
        let mut g = flat();
        bump_map(&d, &mut g);
        let want = Vec3::new(-0.5, 0.0, 1.0).normalize();
        assert!((g.ns - want).length() < 1e-3, "{}", g.ns);
    }

    #[test]
    fn mix_choice_is_deterministic_and_follows_amount() {
        let mut ones = 0;
        for i in 0..10000 {
            let p = Vec3::new(i as f32 * 0.37, 1.0, 2.0);
            let c = mix_choice(0.25, p, Vec3::Z, [3, 7]);
            assert_eq!(c, mix_choice(0.25, p, Vec3::Z, [3, 7]));
            if c == 7 {
                ones += 1;
            }
        }
        assert!((ones as f32 / 10000.0 - 0.25).abs() < 0.02, "{ones}");
        assert_eq!(mix_choice(0.0, Vec3::ZERO, Vec3::Z, [3, 7]), 3);
        assert_eq!(mix_choice(1.0, Vec3::ZERO, Vec3::Z, [3, 7]), 7);
    }
}
