use std::collections::HashMap;

use glam::Vec3;

use super::topology::Topology;
use super::*;

// ---------------------------------------------------------------- helpers

/// Regular tetrahedron centred at the origin, faces counter-clockwise seen from outside.
fn tetrahedron() -> (Vec<Vec3>, Vec<u32>) {
    let p = vec![
        Vec3::new(1.0, 1.0, 1.0),
        Vec3::new(1.0, -1.0, -1.0),
        Vec3::new(-1.0, 1.0, -1.0),
        Vec3::new(-1.0, -1.0, 1.0),
    ];
    let i = vec![0, 1, 2, 0, 3, 1, 0, 2, 3, 1, 3, 2];
    (p, i)
}

fn octahedron() -> (Vec<Vec3>, Vec<u32>) {
    let p = vec![Vec3::X, -Vec3::X, Vec3::Y, -Vec3::Y, Vec3::Z, -Vec3::Z];
    let i = vec![
        0, 2, 4, 2, 1, 4, 1, 3, 4, 3, 0, 4, 2, 0, 5, 1, 2, 5, 3, 1, 5, 0, 3, 5,
    ];
    (p, i)
}

/// Icosahedron with vertices (0, ±1, ±φ) and cyclic permutations; outward CCW faces.
fn icosahedron() -> (Vec<Vec3>, Vec<u32>) {
    let t = (1.0 + 5f32.sqrt()) / 2.0;
    let p = vec![
        Vec3::new(-1.0, t, 0.0),
        Vec3::new(1.0, t, 0.0),
        Vec3::new(-1.0, -t, 0.0),
        Vec3::new(1.0, -t, 0.0),
        Vec3::new(0.0, -1.0, t),
        Vec3::new(0.0, 1.0, t),
        Vec3::new(0.0, -1.0, -t),
        Vec3::new(0.0, 1.0, -t),
        Vec3::new(t, 0.0, -1.0),
        Vec3::new(t, 0.0, 1.0),
        Vec3::new(-t, 0.0, -1.0),
        Vec3::new(-t, 0.0, 1.0),
    ];
    let i = vec![
        0, 11, 5, 0, 5, 1, 0, 1, 7, 0, 7, 10, 0, 10, 11, 1, 5, 9, 5, 11, 4, 11, 10, 2, 10, 7, 6, 7,
        1, 8, 3, 9, 4, 3, 4, 2, 3, 2, 6, 3, 6, 8, 3, 8, 9, 4, 9, 5, 2, 4, 11, 6, 2, 10, 8, 6, 7, 9,
        8, 1,
    ];
    (p, i)
}

/// A flat open strip in z = 0: a 4x2 grid of quads split into CCW triangles (seen from +z).
fn grid(nx: u32, ny: u32) -> (Vec<Vec3>, Vec<u32>) {
    let mut p = Vec::new();
    for y in 0..=ny {
        for x in 0..=nx {
            p.push(Vec3::new(x as f32 * 1.5, y as f32, 0.0));
        }
    }
    let id = |x: u32, y: u32| y * (nx + 1) + x;
    let mut i = Vec::new();
    for y in 0..ny {
        for x in 0..nx {
            i.extend([id(x, y), id(x + 1, y), id(x + 1, y + 1)]);
            i.extend([id(x, y), id(x + 1, y + 1), id(x, y + 1)]);
        }
    }
    (p, i)
}

/// Half-disk fan in z = 0: centre 0 on the boundary with `k` CCW triangles (valence k+1).
fn half_fan(k: u32) -> (Vec<Vec3>, Vec<u32>) {
    let mut p = vec![Vec3::ZERO];
    for j in 0..=k {
        let a = std::f32::consts::PI * j as f32 / k as f32;
        p.push(Vec3::new(a.cos(), a.sin(), 0.0) * 2.0);
    }
    let mut i = Vec::new();
    for j in 1..=k {
        i.extend([0, j, j + 1]);
    }
    (p, i)
}

fn tri(m: &SubdivMesh, f: usize) -> [usize; 3] {
    [0, 1, 2].map(|k| m.indices[3 * f + k] as usize)
}

