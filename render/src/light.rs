//! Lights: point, spot, distant, uniform and image-based infinite lights, and diffuse
//! area lights on shapes; their sampling for next-event estimation, and the power-based
//! light selection.

use crate::geometry::SurfaceGeom;
use crate::geometry::bilinear::BilinearPatch;
use crate::geometry::mesh::Tri;
use crate::geometry::quadric::Quadric;
use crate::imageio::{Image, WrapMode};
use crate::math::distribution::{AliasTable, PiecewiseConstant2D};
use crate::math::equal_area::{equal_area_sphere_to_square, equal_area_square_to_sphere};
use glam::{Mat3, Vec2, Vec3};
use std::f32::consts::PI;
use std::sync::Arc;

/// The geometry an area light emits from, kept with the light (a copy of the
/// primitive) so that light sampling needs nothing else of the scene's geometry.
#[derive(Clone, Debug)]
pub enum AreaGeom {
    /// One triangle of an emissive mesh.
    Triangle(Tri),
    /// A sphere or disk.
    Quadric(Box<Quadric>),
    /// A curved bilinear patch.
    Patch(Box<BilinearPatch>),
}

impl AreaGeom {
    /// World-space area.
    pub fn area(&self) -> f32 {
        match self {
            AreaGeom::Triangle(t) => t.area(),
            AreaGeom::Quadric(q) => q.area(),
            AreaGeom::Patch(p) => p.area(),
        }
    }

    /// Sample a point as seen from `p`: (point, normal, uv, solid-angle pdf).
    pub fn sample(&self, p: Vec3, u: Vec2) -> Option<(Vec3, Vec3, Vec2, f32)> {
        let to_solid_angle = |lp: Vec3, n: Vec3, pdf_a: f32| {
            let wi = lp - p;
            let cos = n.dot(-wi.normalize_or_zero()).abs();
            if cos == 0.0 || pdf_a == 0.0 {
                None
            } else {
                Some(pdf_a * wi.length_squared() / cos)
            }
        };
        match self {
            AreaGeom::Triangle(t) => {
                let (lp, n, uv) = t.sample(u);
                let area = t.area();
                if area == 0.0 {
                    return None;
                }
                Some((lp, n, uv, to_solid_angle(lp, n, 1.0 / area)?))
            }
            AreaGeom::Quadric(q) => {
                let (lp, n, pdf) = q.sample_from(p, u)?;
                let uv = q.interaction(q.to_object(lp)).uv;
                Some((lp, n, uv, pdf))
            }
            AreaGeom::Patch(q) => {
                let (lp, n, uv, pdf_a) = q.sample(u);
                Some((lp, n, uv, to_solid_angle(lp, n, pdf_a)?))
            }
        }
    }

    /// Solid-angle density of [`AreaGeom::sample`] from `p` for a ray that hit the shape
    /// at `hit`.
    pub fn pdf(&self, p: Vec3, hit: &SurfaceGeom) -> f32 {
        let wi = hit.p - p;
        let d2 = wi.length_squared();
        let cos = hit.n.dot(wi.normalize_or_zero()).abs();
        match self {
            AreaGeom::Triangle(t) => {
                let area = t.area();
                if area == 0.0 || cos == 0.0 {
                    0.0
                } else {
                    d2 / (cos * area)
                }
            }
            AreaGeom::Quadric(q) => q.pdf_from(p, hit.p, q.to_object(hit.p), hit.n),
            AreaGeom::Patch(q) => match q.intersect(p, wi.normalize_or_zero(), f32::INFINITY) {
                // Recover the patch parameters of the hit (uv may be remapped).
                Some((_, u, v)) if cos > 0.0 => q.pdf_area(u, v) * d2 / cos,
                _ => 0.0,
            },
        }
    }
}

