//! Loop subdivision surfaces with the semantics of pbrt-v4's `Shape "loopsubdiv"`.
//!
//! The killeroo reference scenes were rendered by pbrt-v4, so the tessellation has to be
//! pbrt's, not just "a" Loop surface. What pbrt does (learned from its
//! `src/pbrt/util/loopsubdiv.cpp`; this is an independent implementation):
//!
//! * Each level splits every triangle into four. Even (old) vertices: interior
//!   `(1 - n*beta) p + beta * sum(one-ring)` with `beta = 3/16` for valence 3 and
//!   `3/(8n)` otherwise (pbrt also uses 1/16 for "regular" vertices, the same number);
//!   boundary `3/4 p + 1/8 (a + b)` with `a`, `b` the two boundary neighbours. Odd (edge)
//!   vertices: interior `3/8 (a + b) + 1/8 (c + d)`, boundary edges at the midpoint.
//! * After the last level (also for `levels` 0) every vertex is moved to its limit
//!   position: interior with `gamma = 1/(n + 3/(8 beta))` in the one-ring mask, boundary
//!   with `3/5 p + 1/5 (a + b)` (pbrt's choice; the exact cubic B-spline limit would be
//!   1/6, 2/3, 1/6).
//! * Shading normals are `S x T` from tangent masks applied to the *limit* positions:
//!   interior `S = sum cos(2 pi j/n) r_j`, `T = sum sin(2 pi j/n) r_j` over pbrt's ring
//!   order; boundary `S = r_last - r_0` and `T` by valence (2: `r0 + r1 - 2p`; 3:
//!   `r1 - p`; 4: `-r0 + 2 r1 + 2 r2 - r3 - 2p`; otherwise the `sin(k pi/(n-1))` mask,
//!   negated).
//!
//! Orientation: pbrt walks the one-ring clockwise (for counter-clockwise faces), so its
//! normals point to the side from which the triangles appear **clockwise**, i.e. opposite
//! to `(p1 - p0) x (p2 - p0)`. Because a loopsubdiv mesh carries shading normals, pbrt's
//! triangle flips its geometric normal to the shading normal's side (orientation
//! "authoritative"), so this is the surface's outside for area lights and media.
//! `ReverseOrientation` negates the normals (in pbrt's `TriangleMesh` constructor, after
//! transforming them with the inverse transpose); a handedness-swapping transform has no
//! extra effect on the final side. Those transforms are the caller's job: this module
//! works in object space.

mod topology;

#[cfg(test)]
mod tests;

use glam::Vec3;

use self::topology::Topology;

/// Upper bound on output triangles, so absurd `levels` values fail cleanly instead of
/// exhausting memory (each level multiplies the triangle count by four; 2^26 triangles
/// need about 2.5 GB at the last level).
pub const MAX_OUTPUT_TRIANGLES: usize = 1 << 26;

/// The refined, limit-projected triangle mesh a `loopsubdiv` shape stands for; the
/// renderer turns it into an ordinary smooth-shaded triangle mesh.
#[derive(Debug, Clone, PartialEq)]
pub struct SubdivMesh {
    /// Limit-surface positions, object space.
    pub positions: Vec<Vec3>,
    /// Unit shading normals per vertex, pbrt's sign (see the module docs: opposite to the
    /// counter-clockwise face normal). A vertex whose tangents degenerate gets the
    /// normalised sum of its fan's face normals (same sign), and the zero vector only if
    /// all those faces have zero area.
    pub normals: Vec<Vec3>,
    /// The same normals unnormalised, exactly as pbrt stores them (`S x T`, zero where the
    /// tangents degenerate). pbrt interpolates these barycentrically and normalises after,
    /// so a vertex with a long `S x T` pulls harder: to reproduce pbrt's shading normals
    /// give the renderer these, not [`SubdivMesh::normals`]. On killeroo at level 3 the
    /// two differ by more than 1 degree at 1% of triangle centroids (up to ~40 degrees
    /// next to near-degenerate vertices).
    pub pbrt_normals: Vec<Vec3>,
    /// Three vertex indices per triangle, with the input's winding.
    pub indices: Vec<u32>,
}