fn ccw_normal(m: &SubdivMesh, f: usize) -> Vec3 {
    let [a, b, c] = tri(m, f).map(|i| m.positions[i]);
    (b - a).cross(c - a)
}

/// Directed-edge use counts keyed by undirected edge: (uses a->b with a<b, uses b->a).
fn edge_uses(m: &SubdivMesh) -> HashMap<(u32, u32), (u32, u32)> {
    let mut e: HashMap<(u32, u32), (u32, u32)> = HashMap::new();
    for t in m.indices.chunks_exact(3) {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            let entry = e.entry((a.min(b), a.max(b))).or_default();
            if a < b {
                entry.0 += 1;
            } else {
                entry.1 += 1;
            }
        }
    }
    e
}

/// Every edge used exactly once in each direction.
fn assert_closed(m: &SubdivMesh) {
    for (edge, uses) in edge_uses(m) {
        assert_eq!(uses, (1, 1), "edge {edge:?}");
    }
}

/// Vertices on edges used by one face.
fn boundary_vertices(m: &SubdivMesh) -> Vec<u32> {
    let mut v: Vec<u32> = edge_uses(m)
        .into_iter()
        .filter(|(_, (a, b))| a + b == 1)
        .flat_map(|((a, b), _)| [a, b])
        .collect();
    v.sort_unstable();
    v.dedup();
    v
}

fn assert_unit_normals(m: &SubdivMesh) {
    assert_eq!(m.normals.len(), m.positions.len());
    for (i, n) in m.normals.iter().enumerate() {
        assert!((n.length() - 1.0).abs() < 1e-5, "normal {i} = {n}");
    }
}

/// pbrt's sign: every vertex normal of a face points against its CCW normal.
fn assert_normals_oppose_ccw(m: &SubdivMesh) {
    for f in 0..m.indices.len() / 3 {
        let ng = ccw_normal(m, f).normalize();
        for v in tri(m, f) {
            let d = m.normals[v].dot(ng);
            assert!(d < 0.0, "face {f} vertex {v}: dot {d}");
        }
    }
}

fn close(a: Vec3, b: Vec3, tol: f32) -> bool {
    (a - b).abs().max_element() <= tol
}

// ---------------------------------------------------------------- topology and counts

#[test]
fn closed_polyhedra_quadruple_and_stay_closed() {
    for (name, (p, i)) in [
        ("tetrahedron", tetrahedron()),
        ("octahedron", octahedron()),
        ("icosahedron", icosahedron()),
    ] {
        let f0 = i.len() / 3;
        for levels in 0..=4 {
            let m = loop_subdivide(levels, &p, &i).unwrap();
            let nf = m.indices.len() / 3;
            assert_eq!(nf, f0 << (2 * levels), "{name} level {levels}");
            assert_closed(&m);
            let ne = edge_uses(&m).len();
            let euler = m.positions.len() as i64 - ne as i64 + nf as i64;
            assert_eq!(euler, 2, "{name} level {levels}");
            assert_unit_normals(&m);
            assert_normals_oppose_ccw(&m);
        }
    }
}