/// An equal-area environment map with its importance-sampling tables.
#[derive(Clone, Debug)]
pub struct EnvMap {
    /// The (square) image.
    pub image: Arc<Image>,
    /// Multiplier.
    pub scale: f32,
    /// Light space from world space (rotation).
    pub light_from_world: Mat3,
    /// World space from light space.
    pub world_from_light: Mat3,
    /// Sampling density over the unit square, compensated (the average is subtracted so
    /// that light sampling concentrates where BSDF sampling is weak, as pbrt-v4 does when
    /// it combines both with MIS).
    pub distribution: PiecewiseConstant2D,
}

impl EnvMap {
    /// Build the sampling tables for `image`.
    pub fn new(image: Arc<Image>, scale: f32, world_from_light: Mat3) -> EnvMap {
        let mut d = image.rgb_average_weights();
        let avg = d.iter().map(|&v| v as f64).sum::<f64>() / d.len().max(1) as f64;
        for v in d.iter_mut() {
            *v = (*v - avg as f32).max(0.0);
        }
        if d.iter().all(|&v| v == 0.0) {
            d.iter_mut().for_each(|v| *v = 1.0);
        }
        let distribution =
            PiecewiseConstant2D::new(&d, image.width as usize, image.height as usize)
                .or_else(|| PiecewiseConstant2D::new(&[1.0], 1, 1))
                .expect("a constant distribution is always valid");
        EnvMap {
            image,
            scale,
            light_from_world: world_from_light.inverse(),
            world_from_light,
            distribution,
        }
    }

    /// Radiance arriving from world direction `w`.
    pub fn le(&self, w: Vec3) -> Vec3 {
        let wl = (self.light_from_world * w).normalize_or_zero();
        let uv = equal_area_sphere_to_square(wl);
        self.image
            .lookup_nearest_rgb(uv, WrapMode::OctahedralSphere)
            .max(Vec3::ZERO)
            * self.scale
    }

    /// Average radiance over the sphere (for power estimates).
    pub fn average(&self) -> Vec3 {
        let mut s = Vec3::ZERO;
        for y in 0..self.image.height {
            for x in 0..self.image.width {
                s += self.image.rgb(x, y).max(Vec3::ZERO);
            }
        }
        s / (self.image.width * self.image.height).max(1) as f32 * self.scale
    }
}

/// The kinds of light.
#[derive(Clone, Debug)]
pub enum LightKind {
    /// Isotropic point light.
    Point {
        /// Position.
        p: Vec3,
        /// Radiant intensity.
        i: Vec3,
    },
    /// Spotlight with pbrt-v4's smoothstep falloff.
    Spot {
        /// Position.
        p: Vec3,
        /// Light space (z = axis) from world space.
        light_from_world: Mat3,
        /// Intensity on the axis.
        i: Vec3,
        /// cos of the angle where falloff starts.
        cos_start: f32,
        /// cos of the cone angle.
        cos_end: f32,
    },
    /// Directional light.
    Distant {
        /// Unit direction towards the light.
        w: Vec3,
        /// Radiance.
        l: Vec3,
    },
    /// Constant environment.
    UniformInfinite {
        /// Radiance.
        l: Vec3,
    },
    /// Environment map.
    ImageInfinite(Box<EnvMap>),
    /// Diffuse emitter on a shape.
    Area {
        /// The emitting shape.
        shape: AreaGeom,
        /// Emitted radiance (scale applied).
        l: Vec3,
        /// Emits on both sides.
        two_sided: bool,
        /// Optional emission image, looked up by uv (scale applied via `l`).
        image: Option<Arc<Image>>,
    },
}

/// A light: its kind plus what the light sampler needs.
#[derive(Clone, Debug)]
pub struct Light {
    /// The light.
    pub kind: LightKind,
}

/// A sampled light contribution at a shading point.
#[derive(Clone, Copy, Debug)]
pub struct LightSample {
    /// Incident radiance (before the BSDF and cosine).
    pub l: Vec3,
    /// Unit direction from the shading point to the light.
    pub wi: Vec3,
    /// Density with respect to solid angle (1 for delta lights).
    pub pdf: f32,
    /// Distance to the light point (infinite for distant and environment lights).
    pub dist: f32,
    /// Surface normal at the light point (zero for point, distant and environment lights),
    /// so the shadow ray can stop just short of the light's surface.
    pub n: Vec3,
    /// A delta distribution (point, spot, distant): no MIS with BSDF sampling.
    pub delta: bool,
}

