//! The path tracer: next-event estimation with multiple importance sampling (power
//! heuristic) between light and BSDF sampling, Russian roulette, and pbrt-v4's
//! treatment of specular bounces, emitters and the environment.

use crate::bsdf::{SampleFlags, TransportMode};
use crate::camera::Ray;
use crate::geometry::SurfaceGeom;
use crate::material::{MaterialKind, mix_choice};
use crate::math::warp::power_heuristic;
use crate::sampler::Sampler;
use crate::scene::Scene;
use crate::texture::TexCtx;
use glam::Vec3;

/// Ray counts of a render.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RayCounts {
    /// Closest-hit queries (camera and bounce rays).
    pub closest: u64,
    /// Occlusion queries (shadow rays).
    pub shadow: u64,
}

impl std::ops::AddAssign for RayCounts {
    fn add_assign(&mut self, o: RayCounts) {
        self.closest += o.closest;
        self.shadow += o.shadow;
    }
}

/// How far a spawned ray starts from the surface: enough to clear the f32 error of a
/// hit point computed from coordinates of magnitude `scale`.
#[inline]
pub fn offset_scale(scale: f32) -> f32 {
    scale * 2e-5 + 1e-9
}

/// Offset point `p` (error magnitude `scale`) off the surface with normal `n`, to the
/// side of `w`.
#[inline]
pub fn offset_point(p: Vec3, scale: f32, n: Vec3, w: Vec3) -> Vec3 {
    let e = offset_scale(scale.max(p.abs().max_element()));
    if n.dot(w) >= 0.0 {
        p + n * e
    } else {
        p - n * e
    }
}

/// The origin of a ray leaving surface `g` in direction `w`.
#[inline]
pub fn spawn_origin(g: &SurfaceGeom, w: Vec3) -> Vec3 {
    offset_point(g.p, g.err_scale, g.n, w)
}

/// The previous path vertex, for MIS weights of emission found by BSDF sampling.
#[derive(Clone, Copy)]
struct Prev {
    p: Vec3,
    pdf: f32,
    specular: bool,
}