#[test]
fn refinement_masks_match_loop_with_pbrt_beta() {
    // Octahedron: valence 4, beta = 3/32, the ring sums to zero.
    let (p, i) = octahedron();
    let t1 = Topology::from_input(&p, &i).unwrap().refine().unwrap();
    for (v, q) in p.iter().enumerate() {
        assert!(
            close(t1.pos[v], *q * 0.625, 1e-7),
            "even {v}: {}",
            t1.pos[v]
        );
    }
    // Odd vertex of edge (X, Y): 3/8 (X + Y) + 1/8 (Z - Z).
    let first_odd = t1.pos[6];
    assert!(close(first_odd, Vec3::new(0.375, 0.375, 0.0), 1e-7));
    assert_eq!(t1.pos.len(), 6 + 12);

    // Tetrahedron: valence 3 uses beta = 3/16: 7/16 p + 3/16 (-p) = p/4.
    let (p, i) = tetrahedron();
    let t1 = Topology::from_input(&p, &i).unwrap().refine().unwrap();
    for (v, q) in p.iter().enumerate() {
        assert!(close(t1.pos[v], *q * 0.25, 1e-7));
    }

    // Valence 5 (icosahedron) and the regular valence 6 after one level.
    let (p, i) = icosahedron();
    let t0 = Topology::from_input(&p, &i).unwrap();
    let t1 = t0.refine().unwrap();
    let (mut ring, mut faces) = (Vec::new(), Vec::new());
    t0.ring(0, &mut ring, &mut faces).unwrap();
    assert_eq!(ring.len(), 5);
    let sum: Vec3 = ring.iter().map(|&r| p[r as usize]).sum();
    let b = 3.0 / 40.0;
    assert!(close(t1.pos[0], (1.0 - 5.0 * b) * p[0] + b * sum, 1e-6));
    let t2 = t1.refine().unwrap();
    let odd = 12 + 5; // some odd vertex of level 1: interior, valence 6
    t1.ring(odd, &mut ring, &mut faces).unwrap();
    assert_eq!(ring.len(), 6);
    let sum: Vec3 = ring.iter().map(|&r| t1.pos[r as usize]).sum();
    let want = 0.625 * t1.pos[odd as usize] + sum / 16.0;
    assert!(close(t2.pos[odd as usize], want, 1e-6));

    // Boundary: single triangle. Corners 3/4 p + 1/8 (a + b), edges at midpoints.
    let p = vec![
        Vec3::ZERO,
        Vec3::new(4.0, 0.0, 0.0),
        Vec3::new(0.0, 8.0, 0.0),
    ];
    let t1 = Topology::from_input(&p, &[0, 1, 2])
        .unwrap()
        .refine()
        .unwrap();
    assert_eq!(t1.pos[0], Vec3::new(0.5, 1.0, 0.0));
    assert_eq!(t1.pos[1], Vec3::new(3.0, 1.0, 0.0));
    assert_eq!(t1.pos[2], Vec3::new(0.5, 6.0, 0.0));
    assert_eq!(
        &t1.pos[3..],
        &[
            Vec3::new(2.0, 0.0, 0.0),
            Vec3::new(2.0, 4.0, 0.0),
            Vec3::new(0.0, 4.0, 0.0)
        ]
    );
    assert_eq!(t1.tris, vec![[0, 3, 5], [3, 1, 4], [5, 4, 2], [3, 4, 5]]);
    assert!(t1.boundary.iter().all(|&b| b));
}

#[test]
fn levels_zero_keeps_topology_and_projects_to_limit() {
    // pbrt applies the limit projection even when no refinement is done.
    let (p, i) = tetrahedron();
    let m = loop_subdivide(0, &p, &i).unwrap();
    assert_eq!(m.indices, i);
    for (v, q) in p.iter().enumerate() {
        // gamma(3) = 1/5: 2/5 p + 1/5 (-p) = p/5.
        assert!(close(m.positions[v], *q / 5.0, 1e-6), "{}", m.positions[v]);
        assert!(
            close(m.normals[v], -q.normalize(), 1e-6),
            "{}",
            m.normals[v]
        );
    }
    // Boundary limit rule 3/5 p + 1/5 (a + b).
    let p = vec![
        Vec3::ZERO,
        Vec3::new(5.0, 0.0, 0.0),
        Vec3::new(0.0, 10.0, 0.0),
    ];
    let m = loop_subdivide(0, &p, &[0, 1, 2]).unwrap();
    assert!(close(m.positions[0], Vec3::new(1.0, 2.0, 0.0), 1e-6));
    assert!(close(m.positions[1], Vec3::new(3.0, 2.0, 0.0), 1e-6));
    assert!(close(m.positions[2], Vec3::new(1.0, 6.0, 0.0), 1e-6));
    for n in &m.normals {
        assert_eq!(*n, Vec3::new(0.0, 0.0, -1.0));
    }
}

