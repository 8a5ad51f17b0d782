//! Flat-array triangle topology used by the Loop subdivision: per-face vertex triples,
//! per-face edge neighbours and per-vertex start faces. It plays the role of pbrt's
//! pointer-based `SDFace`/`SDVertex` graph without per-vertex heap objects.

use glam::Vec3;

use super::SubdivError;

/// "No face": marks a boundary edge in [`Topology::nbr`].
pub(super) const NONE: u32 = u32::MAX;

/// Next corner of a triangle (pbrt's `NEXT`).
pub(super) const NEXT: [usize; 3] = [1, 2, 0];
/// Previous corner of a triangle (pbrt's `PREV`).
pub(super) const PREV: [usize; 3] = [2, 0, 1];

/// One level of the subdivision mesh.
///
/// Invariants (established by [`Topology::from_input`] and kept by refinement): no face
/// repeats a vertex; every undirected edge belongs to one or two faces; two faces sharing
/// an edge traverse it in opposite directions; every vertex is used by some face.
pub(super) struct Topology {
    /// Control-point positions of this level.
    pub pos: Vec<Vec3>,
    /// Vertex indices of each face, in the input winding.
    pub tris: Vec<[u32; 3]>,
    /// `nbr[f][k]` is the face across edge `tris[f][k] -> tris[f][NEXT[k]]`, or [`NONE`].
    pub nbr: Vec<[u32; 3]>,
    /// A face containing each vertex. Walks around a vertex start here, so for a vertex
    /// whose faces form several fans (a non-manifold vertex) only this face's fan is used,
    /// exactly as pbrt's `SDVertex::startFace` does.
    pub start: Vec<u32>,
    /// Whether the start face's fan around the vertex is open (the vertex is on a boundary).
    pub boundary: Vec<bool>,
}

/// Allocates an empty vector for `n` items, reporting failure instead of aborting.
pub(super) fn try_vec<T>(n: usize, what: &'static str) -> Result<Vec<T>, SubdivError> {
    let mut v = Vec::new();
    v.try_reserve_exact(n)
        .map_err(|_| SubdivError::OutOfMemory { what, count: n })?;
    Ok(v)
}

fn internal(what: &'static str) -> SubdivError {
    SubdivError::Internal(what)
}