/// Why a `loopsubdiv` control mesh was rejected; the messages name pbrt's parameter names
/// (`P`, `indices`) so they point at the scene file's fields.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SubdivError {
    /// pbrt requires `indices` too ("Vertex indices "indices" not provided").
    #[error("loopsubdiv: \"indices\" is empty")]
    NoIndices,
    /// pbrt requires `P` too ("Vertex positions "P" not provided").
    #[error("loopsubdiv: \"P\" is empty")]
    NoPositions,
    /// pbrt silently drops trailing indices here; we reject them as a likely file error.
    #[error("loopsubdiv: \"indices\" has {count} entries, which is not a multiple of 3")]
    IndexCountNotMultipleOf3 {
        /// Length of `indices`.
        count: usize,
    },
    /// An index that names no point (pbrt does not check and reads out of bounds).
    #[error(
        "loopsubdiv: \"indices\"[{position}] = {index} is out of range (\"P\" has {vertex_count} points)"
    )]
    IndexOutOfRange {
        /// Position in `indices`.
        position: usize,
        /// The offending value.
        index: u32,
        /// Number of points in `P`.
        vertex_count: usize,
    },
    /// A used point with a NaN or infinite coordinate.
    #[error("loopsubdiv: \"P\"[{index}] = {value} is not finite")]
    NonFinitePosition {
        /// Point index in `P`.
        index: usize,
        /// Its value.
        value: Vec3,
    },
    /// A triangle that uses one point twice (its topology is undefined).
    #[error(
        "loopsubdiv: triangle {face} (\"indices\"[{}..{}]) uses point {vertex} more than once",
        3 * face,
        3 * face + 3
    )]
    DegenerateTriangle {
        /// Triangle number.
        face: usize,
        /// The repeated point index.
        vertex: u32,
    },
    /// An edge shared by more than two triangles.
    #[error(
        "loopsubdiv: the edge between points {a} and {b} is shared by {count} triangles (at most 2 allowed)"
    )]
    NonManifoldEdge {
        /// Smaller point index of the edge.
        a: u32,
        /// Larger point index of the edge.
        b: u32,
        /// Number of triangles using it.
        count: usize,
    },
    /// Two neighbouring triangles wound in opposite senses.
    #[error(
        "loopsubdiv: triangles {face_a} and {face_b} both run from point {from} to point {to} (inconsistent orientation)"
    )]
    InconsistentOrientation {
        /// First triangle.
        face_a: usize,
        /// Second triangle.
        face_b: usize,
        /// Edge start point (both traverse it this way).
        from: u32,
        /// Edge end point.
        to: u32,
    },
    /// The requested level count would exceed [`MAX_OUTPUT_TRIANGLES`].
    #[error(
        "loopsubdiv: \"levels\" {levels} on {triangles} triangles exceeds the limit of {limit} output triangles"
    )]
    TooLarge {
        /// Input triangle count.
        triangles: usize,
        /// Requested levels.
        levels: u32,
        /// [`MAX_OUTPUT_TRIANGLES`].
        limit: usize,
    },
    /// An allocation failed.
    #[error("loopsubdiv: out of memory allocating {count} {what}")]
    OutOfMemory {
        /// What was being allocated.
        what: &'static str,
        /// How many items.
        count: usize,
    },
    /// A broken internal invariant (a bug in this module, not in the scene).
    #[error("loopsubdiv: internal error: {0}")]
    Internal(&'static str),
}

/// Loop's even-vertex weight, pbrt's choice: 3/16 for valence 3, else 3/(8n).
fn beta(valence: usize) -> f32 {
    if valence == 3 {
        3.0 / 16.0
    } else {
        3.0 / (8.0 * valence as f32)
    }
}

/// Weight of the one-ring in the interior limit mask.
fn loop_gamma(valence: usize) -> f32 {
    1.0 / (valence as f32 + 3.0 / (8.0 * beta(valence)))
}

/// Subdivides a `loopsubdiv` control mesh `levels` times and projects it to the limit
/// surface, as pbrt-v4 does for `Shape "loopsubdiv"` (`integer levels`, default 3;
/// `point3 P`; `integer indices`). Negative pbrt `levels` behave like 0 and must be
/// clamped by the caller; `levels` 0 still projects to the limit surface.
///
/// The mesh must be edge-manifold, consistently oriented and free of triangles that
/// repeat a point; unused points are allowed and dropped. Vertices whose faces form
/// several fans are accepted and, like in pbrt, smoothed using one fan only.
pub fn loop_subdivide(
    levels: u32,
    positions: &[Vec3],
    indices: &[u32],
) -> Result<SubdivMesh, SubdivError> {
    let mut topo = Topology::from_input(positions, indices)?;
    let triangles = topo.tris.len();
    if levels >= 32 || (triangles as u128) << (2 * levels) > MAX_OUTPUT_TRIANGLES as u128 {
        return Err(SubdivError::TooLarge {
            triangles,
            levels,
            limit: MAX_OUTPUT_TRIANGLES,
        });
    }
    for _ in 0..levels {
        topo = topo.refine()?;
    }
    limit_mesh(&topo)
}