#[test]
fn icosahedron_limit_is_symmetric_and_sphere_like() {
    let (p, i) = icosahedron();
    let m = loop_subdivide(3, &p, &i).unwrap();
    assert_eq!(m.indices.len() / 3, 20 * 64);
    assert_eq!(m.positions.len(), 642);
    let centroid: Vec3 = m.positions.iter().sum::<Vec3>() / m.positions.len() as f32;
    assert!(centroid.length() < 1e-5, "{centroid}");

    // The 12 original vertices come first, stay radial and share one radius.
    let r0 = m.positions[0].length();
    for (v, p) in p.iter().enumerate() {
        let q = m.positions[v];
        assert!((q.length() - r0).abs() < 1e-5 * r0);
        assert!(close(q.normalize(), p.normalize(), 1e-5));
        assert!(close(m.normals[v], -p.normalize(), 1e-5));
    }

    // Sphere-like: all radii within a few percent; normals nearly radial (inward).
    let radii: Vec<f32> = m.positions.iter().map(|q| q.length()).collect();
    let (lo, hi) = radii
        .iter()
        .fold((f32::MAX, 0f32), |(lo, hi), &r| (lo.min(r), hi.max(r)));
    assert!(hi / lo < 1.035, "radius spread {lo}..{hi}");
    for (q, n) in m.positions.iter().zip(&m.normals) {
        assert!(n.dot(q.normalize()) < -0.99, "{q} {n}");
    }

    // The point set is invariant under the icosahedron's symmetries we can name easily:
    // coordinate mirrors and the cyclic coordinate permutation.
    let maps: [fn(Vec3) -> Vec3; 4] = [
        |v| Vec3::new(-v.x, v.y, v.z),
        |v| Vec3::new(v.x, -v.y, v.z),
        |v| Vec3::new(v.x, v.y, -v.z),
        |v| Vec3::new(v.y, v.z, v.x),
    ];
    for map in maps {
        for (k, q) in m.positions.iter().enumerate() {
            let target = map(*q);
            let hit = m.positions.iter().position(|x| close(*x, target, 2e-5));
            let h = hit.unwrap_or_else(|| panic!("no image of vertex {k} {q}"));
            // Normals transform with it (mirrors and rotations keep the ring order's
            // orientation, mirrored with the normal).
            assert!(close(m.normals[h], map(m.normals[k]), 1e-4));
        }
    }
}

// ---------------------------------------------------------------- boundaries

#[test]
fn flat_meshes_stay_planar_with_exact_plane_normals() {
    let cases = [
        grid(4, 2),
        half_fan(2),
        half_fan(3),
        half_fan(5),
        (vec![Vec3::ZERO, Vec3::X, Vec3::Y], vec![0, 1, 2]),
    ];
    for (c, (p, i)) in cases.iter().enumerate() {
        for levels in 0..=3 {
            let m = loop_subdivide(levels, p, i).unwrap();
            for (v, (q, n)) in m.positions.iter().zip(&m.normals).enumerate() {
                assert_eq!(q.z, 0.0, "case {c} level {levels} vertex {v}");
                assert_eq!(
                    *n,
                    Vec3::new(0.0, 0.0, -1.0),
                    "case {c} level {levels} v {v}"
                );
            }
            assert_normals_oppose_ccw(&m);
        }
    }

    // A tilted plane: planar and plane-normal up to rounding.
    let axis = Vec3::new(1.0, 2.0, 0.5).normalize();
    let rot = glam::Quat::from_axis_angle(axis, 0.7);
    let (p, i) = grid(4, 2);
    let p: Vec<Vec3> = p
        .iter()
        .map(|&q| rot * q + Vec3::new(3.0, -1.0, 2.0))
        .collect();
    let plane_n = rot * Vec3::Z;
    let d0 = plane_n.dot(p[0]);
    let m = loop_subdivide(3, &p, &i).unwrap();
    for (q, n) in m.positions.iter().zip(&m.normals) {
        assert!((plane_n.dot(*q) - d0).abs() < 1e-5);
        assert!(close(*n, -plane_n, 1e-5), "{n}");
    }
}

