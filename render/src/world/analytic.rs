//! A small set of boxed primitives (the analytic shapes of a BLAS, or the instances of
//! the top level): a flat list with box tests when there are few, a binary BVH otherwise.

use crate::geometry::Bounds;
use glam::{Vec3, Vec3A};
use obvhs::bvh2::Bvh2;

/// The analytic shapes of a BLAS: few in practice, so a flat list with box tests, or a
/// binary BVH when there are many.
pub(crate) struct AnalyticSet {
    pub(crate) bounds: Vec<Bounds>,
    bvh: Option<Bvh2>,
}

impl AnalyticSet {
    pub(crate) fn new(bounds: Vec<Bounds>) -> AnalyticSet {
        let bvh = if bounds.len() > 8 {
            let aabbs: Vec<obvhs::aabb::Aabb> = bounds
                .iter()
                .map(|b| obvhs::aabb::Aabb::new(Vec3A::from(b.min), Vec3A::from(b.max)))
                .collect();
            let mut t = std::time::Duration::ZERO;
            Some(obvhs::bvh2::builder::build_bvh2(
                &aabbs,
                obvhs::BvhBuildParams::fast_build(),
                &mut t,
            ))
        } else {
            None
        };
        AnalyticSet { bounds, bvh }
    }

    /// Visit candidate primitives along the ray; `f(prim, tmax) -> Option<t>` tests one
    /// and returns its hit distance. Returns the closest accepted (t, prim), or stops at
    /// the first hit when `any`.
    pub(crate) fn visit(
        &self,
        o: Vec3,
        d: Vec3,
        tmax: f32,
        any: bool,
        f: &mut dyn FnMut(usize, f32) -> Option<f32>,
    ) -> Option<(f32, usize)> {
        let mut best: Option<(f32, usize)> = None;
        let mut tmax = tmax;
        match &self.bvh {
            None => {
                let inv = d.recip();
                for (i, b) in self.bounds.iter().enumerate() {
                    if b.intersect(o, inv, tmax).is_none() {
                        continue;
                    }
                    if let Some(t) = f(i, tmax) {
                        tmax = t;
                        best = Some((t, i));
                        if any {
                            break;
                        }
                    }
                }
            }
            Some(bvh) => {
                let ray = obvhs::ray::Ray::new(Vec3A::from(o), Vec3A::from(d), 0.0, tmax);
                let mut closure = |r: &obvhs::ray::Ray, id: usize| -> f32 {
                    let prim = bvh.primitive_indices[id] as usize;
                    match f(prim, r.tmax) {
                        Some(t) => {
                            best = Some((t, prim));
                            t
                        }
                        None => f32::INFINITY,
                    }
                };
                if any {
                    bvh.ray_traverse_miss(ray, &mut closure);
                } else {
                    let mut h = obvhs::ray::RayHit::none();
                    bvh.ray_traverse(ray, &mut h, &mut closure);
                }
            }
        }
        best
    }
}
