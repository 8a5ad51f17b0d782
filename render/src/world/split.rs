//! Splitting a BLAS too big to build in one piece (one huge mesh, or a flat world of
//! many) into several: its triangles are cut by a k-d partition of their centroids into
//! pieces of at most a given count, each its own BLAS under the same instances. Building
//! a BVH takes a few hundred bytes per triangle while it runs, so one over 100M triangles
//! cannot be built on an ordinary machine; pieces of a bounded size can, one after
//! another.
//!
//! The image does not change: every piece keeps its triangles' vertices, attributes and
//! source-triangle numbers (emissive triangles find their light by them), so a ray hits
//! the same triangle at the same point. Only a tie between two triangles at exactly the
//! same distance in two pieces resolves by instance rather than by triangle id, as
//! between any two instances.

use super::{BlasDesc, MeshPrim};
use crate::geometry::mesh::TriangleMesh;
use glam::{Mat4, Vec3};
use rayon::prelude::*;
use std::cmp::Ordering;

/// Triangles of one BLAS at most, by default: a BVH build over 16M triangles peaks at
/// about 5 GB besides the scene, and larger BLASes are built one at a time.
pub const MAX_BLAS_TRIANGLES: usize = 16_000_000;

/// Whether a BLAS named `name` holds non-instanced geometry (the world, its alpha-tested
/// part, or a piece of either): such BLASes are never copied whole into a treelet as
/// small instanced objects are.
pub fn is_world(name: &str) -> bool {
    let base = name.split_once('/').map_or(name, |(b, _)| b);
    base == "world" || base == "world-alpha"
}

/// A triangle's place in the partition: its centroid, mesh and triangle in the mesh.
#[derive(Clone, Copy)]
struct Key {
    c: [f32; 3],
    mesh: u32,
    tri: u32,
}

/// Split every BLAS of more than `max` triangles into pieces of at most `max`: piece 0
/// keeps the BLAS's number and its analytic shapes, the others are added after the last
/// BLAS and named `name/1`, `name/2`, …; every instance of a split BLAS becomes one
/// instance of each piece, where it was. BLASes within the limit are left as they are.
pub fn split_large(
    blases: Vec<BlasDesc>,
    instances: Vec<(u32, Mat4)>,
    max: usize,
) -> (Vec<BlasDesc>, Vec<(u32, Mat4)>) {
    let max = max.max(1);
    if blases.iter().all(|b| b.triangles() <= max) {
        return (blases, instances);
    }
    let n = blases.len();
    let mut out: Vec<BlasDesc> = Vec::with_capacity(n);
    let mut extra: Vec<BlasDesc> = Vec::new();
    // The BLAS numbers of each original BLAS's pieces.
    let mut pieces_of: Vec<Vec<u32>> = Vec::with_capacity(n);
    for b in blases {
        if b.triangles() <= max {
            pieces_of.push(vec![out.len() as u32]);
            out.push(b);
            continue;
        }
        let mut pieces = split_one(b, max).into_iter();
        let first = pieces.next().expect("a split BLAS has a piece");
        let mut ids = vec![out.len() as u32];
        out.push(first);
        for p in pieces {
            ids.push((n + extra.len()) as u32);
            extra.push(p);
        }
        pieces_of.push(ids);
    }
    out.extend(extra);
    (out, expand_instances(instances, &pieces_of))
}

/// Every instance of a split BLAS as one instance of each of its pieces, where it was
/// (`pieces_of[b]`: the BLAS numbers of BLAS `b`'s pieces).
pub(crate) fn expand_instances(
    instances: Vec<(u32, Mat4)>,
    pieces_of: &[Vec<u32>],
) -> Vec<(u32, Mat4)> {
    instances
        .into_iter()
        .flat_map(|(b, m)| {
            pieces_of
                .get(b as usize)
                .cloned()
                .unwrap_or_else(|| vec![b])
                .into_iter()
                .map(move |p| (p, m))
        })
        .collect()
}

