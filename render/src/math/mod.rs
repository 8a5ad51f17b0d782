//! Small math shared across the renderer: hashing, warps, the equal-area sphere mapping
//! and sampling distributions.

pub mod distribution;
pub mod equal_area;
pub mod hash;
pub mod warp;