#[test]
fn boundary_curve_ignores_interior_points() {
    // Moving an interior control point must not move any boundary vertex: the boundary
    // rules only read boundary neighbours.
    let (p, i) = grid(4, 2);
    let interior = 5 + 2; // (2, 1): the middle row's centre
    let mut lifted = p.clone();
    lifted[interior].z = 3.0;
    lifted[interior - 1].z = -1.0;
    for levels in 0..=3 {
        let a = loop_subdivide(levels, &p, &i).unwrap();
        let b = loop_subdivide(levels, &lifted, &i).unwrap();
        assert_eq!(a.indices, b.indices);
        let bv = boundary_vertices(&a);
        assert_eq!(bv, boundary_vertices(&b));
        assert_eq!(bv.len(), 12 << levels);
        let mut moved = 0;
        for v in 0..a.positions.len() as u32 {
            let same = a.positions[v as usize] == b.positions[v as usize];
            if bv.binary_search(&v).is_ok() {
                assert!(same, "boundary vertex {v} moved at level {levels}");
            } else if !same {
                moved += 1;
            }
        }
        assert!(moved > 0);
    }

    // A single triangle: the boundary ring closes into a loop of 3 * 2^L vertices, all
    // inside the triangle.
    let p = vec![
        Vec3::ZERO,
        Vec3::new(4.0, 0.0, 0.0),
        Vec3::new(0.0, 4.0, 0.0),
    ];
    let m = loop_subdivide(3, &p, &[0, 1, 2]).unwrap();
    assert_eq!(boundary_vertices(&m).len(), 24);
    for q in &m.positions {
        assert!(q.x > 0.0 && q.y > 0.0 && q.x + q.y < 4.0, "{q}");
    }
}

#[test]
fn curved_open_meshes_have_consistent_normals() {
    // Lift the grid and the fans into a dome so that the tangent formulas are exercised
    // on curved boundaries of valence 2..6.
    let dome = |(p, i): (Vec<Vec3>, Vec<u32>)| {
        let c = p.iter().sum::<Vec3>() / p.len() as f32;
        let p: Vec<Vec3> = p
            .iter()
            .map(|&q| q + Vec3::Z * (4.0 - (q - c).length_squared() * 0.3))
            .collect();
        (p, i)
    };
    for (c, (p, i)) in [
        grid(4, 2),
        half_fan(2),
        half_fan(4),
        half_fan(5),
        half_fan(7),
    ]
    .into_iter()
    .map(dome)
    .enumerate()
    {
        for levels in 0..=3 {
            let m = loop_subdivide(levels, &p, &i).unwrap();
            assert_unit_normals(&m);
            assert_normals_oppose_ccw(&m);
            // Dome bulges to +z, the faces are CCW from +z, so pbrt's normals face -z.
            for n in &m.normals {
                assert!(n.z < 0.0, "case {c} level {levels}: {n}");
            }
        }
    }
}

// ---------------------------------------------------------------- robustness

#[test]
fn rejects_invalid_meshes() {
    let (p, i) = tetrahedron();
    let e = |p: &[Vec3], i: &[u32]| loop_subdivide(2, p, i).unwrap_err();
    assert_eq!(e(&p, &[]), SubdivError::NoIndices);
    assert_eq!(e(&[], &i), SubdivError::NoPositions);
    assert_eq!(
        e(&p, &i[..10]),
        SubdivError::IndexCountNotMultipleOf3 { count: 10 }
    );
    let mut bad = i.clone();
    bad[7] = 4;
    assert_eq!(
        e(&p, &bad),
        SubdivError::IndexOutOfRange {
            position: 7,
            index: 4,
            vertex_count: 4
        }
    );
    assert_eq!(
        e(&p, &[0, 1, 2, 1, 3, 3]),
        SubdivError::DegenerateTriangle { face: 1, vertex: 3 }
    );
    // Three triangles on edge 0-1.
    let fin = [p[0], p[1], p[2], p[3], Vec3::new(0.0, 0.0, 5.0)];
    assert_eq!(
        e(&fin, &[0, 1, 2, 1, 0, 3, 0, 1, 4]),
        SubdivError::NonManifoldEdge {
            a: 0,
            b: 1,
            count: 3
        }
    );
    // Face 1 flipped.
    let mut flipped = i.clone();
    flipped.swap(3, 4);
    assert!(matches!(
        e(&p, &flipped),
        SubdivError::InconsistentOrientation { .. }
    ));
    assert_eq!(
        e(&p, &[0, 1, 2, 0, 1, 3]),
        SubdivError::InconsistentOrientation {
            face_a: 0,
            face_b: 1,
            from: 0,
            to: 1
        }
    );
    let mut nan = p.clone();
    nan[2].y = f32::NAN;
    assert!(matches!(
        e(&nan, &i),
        SubdivError::NonFinitePosition { index: 2, .. }
    ));
    assert_eq!(
        loop_subdivide(14, &p, &i).unwrap_err(),
        SubdivError::TooLarge {
            triangles: 4,
            levels: 14,
            limit: MAX_OUTPUT_TRIANGLES
        }
    );
    assert!(matches!(
        loop_subdivide(u32::MAX, &p, &i),
        Err(SubdivError::TooLarge { .. })
    ));
    // A non-finite point that no face uses is irrelevant.
    let mut extra = p.clone();
    extra.push(Vec3::splat(f32::INFINITY));
    assert!(loop_subdivide(1, &extra, &i).is_ok());
    // Messages name the fields.
    let msg = e(&p, &bad).to_string();
    assert!(
        msg.contains("\"indices\"[7] = 4") && msg.contains("\"P\" has 4"),
        "{msg}"
    );
}