/// The pieces of one BLAS, each at most `max` triangles (piece 0 with its analytic
/// shapes). Each original mesh is dropped as soon as its triangles are copied into the
/// pieces, so the peak is the BLAS's meshes plus the largest one's copies and 12 bytes a
/// triangle of bookkeeping.
pub(crate) fn split_one(b: BlasDesc, max: usize) -> Vec<BlasDesc> {
    let total = b.triangles();
    let n_pieces = total.div_ceil(max);
    let BlasDesc {
        name,
        meshes,
        quadrics,
        patches,
    } = b;
    // Which piece each triangle goes to.
    let mut keys: Vec<Key> = Vec::with_capacity(total);
    for (mi, m) in meshes.iter().enumerate() {
        for t in 0..m.mesh.len() as u32 {
            let [a, b, c] = m.mesh.corners(t);
            let centroid = (a + b + c) / 3.0;
            keys.push(Key {
                c: centroid.to_array(),
                mesh: mi as u32,
                tri: t,
            });
        }
    }
    let mut ranges = Vec::with_capacity(n_pieces);
    partition(&mut keys, 0, n_pieces, &mut ranges);
    // (mesh, piece, triangle), sorted: mesh by mesh, each mesh's pieces in order.
    let mut placed: Vec<(u32, u32, u32)> = Vec::with_capacity(total);
    for (piece, r) in ranges.iter().enumerate() {
        placed.extend(
            keys[r.clone()]
                .iter()
                .map(|k| (k.mesh, piece as u32, k.tri)),
        );
    }
    drop(keys);
    placed.par_sort_unstable();

    let mut out: Vec<BlasDesc> = (0..n_pieces)
        .map(|p| BlasDesc {
            name: if p == 0 {
                name.clone()
            } else {
                format!("{name}/{p}")
            },
            ..Default::default()
        })
        .collect();
    out[0].quadrics = quadrics;
    out[0].patches = patches;
    let mut meshes: Vec<Option<MeshPrim>> = meshes.into_iter().map(Some).collect();
    let mut remap: Vec<u32> = Vec::new();
    let mut at = 0;
    while at < placed.len() {
        let mesh = placed[at].0;
        let end = at + placed[at..].partition_point(|e| e.0 == mesh);
        let src = meshes[mesh as usize]
            .take()
            .expect("each mesh is split once");
        let mut run = at;
        while run < end {
            let piece = placed[run].1;
            let stop = run + placed[run..end].partition_point(|e| e.1 == piece);
            let tris = placed[run..stop].iter().map(|e| e.2);
            out[piece as usize]
                .meshes
                .push(sub_mesh(&src, tris, &mut remap));
            run = stop;
        }
        at = end;
    }
    out
}

/// Cut `keys` into `pieces` runs of nearly equal length by recursive median splits along
/// the longest axis of their centroids' bounds; `ranges` gets the runs (offset by
/// `base`) in order. Ties order by mesh and triangle, so the cut is deterministic.
fn partition(
    keys: &mut [Key],
    base: usize,
    pieces: usize,
    ranges: &mut Vec<std::ops::Range<usize>>,
) {
    if pieces <= 1 || keys.len() <= 1 {
        ranges.push(base..base + keys.len());
        for _ in 1..pieces {
            ranges.push(base + keys.len()..base + keys.len());
        }
        return;
    }
    let (mut lo, mut hi) = (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY));
    for k in keys.iter() {
        let c = Vec3::from_array(k.c);
        lo = lo.min(c);
        hi = hi.max(c);
    }
    let ext = hi - lo;
    let axis = if ext.x >= ext.y && ext.x >= ext.z {
        0
    } else if ext.y >= ext.z {
        1
    } else {
        2
    };
    let left = pieces / 2;
    let mid = keys.len() * left / pieces;
    let cmp = |a: &Key, b: &Key| -> Ordering {
        a.c[axis]
            .total_cmp(&b.c[axis])
            .then(a.mesh.cmp(&b.mesh))
            .then(a.tri.cmp(&b.tri))
    };
    keys.select_nth_unstable_by(mid, cmp);
    let (l, r) = keys.split_at_mut(mid);
    partition(l, base, left, ranges);
    partition(r, base + mid, pieces - left, ranges);
}

