//! The path tracer: next-event estimation with multiple importance sampling (power
//! heuristic) between light and BSDF sampling, Russian roulette, and pbrt-v4's
//! treatment of specular bounces, emitters and the environment.
//!
//! It is written as a state machine over [`PathState`] — start at the camera, then
//! [`on_hit`] or [`on_miss`] for each traced ray — so that the single-process loop
//! ([`li`]) and the distributed renderer, which traces each ray wherever its treelet
//! lives, run exactly the same arithmetic.

use crate::bsdf::{SampleFlags, TransportMode};
use crate::camera::Ray;
use crate::geometry::SurfaceGeom;
use crate::light::{Light, LightSampler};
use crate::material::{Material, MaterialKind, mix_choice};
use crate::math::warp::power_heuristic;
use crate::sampler::Sampler;
use crate::scene::{RenderSettings, Scene};
use crate::texture::TexCtx;
use glam::{UVec2, Vec2, Vec3};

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

/// Everything a path carries from one vertex to the next: the state a ray needs to be
/// continued anywhere (the distributed renderer ships it with the ray).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PathState {
    /// Pixel (full-resolution raster coordinates).
    pub pixel: UVec2,
    /// Sample index in the pixel.
    pub sample: u32,
    /// Next sampler dimension.
    pub dim: u32,
    /// The camera sample's filter weight (multiplies every contribution).
    pub weight: f32,
    /// Path throughput.
    pub beta: Vec3,
    /// Bounces so far.
    pub depth: u32,
    /// Interface crossings without a bounce (a guard against endless loops).
    pub skips: u32,
    /// Product of squared relative indices of refraction crossed (for Russian roulette).
    pub eta_scale: f32,
    /// Whether any bounce so far was non-specular (enables regularisation).
    pub any_non_specular: bool,
    /// Position of the previous vertex (for MIS of emission found by BSDF sampling).
    pub prev_p: Vec3,
    /// BSDF density of the direction that left the previous vertex.
    pub prev_pdf: f32,
    /// Whether that direction was sampled from a delta lobe (or it is the camera ray).
    pub prev_specular: bool,
}

/// A shadow ray of next-event estimation: if nothing blocks `o + t d` for `t` in
/// `(0, tmax)`, the path gains `l`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ShadowRay {
    /// Origin.
    pub o: Vec3,
    /// Direction (not normalised: `tmax` is in its units).
    pub d: Vec3,
    /// End of the tested segment.
    pub tmax: f32,
    /// Contribution (weighted throughput × light × BSDF × MIS), before the filter weight.
    pub l: Vec3,
}

/// What one path vertex produces.
#[derive(Clone, Copy, Debug, Default)]
pub struct HitOutcome {
    /// Emission seen at the vertex (× throughput, MIS-weighted).
    pub emitted: Vec3,
    /// The next-event estimation ray, if any.
    pub shadow: Option<ShadowRay>,
    /// The continued path, unless it ends here.
    pub next: Option<(Ray, PathState)>,
}

/// What shading needs of a scene: everything except its geometry.
#[derive(Clone, Copy)]
pub struct Shading<'a> {
    /// Materials.
    pub materials: &'a [Material],
    /// Lights.
    pub lights: &'a [Light],
    /// Light selection.
    pub light_sampler: &'a LightSampler,
    /// Lights at infinity.
    pub infinite_lights: &'a [u32],
    /// Depth, seed, regularisation.
    pub settings: &'a RenderSettings,
}

impl Scene {
    /// The shading half of the scene.
    pub fn shading(&self) -> Shading<'_> {
        Shading {
            materials: &self.materials,
            lights: &self.lights,
            light_sampler: &self.light_sampler,
            infinite_lights: &self.infinite_lights,
            settings: &self.settings,
        }
    }

    /// The camera ray of sample `index` of `pixel` with the path's initial state.
    pub fn camera_path(&self, pixel: UVec2, index: u32) -> (Ray, PathState) {
        camera_path(
            &self.camera,
            &self.film.filter,
            &self.settings,
            pixel,
            index,
        )
    }
}