#[test]
fn unreferenced_points_are_dropped() {
    let (p, i) = tetrahedron();
    let mut padded = vec![Vec3::splat(9.0)];
    for q in &p {
        padded.push(*q);
        padded.push(Vec3::splat(-7.0));
    }
    let remapped: Vec<u32> = i.iter().map(|&v| 1 + 2 * v).collect();
    let a = loop_subdivide(2, &p, &i).unwrap();
    let b = loop_subdivide(2, &padded, &remapped).unwrap();
    assert_eq!(a, b);
}

#[test]
fn vertex_shared_by_two_closed_fans_uses_its_start_fan() {
    // Two tetrahedra touching at one point: edge-manifold, but the point has two fans.
    // pbrt smooths it with the fan of the last face that uses it (the second solid).
    let (p, i) = tetrahedron();
    let off = Vec3::new(2.0, 2.0, 2.0); // second solid: p[0..3] + off, plus point 0
    let mut pts = p.clone();
    pts.extend(p[..3].iter().map(|&q| q + off));
    let second: Vec<u32> = i.iter().map(|&v| if v == 3 { 0 } else { v + 4 }).collect();
    let mut idx = i.clone();
    idx.extend(&second);
    let m = loop_subdivide(0, &pts, &idx).unwrap();
    let others: Vec3 = [4, 5, 6].iter().map(|&v| pts[v]).sum();
    assert!(close(m.positions[0], 0.4 * pts[0] + 0.2 * others, 1e-5));
    let m3 = loop_subdivide(3, &pts, &idx).unwrap();
    assert_eq!(m3.indices.len() / 3, 8 * 64);
    assert_closed(&m3);
    assert!(m3.positions.iter().all(|q| q.is_finite()));
}

#[test]
fn two_sided_pillow_does_not_fail() {
    // Two triangles glued along all three edges: closed, interior valence 2.
    let p = [Vec3::ZERO, Vec3::X, Vec3::Y];
    for levels in 0..=3 {
        let m = loop_subdivide(levels, &p, &[0, 1, 2, 0, 2, 1]).unwrap();
        assert_eq!(m.indices.len() / 3, 2 << (2 * levels));
        // Refining a pillow glues both sides' middle triangles onto the same edges, so
        // edges get four faces; each is still used equally often in both directions.
        for uses in edge_uses(&m).values() {
            assert_eq!(uses.0, uses.1);
        }
        for n in &m.normals {
            let l = n.length();
            assert!(n.is_finite() && (l == 0.0 || (l - 1.0).abs() < 1e-5), "{n}");
        }
    }
}

// ---------------------------------------------------------------- killeroo (pbrt reference)

/// Test-only reader for the one `Shape "loopsubdiv"` in a pbrt file: returns levels, P
/// and indices. It knows just enough syntax for the killeroo files.
fn read_loopsubdiv(path: &str) -> (u32, Vec<Vec3>, Vec<u32>) {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let array = |name: &str| -> Vec<f64> {
        let at = text
            .find(name)
            .unwrap_or_else(|| panic!("{path}: no {name}"));
        let rest = &text[at + name.len()..];
        let open = rest.find('[').unwrap();
        let close = rest.find(']').unwrap();
        rest[open + 1..close]
            .split_whitespace()
            .map(|t| t.parse().unwrap())
            .collect()
    };
    let levels = array("\"integer levels\"")[0] as u32;
    let p: Vec<Vec3> = array("\"point3 P\"")
        .chunks_exact(3)
        .map(|c| Vec3::new(c[0] as f32, c[1] as f32, c[2] as f32))
        .collect();
    let i = array("\"integer indices\"")
        .iter()
        .map(|&x| x as u32)
        .collect();
    (levels, p, i)
}