/// Estimate the radiance arriving along `ray` (a camera ray).
pub fn li(scene: &Scene, mut ray: Ray, sampler: &mut Sampler, counts: &mut RayCounts) -> Vec3 {
    let max_depth = scene.settings.max_depth;
    let mut l = Vec3::ZERO;
    let mut beta = Vec3::ONE;
    let mut depth = 0u32;
    let mut eta_scale = 1.0f32;
    let mut any_non_specular = false;
    let mut prev = Prev {
        p: ray.o,
        pdf: 0.0,
        specular: true,
    };
    let mut skips = 0;
    loop {
        counts.closest += 1;
        let Some(hit) = scene.world.intersect(ray.o, ray.d, f32::INFINITY) else {
            for &li in &scene.infinite_lights {
                let light = &scene.lights[li as usize];
                let le = light.le(ray.d);
                if le == Vec3::ZERO {
                    continue;
                }
                if depth == 0 || prev.specular {
                    l += beta * le;
                } else {
                    let p_l =
                        scene.light_sampler.pmf(li as usize) * light.pdf_li(prev.p, ray.d, None);
                    l += beta * le * power_heuristic(prev.pdf, p_l);
                }
            }
            break;
        };
        let sh = scene.world.surface(&hit);
        let mut geom: SurfaceGeom = sh.geom;
        let wo = -ray.d;
        if let Some(li) = sh.light {
            let light = &scene.lights[li as usize];
            let le = light.l_area(geom.n, geom.uv, wo);
            if le != Vec3::ZERO {
                if depth == 0 || prev.specular {
                    l += beta * le;
                } else {
                    let p_l = scene.light_sampler.pmf(li as usize)
                        * light.pdf_li(prev.p, ray.d, Some(&geom));
                    l += beta * le * power_heuristic(prev.pdf, p_l);
                }
            }
        }
        // Resolve mix materials (pbrt picks one by a hash of the point and direction).
        let mut mat_id = sh.attrs.material;
        let mut guard = 0;
        while let MaterialKind::Mix(ids, amount) = &scene.materials[mat_id as usize].kind {
            let a = amount.eval(&TexCtx {
                p: geom.p,
                uv: geom.uv,
                n: geom.ns,
            });
            mat_id = mix_choice(a, geom.p, wo, *ids);
            guard += 1;
            if guard > 16 {
                break;
            }
        }
        let material = &scene.materials[mat_id as usize];
        let Some(mut bsdf) = material.bsdf(&mut geom) else {
            // Interface: continue through the surface without counting a bounce.
            skips += 1;
            if skips > 64 {
                break;
            }
            ray.o = spawn_origin(&geom, ray.d);
            continue;
        };
        if scene.settings.regularize && any_non_specular {
            bsdf.regularize();
        }
        if depth == max_depth {
            break;
        }
        depth += 1;
        let flags = bsdf.flags();
        if flags.is_non_specular() {
            l += beta * sample_ld(scene, &geom, &bsdf, wo, sampler, counts);
        }
        let uc = sampler.get_1d();
        let u = sampler.get_2d();
        let Some(bs) = bsdf.sample_f(wo, uc, u, TransportMode::Radiance, SampleFlags::ALL) else {
            break;
        };
        beta *= bs.f * bs.wi.dot(geom.ns).abs() / bs.pdf;
        let p_b = if bs.pdf_is_proportional {
            bsdf.pdf(wo, bs.wi, TransportMode::Radiance, SampleFlags::ALL)
        } else {
            bs.pdf
        };
        let specular = bs.is_specular();
        any_non_specular |= !specular;
        if bs.is_transmission() {
            eta_scale *= bs.eta * bs.eta;
        }
        prev = Prev {
            p: geom.p,
            pdf: p_b,
            specular,
        };
        ray = Ray {
            o: spawn_origin(&geom, bs.wi),
            d: bs.wi,
        };
        if !beta.is_finite() {
            break;
        }
        let rr = (beta * eta_scale).max_element();
        if rr < 1.0 && depth > 1 {
            let q = (1.0 - rr).max(0.0);
            if sampler.get_1d() < q {
                break;
            }
            beta /= 1.0 - q;
        }
    }
    l
}

/// Next-event estimation: sample a light, trace a shadow ray, weight by MIS.
fn sample_ld(
    scene: &Scene,
    geom: &SurfaceGeom,
    bsdf: &crate::bsdf::Bsdf,
    wo: Vec3,
    sampler: &mut Sampler,
    counts: &mut RayCounts,
) -> Vec3 {
    let ul = sampler.get_1d();
    let u = sampler.get_2d();
    let Some((li, pmf)) = scene.light_sampler.sample(ul) else {
        return Vec3::ZERO;
    };
    let light = &scene.lights[li];
    let Some(ls) = light.sample_li(geom.p, u) else {
        return Vec3::ZERO;
    };
    if ls.l == Vec3::ZERO || ls.pdf == 0.0 {
        return Vec3::ZERO;
    }
    let f = bsdf.f(wo, ls.wi, TransportMode::Radiance) * ls.wi.dot(geom.ns).abs();
    if f == Vec3::ZERO {
        return Vec3::ZERO;
    }
    let o = spawn_origin(geom, ls.wi);
    // Shadow rays run from just off the surface to just off the light's surface (as
    // pbrt's SpawnRayTo does), with the parameter in units of the whole segment.
    let (d, tmax) = if ls.dist.is_finite() {
        let target = geom.p + ls.wi * ls.dist;
        let target = if ls.n != Vec3::ZERO {
            offset_point(target, 0.0, ls.n, o - target)
        } else {
            target
        };
        (target - o, 1.0 - 1e-4)
    } else {
        (ls.wi, f32::INFINITY)
    };
    counts.shadow += 1;
    if scene.world.occluded(o, d, tmax) {
        return Vec3::ZERO;
    }
    let p_l = pmf * ls.pdf;
    if ls.delta {
        return ls.l * f / p_l;
    }
    let p_b = bsdf.pdf(wo, ls.wi, TransportMode::Radiance, SampleFlags::ALL);
    ls.l * f * power_heuristic(p_l, p_b) / p_l
}