/// The camera ray of sample `index` of `pixel` with the path's initial state (also used
/// by distributed workers, which hold a camera but no [`Scene`]).
pub fn camera_path(
    camera: &crate::camera::PerspectiveCamera,
    filter: &crate::film::Filter,
    settings: &RenderSettings,
    pixel: UVec2,
    index: u32,
) -> (Ray, PathState) {
    let mut sampler = Sampler::new(pixel, index, settings.seed, 0);
    let (offset, w) = filter.sample(sampler.get_2d());
    let u_lens = sampler.get_2d();
    let p_film = pixel.as_vec2() + Vec2::splat(0.5) + offset;
    let ray = camera.generate_ray(p_film, u_lens);
    let st = PathState {
        pixel,
        sample: index,
        dim: sampler.dimension(),
        weight: w,
        beta: Vec3::ONE,
        depth: 0,
        skips: 0,
        eta_scale: 1.0,
        any_non_specular: false,
        prev_p: ray.o,
        prev_pdf: 0.0,
        prev_specular: true,
    };
    (ray, st)
}

/// A ray of the path escaped the scene in direction `d`: the environment's contribution.
pub fn on_miss(sh: &Shading, st: &PathState, d: Vec3) -> Vec3 {
    let mut l = Vec3::ZERO;
    for &li in sh.infinite_lights {
        let light = &sh.lights[li as usize];
        let le = light.le(d);
        if le == Vec3::ZERO {
            continue;
        }
        if st.depth == 0 || st.prev_specular {
            l += st.beta * le;
        } else {
            let p_l = sh.light_sampler.pmf(li as usize) * light.pdf_li(st.prev_p, d, None);
            l += st.beta * le * power_heuristic(st.prev_pdf, p_l);
        }
    }
    l
}