#[inline]
fn smoothstep(a: f32, b: f32, x: f32) -> f32 {
    if a == b {
        return if x < a { 0.0 } else { 1.0 };
    }
    let t = ((x - a) / (b - a)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

impl Light {
    /// Whether it is a point, spot or distant light.
    pub fn is_delta(&self) -> bool {
        matches!(
            self.kind,
            LightKind::Point { .. } | LightKind::Spot { .. } | LightKind::Distant { .. }
        )
    }

    /// Whether it lies at infinity (seen by rays that miss the scene).
    pub fn is_infinite(&self) -> bool {
        matches!(
            self.kind,
            LightKind::UniformInfinite { .. } | LightKind::ImageInfinite(_)
        )
    }

    /// Radiance arriving along a ray that escapes the scene in direction `w`.
    pub fn le(&self, w: Vec3) -> Vec3 {
        match &self.kind {
            LightKind::UniformInfinite { l } => *l,
            LightKind::ImageInfinite(e) => e.le(w),
            _ => Vec3::ZERO,
        }
    }

    /// Radiance emitted by an area light at a surface point with normal `n` and
    /// coordinates `uv`, towards direction `w`.
    pub fn l_area(&self, n: Vec3, uv: Vec2, w: Vec3) -> Vec3 {
        match &self.kind {
            LightKind::Area {
                l,
                two_sided,
                image,
                ..
            } => {
                if !*two_sided && n.dot(w) < 0.0 {
                    return Vec3::ZERO;
                }
                match image {
                    None => *l,
                    Some(img) => {
                        img.bilerp_rgb(Vec2::new(uv.x, 1.0 - uv.y), WrapMode::Clamp)
                            .max(Vec3::ZERO)
                            * *l
                    }
                }
            }
            _ => Vec3::ZERO,
        }
    }

    /// Sample incident light at `p`. Uniform environments return `None`: as in pbrt-v4
    /// they are left to BSDF sampling (MIS with an incomplete light pdf).
    pub fn sample_li(&self, p: Vec3, u: Vec2) -> Option<LightSample> {
        match &self.kind {
            LightKind::Point { p: lp, i } => {
                let d = *lp - p;
                let d2 = d.length_squared();
                if d2 == 0.0 {
                    return None;
                }
                let dist = d2.sqrt();
                Some(LightSample {
                    l: *i / d2,
                    wi: d / dist,
                    pdf: 1.0,
                    dist,
                    n: Vec3::ZERO,
                    delta: true,
                })
            }
            LightKind::Spot {
                p: lp,
                light_from_world,
                i,
                cos_start,
                cos_end,
            } => {
                let d = *lp - p;
                let d2 = d.length_squared();
                if d2 == 0.0 {
                    return None;
                }
                let dist = d2.sqrt();
                let wi = d / dist;
                let wl = (*light_from_world * -wi).normalize_or_zero();
                let f = smoothstep(*cos_end, *cos_start, wl.z);
                if f == 0.0 {
                    return None;
                }
                Some(LightSample {
                    l: *i * f / d2,
                    wi,
                    pdf: 1.0,
                    dist,
                    n: Vec3::ZERO,
                    delta: true,
                })
            }
            LightKind::Distant { w, l } => Some(LightSample {
                l: *l,
                wi: *w,
                pdf: 1.0,
                dist: f32::INFINITY,
                n: Vec3::ZERO,
                delta: true,
            }),
            LightKind::UniformInfinite { .. } => None,
            LightKind::ImageInfinite(e) => {
                let (uv, map_pdf) = e.distribution.sample_continuous(u);
                if map_pdf == 0.0 {
                    return None;
                }
                let wl = equal_area_square_to_sphere(uv);
                let wi = (e.world_from_light * wl).normalize();
                let l = e
                    .image
                    .lookup_nearest_rgb(uv, WrapMode::OctahedralSphere)
                    .max(Vec3::ZERO)
                    * e.scale;
                Some(LightSample {
                    l,
                    wi,
                    pdf: map_pdf / (4.0 * PI),
                    dist: f32::INFINITY,
                    n: Vec3::ZERO,
                    delta: false,
                })
            }
            LightKind::Area { shape, .. } => {
                let (lp, n, uv, pdf) = shape.sample(p, u)?;
                let d = lp - p;
                let d2 = d.length_squared();
                if pdf == 0.0 || d2 == 0.0 || !pdf.is_finite() {
                    return None;
                }
                let dist = d2.sqrt();
                let wi = d / dist;
                let l = self.l_area(n, uv, -wi);
                if l == Vec3::ZERO {
                    return None;
                }
                Some(LightSample {
                    l,
                    wi,
                    pdf,
                    dist,
                    n,
                    delta: false,
                })
            }
        }
    }

    /// Solid-angle density with which [`Light::sample_li`] at `p` picks direction `wi`,
    /// for a BSDF-sampled ray that reached this light (`hit`: the surface point, for area
    /// lights).
    pub fn pdf_li(&self, p: Vec3, wi: Vec3, hit: Option<&SurfaceGeom>) -> f32 {
        match &self.kind {
            LightKind::ImageInfinite(e) => {
                let wl = (e.light_from_world * wi).normalize_or_zero();
                e.distribution.pdf(equal_area_sphere_to_square(wl)) / (4.0 * PI)
            }
            LightKind::Area { shape, .. } => match hit {
                Some(h) => shape.pdf(p, h),
                None => 0.0,
            },
            _ => 0.0,
        }
    }

    /// Emitted power (average over channels), used to choose lights in proportion;
    /// `scene_radius` sizes the lights at infinity.
    pub fn power(&self, scene_radius: f32) -> f32 {
        let avg = |v: Vec3| (v.x + v.y + v.z) / 3.0;
        let r2 = scene_radius * scene_radius;
        match &self.kind {
            LightKind::Point { i, .. } => 4.0 * PI * avg(*i),
            LightKind::Spot {
                i,
                cos_start,
                cos_end,
                ..
            } => avg(*i) * 2.0 * PI * ((1.0 - cos_start) + (cos_start - cos_end) / 2.0),
            LightKind::Distant { l, .. } => PI * r2 * avg(*l),
            LightKind::UniformInfinite { l } => 4.0 * PI * PI * r2 * avg(*l),
            LightKind::ImageInfinite(e) => 4.0 * PI * PI * r2 * avg(e.average()),
            LightKind::Area {
                shape,
                l,
                two_sided,
                image,
            } => {
                let mut le = avg(*l);
                if let Some(img) = image {
                    let mut s = Vec3::ZERO;
                    for y in 0..img.height {
                        for x in 0..img.width {
                            s += img.rgb(x, y).max(Vec3::ZERO);
                        }
                    }
                    le *= avg(s) / (img.width * img.height).max(1) as f32;
                }
                PI * if *two_sided { 2.0 } else { 1.0 } * shape.area() * le
            }
        }
    }
}

/// Chooses lights in proportion to their power (pbrt-v4's `power` light sampler). Lights
/// that are never sampled directly (uniform environments) get probability zero.
#[derive(Clone, Debug)]
pub struct LightSampler {
    table: Option<AliasTable>,
    pmf: Vec<f32>,
}

impl LightSampler {
    /// Build from the lights' powers.
    pub fn new(lights: &[Light], scene_radius: f32) -> LightSampler {
        let mut w: Vec<f32> = lights
            .iter()
            .map(|l| match l.kind {
                LightKind::UniformInfinite { .. } => 0.0,
                _ => l.power(scene_radius).max(0.0),
            })
            .collect();
        if w.iter().all(|&x| x == 0.0 || !x.is_finite()) {
            for (x, l) in w.iter_mut().zip(lights) {
                *x = if matches!(l.kind, LightKind::UniformInfinite { .. }) {
                    0.0
                } else {
                    1.0
                };
            }
        }
        for x in w.iter_mut() {
            if !x.is_finite() {
                *x = 0.0;
            }
        }
        let table = AliasTable::new(&w);
        let pmf = (0..lights.len())
            .map(|i| table.as_ref().map(|t| t.pmf(i)).unwrap_or(0.0))
            .collect();
        LightSampler { table, pmf }
    }

    /// Choose a light: (index, probability).
    pub fn sample(&self, u: f32) -> Option<(usize, f32)> {
        let t = self.table.as_ref()?;
        let (i, p, _) = t.sample(u);
        if p > 0.0 { Some((i, p)) } else { None }
    }

    /// Probability of choosing light `i`.
    pub fn pmf(&self, i: usize) -> f32 {
        self.pmf.get(i).copied().unwrap_or(0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spot_falloff_and_point_falloff() {
        let s = Light {
            kind: LightKind::Spot {
                p: Vec3::new(0.0, 0.0, 2.0),
                light_from_world: Mat3::from_cols(Vec3::X, -Vec3::Y, -Vec3::Z),
                i: Vec3::ONE,
                cos_start: 25f32.to_radians().cos(),
                cos_end: 30f32.to_radians().cos(),
            },
        };
        // Straight below: full intensity / d².
        let ls = s.sample_li(Vec3::ZERO, Vec2::ZERO).unwrap();
        assert!((ls.l.x - 0.25).abs() < 1e-6 && ls.delta);
        // Outside the cone: nothing.
        assert!(s.sample_li(Vec3::new(5.0, 0.0, 0.0), Vec2::ZERO).is_none());
        let p = Light {
            kind: LightKind::Point {
                p: Vec3::new(0.0, 3.0, 4.0),
                i: Vec3::splat(10.0),
            },
        };
        let ls = p.sample_li(Vec3::ZERO, Vec2::ZERO).unwrap();
        assert!((ls.l.x - 0.4).abs() < 1e-6 && (ls.dist - 5.0).abs() < 1e-6);
    }

    #[test]
    fn env_map_sampling_matches_its_pdf() {
        // A 2x2 map, bright in one texel: the sampled radiance/pdf estimator of the
        // irradiance-free integral ∫ Le dω must equal the map's mean × 4π.
        let px = vec![8.0, 8.0, 8.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0];
        let img = Arc::new(Image::new(2, 2, 3, px).unwrap());
        let e = EnvMap::new(img, 1.0, Mat3::IDENTITY);
        let light = Light {
            kind: LightKind::ImageInfinite(Box::new(e)),
        };
        let n = 256;
        let mut est = 0.0f64;
        for i in 0..n {
            for j in 0..n {
                let u = Vec2::new((i as f32 + 0.5) / n as f32, (j as f32 + 0.5) / n as f32);
                if let Some(ls) = light.sample_li(Vec3::ZERO, u) {
                    assert!((light.pdf_li(Vec3::ZERO, ls.wi, None) - ls.pdf).abs() < 1e-3 * ls.pdf);
                    assert!((light.le(ls.wi) - ls.l).length() < 1e-5);
                    est += (ls.l.x / ls.pdf) as f64 / (n * n) as f64;
                }
            }
        }
        // The compensated distribution only samples where Le exceeds the mean, so the
        // estimate covers that part: (8 - 0) texel at 4π/4 sr = 8π.
        assert!(
            (est - 8.0 * PI as f64).abs() < 0.05 * 8.0 * PI as f64,
            "{est}"
        );
    }

    #[test]
    fn light_sampler_follows_power() {
        let lights = vec![
            Light {
                kind: LightKind::Point {
                    p: Vec3::ZERO,
                    i: Vec3::ONE,
                },
            },
            Light {
                kind: LightKind::Point {
                    p: Vec3::ZERO,
                    i: Vec3::splat(3.0),
                },
            },
            Light {
                kind: LightKind::UniformInfinite { l: Vec3::ONE },
            },
        ];
        let s = LightSampler::new(&lights, 10.0);
        assert!((s.pmf(0) - 0.25).abs() < 1e-6);
        assert!((s.pmf(1) - 0.75).abs() < 1e-6);
        assert_eq!(s.pmf(2), 0.0);
    }
}