impl Topology {
    /// Validates the user's mesh and builds level 0.
    ///
    /// Unreferenced points are dropped (pbrt would crash on them); the remaining points
    /// keep their relative order, so for meshes without unused points the output vertex
    /// numbering matches pbrt's.
    pub fn from_input(positions: &[Vec3], indices: &[u32]) -> Result<Self, SubdivError> {
        if indices.is_empty() {
            return Err(SubdivError::NoIndices);
        }
        if positions.is_empty() {
            return Err(SubdivError::NoPositions);
        }
        if !indices.len().is_multiple_of(3) {
            return Err(SubdivError::IndexCountNotMultipleOf3 {
                count: indices.len(),
            });
        }
        if positions.len() >= NONE as usize || indices.len() / 3 >= (NONE / 4) as usize {
            return Err(SubdivError::TooLarge {
                triangles: indices.len() / 3,
                levels: 0,
                limit: super::MAX_OUTPUT_TRIANGLES,
            });
        }
        let nf = indices.len() / 3;

        // Range and degeneracy checks; mark referenced points.
        let mut remap: Vec<u32> = try_vec(positions.len(), "vertex remap")?;
        remap.resize(positions.len(), NONE);
        for (position, &index) in indices.iter().enumerate() {
            if index as usize >= positions.len() {
                return Err(SubdivError::IndexOutOfRange {
                    position,
                    index,
                    vertex_count: positions.len(),
                });
            }
            remap[index as usize] = 0;
        }
        for (face, t) in indices.chunks_exact(3).enumerate() {
            if t[0] == t[1] || t[1] == t[2] || t[2] == t[0] {
                let vertex = if t[0] == t[1] || t[0] == t[2] {
                    t[0]
                } else {
                    t[1]
                };
                return Err(SubdivError::DegenerateTriangle { face, vertex });
            }
        }
        let mut pos = try_vec(positions.len(), "positions")?;
        let mut orig: Vec<u32> = try_vec(positions.len(), "vertex remap")?;
        for (i, p) in positions.iter().enumerate() {
            if remap[i] == NONE {
                continue;
            }
            if !p.is_finite() {
                return Err(SubdivError::NonFinitePosition {
                    index: i,
                    value: *p,
                });
            }
            remap[i] = pos.len() as u32;
            pos.push(*p);
            orig.push(i as u32);
        }
        let mut tris: Vec<[u32; 3]> = try_vec(nf, "triangles")?;
        tris.extend(indices.chunks_exact(3).map(|t| {
            [
                remap[t[0] as usize],
                remap[t[1] as usize],
                remap[t[2] as usize],
            ]
        }));

        // Edge adjacency from a sorted list of (undirected edge key, face*3 + edge).
        let mut edges: Vec<(u64, u32)> = try_vec(3 * nf, "edge list")?;
        for (f, t) in tris.iter().enumerate() {
            for k in 0..3 {
                let (a, b) = (t[k], t[NEXT[k]]);
                let key = ((a.min(b) as u64) << 32) | a.max(b) as u64;
                edges.push((key, (3 * f + k) as u32));
            }
        }
        edges.sort_unstable();
        let mut nbr: Vec<[u32; 3]> = try_vec(nf, "face neighbours")?;
        nbr.resize(nf, [NONE; 3]);
        let mut i = 0;
        while i < edges.len() {
            let key = edges[i].0;
            let mut j = i + 1;
            while j < edges.len() && edges[j].0 == key {
                j += 1;
            }
            let (lo, hi) = (
                orig[(key >> 32) as usize],
                orig[(key & 0xffff_ffff) as usize],
            );
            match j - i {
                1 => {}
                2 => {
                    let (e0, e1) = (edges[i].1 as usize, edges[i + 1].1 as usize);
                    let (f0, k0, f1, k1) = (e0 / 3, e0 % 3, e1 / 3, e1 % 3);
                    if tris[f0][k0] == tris[f1][k1] {
                        let from = orig[tris[f0][k0] as usize];
                        let to = if from == lo { hi } else { lo };
                        return Err(SubdivError::InconsistentOrientation {
                            face_a: f0,
                            face_b: f1,
                            from,
                            to,
                        });
                    }
                    nbr[f0][k0] = f1 as u32;
                    nbr[f1][k1] = f0 as u32;
                }
                count => {
                    return Err(SubdivError::NonManifoldEdge {
                        a: lo,
                        b: hi,
                        count,
                    });
                }
            }
            i = j;
        }

        // pbrt's start face is the last face (in input order) that uses the vertex.
        let mut start: Vec<u32> = try_vec(pos.len(), "start faces")?;
        start.resize(pos.len(), NONE);
        for (f, t) in tris.iter().enumerate() {
            for &v in t {
                start[v as usize] = f as u32;
            }
        }
        let mut topo = Topology {
            pos,
            tris,
            nbr,
            start,
            boundary: Vec::new(),
        };
        let mut boundary: Vec<bool> = try_vec(topo.pos.len(), "boundary flags")?;
        for v in 0..topo.pos.len() as u32 {
            boundary.push(topo.fan_is_open(v)?);
        }
        topo.boundary = boundary;
        Ok(topo)
    }

    /// Which corner of face `f` holds vertex `v`.
    #[inline]
    pub fn corner(&self, f: u32, v: u32) -> Result<usize, SubdivError> {
        let t = self
            .tris
            .get(f as usize)
            .ok_or_else(|| internal("face index out of range"))?;
        t.iter()
            .position(|&x| x == v)
            .ok_or_else(|| internal("vertex not in its face"))
    }