/// Pushes the final level to the limit surface and computes pbrt's normals.
fn limit_mesh(topo: &Topology) -> Result<SubdivMesh, SubdivError> {
    let nv = topo.pos.len();
    let mut ring = Vec::with_capacity(16);
    let mut faces = Vec::with_capacity(16);

    let mut limit: Vec<Vec3> = topology::try_vec(nv, "positions")?;
    for v in 0..nv {
        topo.ring(v as u32, &mut ring, &mut faces)?;
        let p = topo.pos[v];
        limit.push(if topo.boundary[v] {
            topology::weight_boundary(p, &topo.pos, &ring, 1.0 / 5.0)
        } else {
            topology::weight_one_ring(p, &topo.pos, &ring, loop_gamma(ring.len()))
        });
    }

    let mut normals: Vec<Vec3> = topology::try_vec(nv, "normals")?;
    let mut pbrt_normals: Vec<Vec3> = topology::try_vec(nv, "normals")?;
    for v in 0..nv {
        topo.ring(v as u32, &mut ring, &mut faces)?;
        let n = tangent_cross(limit[v], &limit, &ring, topo.boundary[v]);
        pbrt_normals.push(n);
        normals.push(robust_normalize(n).unwrap_or_else(|| fan_normal(topo, &limit, &faces)));
    }

    let mut indices: Vec<u32> = topology::try_vec(3 * topo.tris.len(), "indices")?;
    indices.extend(topo.tris.iter().flatten());
    Ok(SubdivMesh {
        positions: limit,
        normals,
        pbrt_normals,
        indices,
    })
}

/// pbrt's `Cross(S, T)` at a vertex with limit position `p`. The masks' weights sum to
/// zero, so they are applied to `r - p` (same value as pbrt's absolute sums, with less
/// cancellation error).
fn tangent_cross(p: Vec3, pos: &[Vec3], ring: &[u32], boundary: bool) -> Vec3 {
    let n = ring.len();
    let r = |i: usize| pos[ring[i] as usize] - p;
    let (s, t) = if !boundary {
        let mut s = Vec3::ZERO;
        let mut t = Vec3::ZERO;
        for j in 0..n {
            let angle = 2.0 * std::f32::consts::PI * j as f32 / n as f32;
            s += angle.cos() * r(j);
            t += angle.sin() * r(j);
        }
        (s, t)
    } else {
        let s = r(n - 1) - r(0);
        let t = match n {
            2 => r(0) + r(1),
            3 => r(1),
            4 => -r(0) + 2.0 * r(1) + 2.0 * r(2) - r(3),
            _ => {
                let theta = std::f32::consts::PI / (n - 1) as f32;
                let mut t = theta.sin() * (r(0) + r(n - 1));
                for k in 1..n - 1 {
                    t += (2.0 * theta.cos() - 2.0) * (k as f32 * theta).sin() * r(k);
                }
                -t
            }
        };
        (s, t)
    };
    s.cross(t)
}

/// Unit vector along `v`, immune to over/underflow of the squared length; `None` when
/// `v` is zero or not finite.
fn robust_normalize(v: Vec3) -> Option<Vec3> {
    let m = v.abs().max_element();
    if !(m > 0.0 && m.is_finite()) {
        return None;
    }
    let u = (v / m).normalize_or_zero();
    (u != Vec3::ZERO).then_some(u)
}

/// Fallback normal: area-weighted face normals of the vertex's fan, with pbrt's sign.
fn fan_normal(topo: &Topology, pos: &[Vec3], faces: &[u32]) -> Vec3 {
    let mut sum = Vec3::ZERO;
    for &f in faces {
        let [a, b, c] = topo.tris[f as usize].map(|i| pos[i as usize]);
        sum -= (b - a).cross(c - a);
    }
    robust_normalize(sum).unwrap_or(Vec3::ZERO)
}
