//! rayfarm's render core: the pbrt-v4 scene loader, BVHs, the path tracer and the film.
//! Everything here is deterministic: the image depends only on the scene and settings,
//! never on thread count or scheduling, which is what the distributed renderer relies on.

pub mod accel;
pub mod bsdf;
pub mod builder;
pub mod camera;
pub mod diag;
pub mod direction;
pub mod distributed;
pub mod film;
pub mod fits;
pub mod geometry;
pub mod heap;
pub mod imageio;
pub mod integrator;
pub mod light;
pub mod material;
pub mod math;
pub mod parse;
pub mod prepared;
pub mod progressive;
pub mod render;
pub mod sampler;
pub mod scene;
pub mod shared;
pub mod spectrum;
pub mod texture;
pub mod world;

#[cfg(test)]
mod test_scenes;