    /// Walks from the start face across the edges leaving `v` (pbrt's `nextFace`) and
    /// reports whether the walk ends at a boundary edge instead of returning to the start.
    fn fan_is_open(&self, v: u32) -> Result<bool, SubdivError> {
        let start = self.start[v as usize];
        let mut f = start;
        for _ in 0..=self.tris.len() {
            f = self.nbr[f as usize][self.corner(f, v)?];
            if f == NONE {
                return Ok(true);
            }
            if f == start {
                return Ok(false);
            }
        }
        Err(internal("unterminated walk around a vertex"))
    }

    /// The one-ring of `v` (neighbour vertex indices) in pbrt's order, plus the faces of
    /// its fan.
    ///
    /// Interior vertex: starting at the start face's next vertex and going across the
    /// edges leaving `v`, which is *clockwise* when the faces are seen counter-clockwise.
    /// Boundary vertex: from the neighbour on the boundary edge leaving `v` to the
    /// neighbour on the boundary edge entering `v`, i.e. counter-clockwise; the ring has
    /// one more vertex than the fan has faces.
    pub fn ring(
        &self,
        v: u32,
        ring: &mut Vec<u32>,
        faces: &mut Vec<u32>,
    ) -> Result<(), SubdivError> {
        ring.clear();
        faces.clear();
        let start = self.start[v as usize];
        let limit = self.tris.len() + 1;
        if !self.boundary[v as usize] {
            let mut f = start;
            loop {
                let c = self.corner(f, v)?;
                ring.push(self.tris[f as usize][NEXT[c]]);
                faces.push(f);
                f = self.nbr[f as usize][c];
                if f == start {
                    return Ok(());
                }
                if f == NONE || faces.len() > limit {
                    return Err(internal("interior vertex fan is not closed"));
                }
            }
        }
        // Go to the end of the fan in the nextFace direction.
        let mut f = start;
        let mut steps = 0;
        loop {
            let g = self.nbr[f as usize][self.corner(f, v)?];
            if g == NONE {
                break;
            }
            f = g;
            steps += 1;
            if steps > limit {
                return Err(internal("boundary vertex fan is not open"));
            }
        }
        let c = self.corner(f, v)?;
        ring.push(self.tris[f as usize][NEXT[c]]);
        loop {
            let c = self.corner(f, v)?;
            ring.push(self.tris[f as usize][PREV[c]]);
            faces.push(f);
            f = self.nbr[f as usize][PREV[c]];
            if f == NONE {
                return Ok(());
            }
            if faces.len() > limit {
                return Err(internal("boundary vertex fan is not open"));
            }
        }
    }

    /// The corner of face `g` whose edge is `a -> b`.
    #[inline]
    fn edge_in(&self, g: u32, a: u32, b: u32) -> Result<usize, SubdivError> {
        let t = &self.tris[g as usize];
        (0..3)
            .find(|&k| t[k] == a && t[NEXT[k]] == b)
            .ok_or_else(|| internal("neighbour face lacks the shared edge"))
    }