/// The path's ray hit surface `geom` (world space) with `material` and, if emissive,
/// `light`: emission, next-event estimation and the next bounce.
pub fn on_hit(
    sh: &Shading,
    st: &PathState,
    ray: &Ray,
    mut geom: SurfaceGeom,
    material: u32,
    light: Option<u32>,
) -> HitOutcome {
    let mut out = HitOutcome::default();
    let wo = -ray.d;
    if let Some(li) = light {
        let l = &sh.lights[li as usize];
        let le = l.l_area(geom.n, geom.uv, wo);
        if le != Vec3::ZERO {
            if st.depth == 0 || st.prev_specular {
                out.emitted = st.beta * le;
            } else {
                let p_l =
                    sh.light_sampler.pmf(li as usize) * l.pdf_li(st.prev_p, ray.d, Some(&geom));
                out.emitted = st.beta * le * power_heuristic(st.prev_pdf, p_l);
            }
        }
    }
    // Resolve mix materials (pbrt picks one by a hash of the point and direction).
    let mut mat_id = material;
    let mut guard = 0;
    while let MaterialKind::Mix(ids, amount) = &sh.materials[mat_id as usize].kind {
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
    let mut st = *st;
    let Some(mut bsdf) = sh.materials[mat_id as usize].bsdf(&mut geom) else {
        // Interface: continue through the surface without counting a bounce.
        st.skips += 1;
        if st.skips <= 64 {
            out.next = Some((
                Ray {
                    o: spawn_origin(&geom, ray.d),
                    d: ray.d,
                },
                st,
            ));
        }
        return out;
    };
    if sh.settings.regularize && st.any_non_specular {
        bsdf.regularize();
    }
    if st.depth == sh.settings.max_depth {
        return out;
    }
    st.depth += 1;
    let mut sampler = Sampler::new(st.pixel, st.sample, sh.settings.seed, st.dim);
    if bsdf.flags().is_non_specular() {
        out.shadow = sample_ld(sh, &geom, &bsdf, wo, &mut sampler).map(|mut s| {
            s.l *= st.beta;
            s
        });
    }
    let uc = sampler.get_1d();
    let u = sampler.get_2d();
    let Some(bs) = bsdf.sample_f(wo, uc, u, TransportMode::Radiance, SampleFlags::ALL) else {
        return out;
    };
    st.beta *= bs.f * bs.wi.dot(geom.ns).abs() / bs.pdf;
    let p_b = if bs.pdf_is_proportional {
        bsdf.pdf(wo, bs.wi, TransportMode::Radiance, SampleFlags::ALL)
    } else {
        bs.pdf
    };
    let specular = bs.is_specular();
    st.any_non_specular |= !specular;
    if bs.is_transmission() {
        st.eta_scale *= bs.eta * bs.eta;
    }
    // The ray leaves along the sampled direction snapped to the direction grid (so it
    // travels in 4 bytes, see crate::direction); the throughput above is the sample's.
    let d = crate::direction::snap(bs.wi);
    let next = Ray {
        o: spawn_origin(&geom, d),
        d,
    };
    // The MIS reference point is the spawned origin (within the point's rounding error
    // of the surface point): then a ray in flight need not carry it.
    st.prev_p = next.o;
    st.prev_pdf = p_b;
    st.prev_specular = specular;
    if !st.beta.is_finite() {
        return out;
    }
    let rr = (st.beta * st.eta_scale).max_element();
    if rr < 1.0 && st.depth > 1 {
        let q = (1.0 - rr).max(0.0);
        if sampler.get_1d() < q {
            return out;
        }
        st.beta /= 1.0 - q;
    }
    st.dim = sampler.dimension();
    out.next = Some((next, st));
    out
}

/// Next-event estimation: sample a light and set up the shadow ray (the caller traces
/// it); the contribution is MIS-weighted.
fn sample_ld(
    sh: &Shading,
    geom: &SurfaceGeom,
    bsdf: &crate::bsdf::Bsdf,
    wo: Vec3,
    sampler: &mut Sampler,
) -> Option<ShadowRay> {
    let ul = sampler.get_1d();
    let u = sampler.get_2d();
    let (li, pmf) = sh.light_sampler.sample(ul)?;
    let light = &sh.lights[li];
    let ls = light.sample_li(geom.p, u)?;
    if ls.l == Vec3::ZERO || ls.pdf == 0.0 {
        return None;
    }
    let f = bsdf.f(wo, ls.wi, TransportMode::Radiance) * ls.wi.dot(geom.ns).abs();
    if f == Vec3::ZERO {
        return None;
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
    let p_l = pmf * ls.pdf;
    let l = if ls.delta {
        ls.l * f / p_l
    } else {
        let p_b = bsdf.pdf(wo, ls.wi, TransportMode::Radiance, SampleFlags::ALL);
        ls.l * f * power_heuristic(p_l, p_b) / p_l
    };
    Some(ShadowRay { o, d, tmax, l })
}

/// The radiance of one path, traced in this process from its camera ray.
pub fn li(scene: &Scene, ray: Ray, st: PathState, counts: &mut RayCounts) -> Vec3 {
    let sh = scene.shading();
    let (mut ray, mut st) = (ray, st);
    let mut l = Vec3::ZERO;
    loop {
        counts.closest += 1;
        let Some(hit) = scene.world.intersect(ray.o, ray.d, f32::INFINITY) else {
            l += on_miss(&sh, &st, ray.d);
            break;
        };
        let s = scene.world.surface(&hit);
        let out = on_hit(&sh, &st, &ray, s.geom, s.attrs.material, s.light);
        l += out.emitted;
        if let Some(sr) = out.shadow {
            counts.shadow += 1;
            if !scene.world.occluded(sr.o, sr.d, sr.tmax) {
                l += sr.l;
            }
        }
        match out.next {
            Some((r, s2)) => {
                ray = r;
                st = s2;
            }
            None => break,
        }
    }
    l
}