#[test]
fn killeroo_matches_pbrt_triangle_counts() {
    let Some(path) = crate::test_scenes::scene_file("killeroo-gold/geometry/killeroo3.pbrt") else {
        return;
    };
    let (levels, p, i) = read_loopsubdiv(path.to_str().unwrap());
    assert_eq!(levels, 3);
    assert_eq!(i.len() / 3, 8316);
    // reference-stats.txt (killeroo-gold): 532230 triangles in 4 meshes; the other three
    // meshes are 2-triangle quads.
    let start = std::time::Instant::now();
    let m = loop_subdivide(3, &p, &i).unwrap();
    eprintln!("killeroo level 3: {:?} (test profile)", start.elapsed());
    assert_eq!(m.indices.len() / 3, 532_230 - 6);
    // killeroo-simple: two level-1 copies give 66528 triangles.
    assert_eq!(
        loop_subdivide(1, &p, &i).unwrap().indices.len() / 3,
        66_528 / 2
    );

    assert!(m.positions.iter().all(|q| q.is_finite()));
    assert_unit_normals(&m);
    let nb = boundary_vertices(&m).len();
    eprintln!(
        "killeroo: {} vertices, {nb} on the boundary",
        m.positions.len()
    );

    // Orientation: the mesh is consistently wound, and pbrt's normals oppose the CCW
    // face normals on (nearly) all faces.
    let nf = m.indices.len() / 3;
    let against = (0..nf)
        .filter(|&f| {
            let ng = ccw_normal(&m, f);
            tri(&m, f).iter().all(|&v| m.normals[v].dot(ng) < 0.0)
        })
        .count();
    eprintln!("killeroo: {against} of {nf} faces have all vertex normals opposing CCW");
    assert!(against as f64 > 0.99 * nf as f64);

    // Orientation of the killeroo itself: do pbrt's normals point away from the body?
    let c = m.positions.iter().sum::<Vec3>() / m.positions.len() as f32;
    let outward = (0..m.positions.len())
        .filter(|&v| m.normals[v].dot(m.positions[v] - c) > 0.0)
        .count();
    eprintln!(
        "killeroo: {outward} of {} normals point away from the centroid",
        m.positions.len()
    );
    let volume: f64 = (0..nf)
        .map(|f| {
            let [a, b, d] = tri(&m, f).map(|v| (m.positions[v] - c).as_dvec3());
            a.dot(b.cross(d)) / 6.0
        })
        .sum();
    eprintln!("killeroo: signed volume of the CCW-wound mesh {volume}");

    // pbrt_normals are the unnormalised normals; normals are their directions.
    let mut zero = 0;
    for (n, r) in m.normals.iter().zip(&m.pbrt_normals) {
        if *r == Vec3::ZERO {
            zero += 1;
        } else {
            assert!(close(*n, r.normalize(), 1e-5), "{n} {r}");
        }
    }
    eprintln!("killeroo: {zero} zero pbrt normals");

    // How much interpolating unit normals (instead of pbrt's raw ones) would change the
    // shading normal at triangle centroids.
    let mut angles: Vec<f32> = (0..nf)
        .map(|f| {
            let [a, b, c] = tri(&m, f);
            let unit = (m.normals[a] + m.normals[b] + m.normals[c]).normalize();
            let raw = m.pbrt_normals[a] + m.pbrt_normals[b] + m.pbrt_normals[c];
            unit.dot(raw.normalize())
                .clamp(-1.0, 1.0)
                .acos()
                .to_degrees()
        })
        .collect();
    angles.sort_by(f32::total_cmp);
    let q = |x: f64| angles[((nf - 1) as f64 * x) as usize];
    eprintln!(
        "killeroo: unit vs pbrt normal interpolation: median {} p99 {} p99.9 {} max {} deg",
        q(0.5),
        q(0.99),
        q(0.999),
        q(1.0)
    );
}