    /// One step of Loop refinement: every face becomes four (children `4f + j` at corner
    /// `j`, `4f + 3` in the middle, all with the parent's winding). Even vertices keep
    /// their indices; odd (edge) vertices follow in order of first use, like pbrt.
    pub fn refine(&self) -> Result<Topology, SubdivError> {
        let nv = self.pos.len();
        let nf = self.tris.len();

        // Number the odd vertices (one per undirected edge) and compute their positions.
        let n_odd = (0..nf)
            .flat_map(|f| {
                self.nbr[f]
                    .iter()
                    .map(move |&g| g == NONE || g as usize > f)
            })
            .filter(|&new| new)
            .count();
        let mut edge_vert: Vec<[u32; 3]> = try_vec(nf, "edge vertices")?;
        let mut odd_pos: Vec<Vec3> = try_vec(n_odd, "odd vertices")?;
        let mut odd_start: Vec<u32> = try_vec(n_odd, "odd vertices")?;
        let mut odd_boundary: Vec<bool> = try_vec(n_odd, "odd vertices")?;
        for f in 0..nf {
            let t = self.tris[f];
            let mut ev = [NONE; 3];
            for k in 0..3 {
                let (a, b) = (t[k], t[NEXT[k]]);
                let g = self.nbr[f][k];
                if g != NONE && (g as usize) < f {
                    ev[k] = edge_vert[g as usize][self.edge_in(g, b, a)?];
                    continue;
                }
                ev[k] = (nv + odd_pos.len()) as u32;
                let (lo, hi) = (a.min(b) as usize, a.max(b) as usize);
                let p = if g == NONE {
                    0.5 * self.pos[lo] + 0.5 * self.pos[hi]
                } else {
                    let c = t[PREV[k]];
                    let d = self.tris[g as usize][PREV[self.edge_in(g, b, a)?]];
                    3.0 / 8.0 * self.pos[lo]
                        + 3.0 / 8.0 * self.pos[hi]
                        + 1.0 / 8.0 * self.pos[c as usize]
                        + 1.0 / 8.0 * self.pos[d as usize]
                };
                odd_pos.push(p);
                odd_start.push((4 * f + 3) as u32);
                odd_boundary.push(g == NONE);
            }
            edge_vert.push(ev);
        }

        // Even vertices: Loop's vertex masks.
        let total = nv + odd_pos.len();
        let mut pos: Vec<Vec3> = try_vec(total, "positions")?;
        let mut ring = Vec::with_capacity(16);
        let mut faces = Vec::with_capacity(16);
        for v in 0..nv {
            self.ring(v as u32, &mut ring, &mut faces)?;
            let p = self.pos[v];
            let q = if self.boundary[v] {
                weight_boundary(p, &self.pos, &ring, 1.0 / 8.0)
            } else {
                weight_one_ring(p, &self.pos, &ring, super::beta(ring.len()))
            };
            pos.push(q);
        }
        pos.extend_from_slice(&odd_pos);

        let mut start: Vec<u32> = try_vec(total, "start faces")?;
        for v in 0..nv as u32 {
            let s = self.start[v as usize];
            start.push(4 * s + self.corner(s, v)? as u32);
        }
        start.extend_from_slice(&odd_start);
        let mut boundary: Vec<bool> = try_vec(total, "boundary flags")?;
        boundary.extend_from_slice(&self.boundary);
        boundary.extend_from_slice(&odd_boundary);

        // Child faces and their neighbours.
        let mut tris: Vec<[u32; 3]> = try_vec(4 * nf, "triangles")?;
        let mut nbr: Vec<[u32; 3]> = try_vec(4 * nf, "face neighbours")?;
        for (f, &ev) in edge_vert.iter().enumerate() {
            let t = self.tris[f];
            let n = self.nbr[f];
            let base = (4 * f) as u32;
            for j in 0..3 {
                let mut c = [0u32; 3];
                c[j] = t[j];
                c[NEXT[j]] = ev[j];
                c[PREV[j]] = ev[PREV[j]];
                tris.push(c);
                let mut cn = [NONE; 3];
                cn[NEXT[j]] = base + 3;
                for k in [j, PREV[j]] {
                    let g = n[k];
                    if g != NONE {
                        cn[k] = 4 * g + self.corner(g, t[j])? as u32;
                    }
                }
                nbr.push(cn);
            }
            tris.push(ev);
            nbr.push([base + 1, base + 2, base]);
        }

        Ok(Topology {
            pos,
            tris,
            nbr,
            start,
            boundary,
        })
    }
}

/// Interior mask: `(1 - n*beta) p + beta * sum(ring)`, summed in ring order like pbrt.
pub(super) fn weight_one_ring(p: Vec3, pos: &[Vec3], ring: &[u32], beta: f32) -> Vec3 {
    let mut q = (1.0 - ring.len() as f32 * beta) * p;
    for &r in ring {
        q += beta * pos[r as usize];
    }
    q
}

/// Boundary mask: `(1 - 2 beta) p + beta (first + last ring vertex)`.
pub(super) fn weight_boundary(p: Vec3, pos: &[Vec3], ring: &[u32], beta: f32) -> Vec3 {
    let first = pos[ring[0] as usize];
    let last = pos[ring[ring.len() - 1] as usize];
    (1.0 - 2.0 * beta) * p + beta * first + beta * last
}