/// The triangles `tris` (ascending) of `src` as a mesh of their own, with only the
/// vertices they use and each triangle's number in the mesh `src` came from. `remap` is
/// scratch (all `u32::MAX` between calls).
fn sub_mesh(src: &MeshPrim, tris: impl Iterator<Item = u32>, remap: &mut Vec<u32>) -> MeshPrim {
    let m = &src.mesh;
    if remap.len() < m.positions.len() {
        remap.resize(m.positions.len(), u32::MAX);
    }
    let mut verts: Vec<u32> = Vec::new();
    let mut indices = Vec::new();
    let mut source = Vec::new();
    let mut faces = m.face_indices.as_ref().map(|_| Vec::new());
    for t in tris {
        for k in 0..3 {
            let v = m.indices[t as usize * 3 + k];
            let slot = &mut remap[v as usize];
            if *slot == u32::MAX {
                *slot = verts.len() as u32;
                verts.push(v);
            }
            indices.push(*slot);
        }
        source.push(src.source_tri(t));
        if let (Some(out), Some(fi)) = (faces.as_mut(), m.face_indices.as_ref()) {
            out.push(fi[t as usize]);
        }
    }
    for &v in &verts {
        remap[v as usize] = u32::MAX;
    }
    let pick = |a: &[Vec3]| verts.iter().map(|&v| a[v as usize]).collect::<Vec<_>>();
    let mesh = TriangleMesh {
        positions: pick(&m.positions).into(),
        normals: m.normals.as_deref().map(|n| pick(n).into()),
        uvs: m.uvs.as_ref().map(|uv| {
            verts
                .iter()
                .map(|&v| uv[v as usize])
                .collect::<Vec<_>>()
                .into()
        }),
        indices: indices.into(),
        face_indices: faces.map(Into::into),
        flip_normal: m.flip_normal,
    };
    MeshPrim {
        mesh,
        attrs: src.attrs.clone(),
        source_tris: Some(source.into()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::PrimAttrs;

    fn grid(n: u32) -> TriangleMesh {
        let mut positions = Vec::new();
        for y in 0..=n {
            for x in 0..=n {
                positions.push(Vec3::new(x as f32, (x * y % 7) as f32 * 0.1, y as f32));
            }
        }
        let mut indices = Vec::new();
        for y in 0..n {
            for x in 0..n {
                let v = y * (n + 1) + x;
                indices.extend([v, v + 1, v + n + 1, v + 1, v + n + 2, v + n + 1]);
            }
        }
        let tris = indices.len() / 3;
        TriangleMesh {
            uvs: Some(
                positions
                    .iter()
                    .map(|p| glam::Vec2::new(p.x, p.z))
                    .collect(),
            ),
            normals: None,
            positions: positions.into(),
            indices: indices.into(),
            face_indices: Some((0..tris as i32).collect()),
            flip_normal: false,
        }
    }

    #[test]
    fn a_large_blas_is_cut_into_bounded_pieces_that_keep_every_triangle() {
        let desc = BlasDesc {
            name: "world".into(),
            meshes: vec![
                MeshPrim::new(grid(20), PrimAttrs::default()),
                MeshPrim::new(
                    grid(5),
                    PrimAttrs {
                        material: 3,
                        light: Some(10),
                        alpha: None,
                    },
                ),
            ],
            ..Default::default()
        };
        let original = desc.clone();
        let small = BlasDesc {
            name: "rock".into(),
            meshes: vec![MeshPrim::new(grid(2), PrimAttrs::default())],
            ..Default::default()
        };
        let (blases, instances) = split_large(
            vec![desc, small],
            vec![(1, Mat4::IDENTITY), (0, Mat4::IDENTITY)],
            130,
        );
        let total = original.triangles();
        let n = total.div_ceil(130);
        assert_eq!(blases.len(), 1 + n);
        assert_eq!(blases[1].name, "rock");
        assert_eq!(blases[0].name, "world");
        assert_eq!(blases[2].name, "world/1");
        assert!(blases.iter().all(|b| b.triangles() <= 130));
        // The small BLAS keeps its number and instance; the split one's instance became
        // one per piece, where it was.
        let mut want = vec![(1u32, Mat4::IDENTITY), (0, Mat4::IDENTITY)];
        want.extend((2..1 + n as u32).map(|b| (b, Mat4::IDENTITY)));
        assert_eq!(instances, want);
        // Every triangle is in exactly one piece, with its corners, uvs, face index,
        // attributes and light number.
        let mut seen = vec![vec![false; 0]; 2];
        for (mi, m) in original.meshes.iter().enumerate() {
            seen[mi] = vec![false; m.mesh.len()];
        }
        for b in std::iter::once(&blases[0]).chain(&blases[2..]) {
            for sub in &b.meshes {
                let mi = if sub.attrs.material == 3 { 1 } else { 0 };
                let src = &original.meshes[mi];
                assert_eq!(sub.attrs.light, src.attrs.light);
                for t in 0..sub.mesh.len() as u32 {
                    let s = sub.source_tri(t);
                    assert!(!seen[mi][s as usize], "triangle {s} twice");
                    seen[mi][s as usize] = true;
                    assert_eq!(sub.mesh.corners(t), src.mesh.corners(s));
                    assert_eq!(
                        sub.mesh.face_indices.as_ref().unwrap()[t as usize],
                        src.mesh.face_indices.as_ref().unwrap()[s as usize]
                    );
                    for k in 0..3 {
                        let (a, b) = (
                            sub.mesh.indices[t as usize * 3 + k],
                            src.mesh.indices[s as usize * 3 + k],
                        );
                        assert_eq!(
                            sub.mesh.uvs.as_ref().unwrap()[a as usize],
                            src.mesh.uvs.as_ref().unwrap()[b as usize]
                        );
                    }
                }
            }
        }
        assert!(seen.iter().flatten().all(|&s| s), "a triangle was lost");
        // The pieces are spatially apart: their bounds overlap little.
        let bounds: Vec<(Vec3, Vec3)> = std::iter::once(&blases[0])
            .chain(&blases[2..])
            .map(|b| {
                let mut lo = Vec3::splat(f32::INFINITY);
                let mut hi = Vec3::splat(f32::NEG_INFINITY);
                for m in &b.meshes {
                    for p in &m.mesh.positions {
                        lo = lo.min(*p);
                        hi = hi.max(*p);
                    }
                }
                (lo, hi)
            })
            .collect();
        let area: f32 = bounds.iter().map(|(l, h)| (h.x - l.x) * (h.z - l.z)).sum();
        assert!(area < 20.0 * 20.0 * 1.6, "pieces overlap: {area}");
    }

    #[test]
    fn blases_within_the_limit_are_untouched() {
        let desc = BlasDesc {
            name: "world".into(),
            meshes: vec![MeshPrim::new(grid(4), PrimAttrs::default())],
            ..Default::default()
        };
        let (b, i) = split_large(vec![desc], vec![(0, Mat4::IDENTITY)], 32);
        assert_eq!(b.len(), 1);
        assert!(b[0].meshes[0].source_tris.is_none());
        assert_eq!(i, vec![(0, Mat4::IDENTITY)]);
        assert!(is_world("world") && is_world("world-alpha/3") && !is_world("worlds"));
    }
}
