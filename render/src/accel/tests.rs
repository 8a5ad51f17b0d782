//! Tests of the BVH against brute force, edge cases and kernel equivalence.

use super::*;

/// Small deterministic RNG (SplitMix64) so tests need no dependency.
struct Rng(u64);

impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn f(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }
    fn range(&mut self, a: f32, b: f32) -> f32 {
        a + (b - a) * self.f()
    }
    fn v3(&mut self, lo: Vec3, hi: Vec3) -> Vec3 {
        Vec3::new(
            self.range(lo.x, hi.x),
            self.range(lo.y, hi.y),
            self.range(lo.z, hi.z),
        )
    }
    fn dir(&mut self) -> Vec3 {
        let z = self.range(-1.0, 1.0);
        let phi = self.range(0.0, std::f32::consts::TAU);
        let r = (1.0 - z * z).max(0.0).sqrt();
        Vec3::new(r * phi.cos(), r * phi.sin(), z)
    }
}

/// Brute-force closest hit with the same tie rule as the BVH.
fn brute(
    tris: &[[Vec3; 3]],
    ray: &Ray,
    accept: &mut dyn FnMut(u32, f32, f32) -> bool,
) -> Option<TriHit> {
    let mut best: Option<TriHit> = None;
    for (i, t) in tris.iter().enumerate() {
        if let Some((tt, u, v)) = intersect_triangle(t, ray) {
            let better = match best {
                None => true,
                Some(b) => tt < b.t || (tt == b.t && (i as u32) < b.prim),
            };
            if better && accept(i as u32, u, v) {
                best = Some(TriHit {
                    t: tt,
                    prim: i as u32,
                    u,
                    v,
                });
            }
        }
    }
    best
}

fn random_soup(rng: &mut Rng, n: usize) -> Vec<[Vec3; 3]> {
    (0..n)
        .map(|_| {
            let c = rng.v3(Vec3::splat(-10.0), Vec3::splat(10.0));
            let s = 0.05 + 2.0 * rng.f() * rng.f();
            [c + rng.dir() * s, c + rng.dir() * s, c + rng.dir() * s]
        })
        .collect()
}

/// Axis-aligned grid of quads on z = 0 and x = 3 (shared edges, flat boxes).
fn grid(n: usize) -> Vec<[Vec3; 3]> {
    let mut v = Vec::new();
    for i in 0..n {
        for j in 0..n {
            let (x, y) = (i as f32 - n as f32 / 2.0, j as f32 - n as f32 / 2.0);
            let p = |a: f32, b: f32| Vec3::new(x + a, y + b, 0.0);
            v.push([p(0.0, 0.0), p(1.0, 0.0), p(1.0, 1.0)]);
            v.push([p(0.0, 0.0), p(1.0, 1.0), p(0.0, 1.0)]);
            let q = |a: f32, b: f32| Vec3::new(3.0, x + a, y + b);
            v.push([q(0.0, 0.0), q(1.0, 0.0), q(1.0, 1.0)]);
            v.push([q(0.0, 0.0), q(1.0, 1.0), q(0.0, 1.0)]);
        }
    }
    v
}

/// Rays of several kinds: random, axis-aligned (zero direction components), from inside.
fn rays(rng: &mut Rng, n: usize, lo: Vec3, hi: Vec3) -> Vec<Ray> {
    let ext = hi - lo;
    (0..n)
        .map(|i| {
            let origin = rng.v3(lo - ext * 0.1, hi + ext * 0.1);
            let mut dir = rng.dir() * rng.range(0.1, 10.0);
            match i % 5 {
                1 => {
                    let k = (rng.next_u64() % 3) as usize;
                    dir[k] = 0.0;
                }
                2 => {
                    let k = (rng.next_u64() % 3) as usize;
                    dir = Vec3::ZERO;
                    dir[k] = if rng.f() < 0.5 { -1.0 } else { 1.0 };
                }
                _ => {}
            }
            let (tmin, tmax) = match i % 7 {
                3 => (rng.range(0.0, 1.0), rng.range(1.0, 5.0)),
                5 => (-1.0, f32::INFINITY),
                _ => (0.0, f32::INFINITY),
            };
            Ray {
                origin,
                dir,
                tmin,
                tmax,
            }
        })
        .collect()
}

#[derive(Default, Debug)]
struct Mismatch {
    t: usize,
    prim: usize,
    occ: usize,
    ties: usize,
}

/// Compare BVH against brute force; also checks both kernels agree bit for bit.
fn check(tris: &[[Vec3; 3]], rays: &[Ray]) -> Mismatch {
    check_with(tris, rays, BuildQuality::default())
}

fn check_with(tris: &[[Vec3; 3]], rays: &[Ray], quality: BuildQuality) -> Mismatch {
    let bvh = TriBvh::build_with(tris, quality);
    let mut scalar = bvh.clone();
    scalar.set_force_scalar(true);
    let mut m = Mismatch::default();
    for ray in rays {
        let got = bvh.intersect(ray);
        assert_eq!(got, scalar.intersect(ray), "kernels differ for {ray:?}");
        let occ = bvh.occluded(ray);
        assert_eq!(
            occ,
            scalar.occluded(ray),
            "kernels differ (occluded) for {ray:?}"
        );
        assert_eq!(
            occ,
            got.is_some() || occ,
            "occluded must be true when a hit exists"
        );
        let want = brute(tris, ray, &mut |_, _, _| true);
        if occ != want.is_some() {
            m.occ += 1;
        }
        match (got, want) {
            (Some(g), Some(w)) => {
                assert!(g.t > ray.tmin && g.t < ray.tmax);
                if (g.t - w.t).abs() > 1e-6 * w.t.abs() {
                    m.t += 1;
                } else if g.prim != w.prim {
                    if g.t == w.t {
                        m.ties += 1;
                    } else {
                        m.prim += 1;
                    }
                }
            }
            (None, None) => {}
            _ => m.t += 1,
        }
    }
    m
}

#[test]
fn bvh_is_send_and_sync() {
    fn check<T: Send + Sync>() {}
    check::<TriBvh>();
}

#[test]
fn empty_and_degenerate() {
    let ray = Ray {
        origin: Vec3::ZERO,
        dir: Vec3::X,
        tmin: 0.0,
        tmax: f32::INFINITY,
    };
    for tris in [
        vec![],
        vec![[Vec3::ZERO; 3], [Vec3::ZERO, Vec3::X, Vec3::X * 2.0]],
        vec![[Vec3::splat(f32::NAN), Vec3::X, Vec3::Y]],
    ] {
        let bvh = TriBvh::build(&tris);
        assert_eq!(bvh.node_count(), 0);
        assert_eq!(bvh.intersect(&ray), None);
        assert!(!bvh.occluded(&ray));
        assert_eq!(bvh.bounds(), (Vec3::ZERO, Vec3::ZERO));
    }
}

#[test]
fn single_triangle_exact_values_and_strict_range() {
    let tri = [
        Vec3::new(2.0, -1.0, -1.0),
        Vec3::new(2.0, 1.0, -1.0),
        Vec3::new(2.0, -1.0, 1.0),
    ];
    for scalar in [false, true] {
        let mut bvh = TriBvh::build(&[tri]);
        bvh.set_force_scalar(scalar);
        assert_eq!(
            bvh.bounds(),
            (Vec3::new(2.0, -1.0, -1.0), Vec3::new(2.0, 1.0, 1.0))
        );
        let mut ray = Ray {
            origin: Vec3::new(0.0, -0.5, 0.0),
            dir: Vec3::X * 2.0,
            tmin: 0.0,
            tmax: f32::INFINITY,
        };
        let h = bvh.intersect(&ray).expect("hit");
        assert_eq!(h.t, 1.0);
        assert_eq!(h.prim, 0);
        assert!(
            (h.u - 0.25).abs() < 1e-6 && (h.v - 0.5).abs() < 1e-6,
            "{h:?}"
        );
        // tmax and tmin are exclusive.
        ray.tmax = 1.0;
        assert_eq!(bvh.intersect(&ray), None);
        assert!(!bvh.occluded(&ray));
        ray.tmax = 1.0f32.next_up();
        assert!(bvh.intersect(&ray).is_some());
        assert!(bvh.occluded(&ray));
        ray.tmin = 1.0;
        ray.tmax = f32::INFINITY;
        assert_eq!(bvh.intersect(&ray), None);
        ray.tmin = 1.0f32.next_down();
        assert!(bvh.occluded(&ray));
        // Pointing away, zero direction and NaN rays miss.
        ray.tmin = 0.0;
        ray.dir = -Vec3::X;
        assert!(!bvh.occluded(&ray));
        ray.dir = Vec3::ZERO;
        assert_eq!(bvh.intersect(&ray), None);
        ray.dir = Vec3::new(f32::NAN, 0.0, 0.0);
        assert_eq!(bvh.intersect(&ray), None);
        // Edge and vertex hits are inclusive.
        for o in [
            Vec3::new(0.0, -1.0, 0.0),
            Vec3::new(0.0, -1.0, -1.0),
            Vec3::new(0.0, 0.0, 0.0),
        ] {
            let r = Ray {
                origin: o,
                dir: Vec3::X,
                tmin: 0.0,
                tmax: f32::INFINITY,
            };
            assert_eq!(bvh.intersect(&r).map(|h| h.t), Some(2.0), "{o}");
        }
    }
}

#[test]
fn ties_resolve_to_smaller_index() {
    let a = [
        Vec3::new(0.0, 0.0, 1.0),
        Vec3::new(1.0, 0.0, 1.0),
        Vec3::new(0.0, 1.0, 1.0),
    ];
    let mut tris = vec![
        [
            Vec3::splat(5.0),
            Vec3::new(6.0, 5.0, 5.0),
            Vec3::new(5.0, 6.0, 5.0)
        ];
        40
    ];
    tris[7] = a;
    tris[31] = a;
    tris[12] = a;
    let bvh = TriBvh::build(&tris);
    let ray = Ray {
        origin: Vec3::new(0.2, 0.2, 0.0),
        dir: Vec3::Z,
        tmin: 0.0,
        tmax: f32::INFINITY,
    };
    assert_eq!(bvh.intersect(&ray).unwrap().prim, 7);
    // Filter rejecting 7 gives the next smallest at the same t.
    let h = bvh.intersect_filtered(&ray, &mut |p, _, _| p != 7).unwrap();
    assert_eq!((h.prim, h.t), (12, 1.0));
    assert!(!bvh.occluded_filtered(&ray, &mut |p, _, _| p > 40));
}

#[test]
fn random_soup_matches_brute_force() {
    let mut rng = Rng(1);
    let tris = random_soup(&mut rng, 3000);
    let rs = rays(&mut rng, 100_000, Vec3::splat(-10.0), Vec3::splat(10.0));
    let m = check(&tris, &rs);
    eprintln!("soup: {m:?}");
    assert_eq!((m.t, m.prim, m.occ), (0, 0, 0), "{m:?}");
}

#[test]
fn other_build_qualities_match_brute_force() {
    let mut rng = Rng(8);
    // Few large triangles among small ones, so that pre-splitting actually splits.
    let mut tris = random_soup(&mut rng, 1500);
    for _ in 0..20 {
        let c = rng.v3(Vec3::splat(-10.0), Vec3::splat(10.0));
        tris.push([
            c + rng.dir() * 15.0,
            c + rng.dir() * 15.0,
            c + rng.dir() * 15.0,
        ]);
    }
    let rs = rays(&mut rng, 20_000, Vec3::splat(-10.0), Vec3::splat(10.0));
    for q in [BuildQuality::Fast, BuildQuality::High] {
        let m = check_with(&tris, &rs, q);
        assert_eq!((m.t, m.prim, m.occ), (0, 0, 0), "{q:?}: {m:?}");
    }
}

#[test]
fn grid_with_shared_edges_matches_brute_force() {
    let mut rng = Rng(2);
    let tris = grid(24);
    let bvh = TriBvh::build(&tris);
    let (lo, hi) = bvh.bounds();
    let mut rs = rays(&mut rng, 50_000, lo, hi);
    // Rays through grid vertices and along edges.
    for i in 0..2000 {
        let x = (i % 24) as f32 - 12.0;
        let y = (i / 24 % 24) as f32 - 12.0;
        rs.push(Ray {
            origin: Vec3::new(x, y, 5.0),
            dir: -Vec3::Z,
            tmin: 0.0,
            tmax: f32::INFINITY,
        });
        rs.push(Ray {
            origin: Vec3::new(x + 0.5, y, 1e-3),
            dir: Vec3::Y,
            tmin: 0.0,
            tmax: f32::INFINITY,
        });
        rs.push(Ray {
            origin: Vec3::new(-20.0, x, y),
            dir: Vec3::X,
            tmin: 0.0,
            tmax: f32::INFINITY,
        });
    }
    let m = check(&tris, &rs);
    eprintln!("grid: {m:?}");
    assert_eq!((m.t, m.prim, m.occ), (0, 0, 0), "{m:?}");
}

#[test]
fn filtered_queries_match_brute_force() {
    let mut rng = Rng(3);
    let tris = random_soup(&mut rng, 2000);
    let bvh = TriBvh::build(&tris);
    let rs = rays(&mut rng, 20_000, Vec3::splat(-10.0), Vec3::splat(10.0));
    // Accept depends on prim and barycentrics (like an alpha texture).
    let acc = |p: u32, u: f32, v: f32| !p.is_multiple_of(3) && (u + 2.0 * v).fract() < 0.7;
    let mut hits = 0;
    for ray in &rs {
        let got = bvh.intersect_filtered(ray, &mut |p, u, v| acc(p, u, v));
        let want = brute(&tris, ray, &mut |p, u, v| acc(p, u, v));
        assert_eq!(got, want, "{ray:?}");
        let occ = bvh.occluded_filtered(ray, &mut |p, u, v| acc(p, u, v));
        assert_eq!(occ, want.is_some(), "{ray:?}");
        hits += want.is_some() as usize;
    }
    assert!(hits > 1000, "test must exercise hits: {hits}");
}

#[test]
fn bytes_round_trip_and_corruption() {
    let mut rng = Rng(4);
    let tris = random_soup(&mut rng, 1000);
    let bvh = TriBvh::build(&tris);
    let back = TriBvh::from_bytes(bvh.node_bytes(), bvh.block_bytes()).unwrap();
    assert_eq!(back.bounds(), bvh.bounds());
    for ray in rays(&mut rng, 2000, Vec3::splat(-10.0), Vec3::splat(10.0)) {
        assert_eq!(back.intersect(&ray), bvh.intersect(&ray));
    }
    assert!(matches!(
        TriBvh::from_bytes(&bvh.node_bytes()[1..], bvh.block_bytes()),
        Err(BvhError::BadBytes { .. })
    ));
    let mut nodes = bvh.parts().nodes.to_vec();
    nodes[0].tri_block_base = u32::MAX / 2;
    nodes[0].child_meta[0] = 0b0010_0000;
    nodes[0].imask &= !1;
    assert!(TriBvh::from_parts(nodes, bvh.parts().blocks.to_vec()).is_err());
}

#[test]
fn same_answers_on_all_threads() {
    let mut rng = Rng(5);
    let tris = random_soup(&mut rng, 2000);
    let bvh = TriBvh::build(&tris);
    let rs = rays(&mut rng, 4000, Vec3::splat(-10.0), Vec3::splat(10.0));
    let serial: Vec<_> = rs.iter().map(|r| bvh.intersect(r)).collect();
    let bvh = &bvh;
    let par: Vec<Vec<_>> = std::thread::scope(|s| {
        let hs: Vec<_> = (0..4)
            .map(|_| s.spawn(|| rs.iter().map(|r| bvh.intersect(r)).collect::<Vec<_>>()))
            .collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for p in par {
        assert_eq!(p, serial);
    }
}

/// Minimal reader for the bmw-m6 PLY meshes (binary little endian, float xyz + extra
/// float properties, uint8 counts + int indices); test-only.
fn read_ply(path: &std::path::Path) -> Option<Vec<[Vec3; 3]>> {
    let m = crate::geometry::ply::read_ply(path).ok()?;
    Some(
        m.tri_indices
            .chunks_exact(3)
            .map(|t| [0, 1, 2].map(|k| m.positions[t[k] as usize]))
            .collect(),
    )
}

#[test]
fn bmw_subset_matches_brute_force() {
    let Some(dir) = crate::test_scenes::scene_file("bmw-m6/geometry") else {
        return;
    };
    let mut tris = Vec::new();
    for i in [2, 12, 20] {
        tris.extend(read_ply(&dir.join(format!("mesh_{i:05}.ply"))).expect("bmw ply"));
    }
    assert!(tris.len() > 3000, "{}", tris.len());
    let mut rng = Rng(6);
    let bvh = TriBvh::build(&tris);
    let (lo, hi) = bvh.bounds();
    let mut rs = rays(&mut rng, 10_000, lo, hi);
    // Path-tracing-like rays leaving surfaces.
    for _ in 0..10_000 {
        let t = tris[(rng.next_u64() % tris.len() as u64) as usize];
        let (a, b) = (rng.f(), rng.f());
        let (a, b) = if a + b > 1.0 {
            (1.0 - a, 1.0 - b)
        } else {
            (a, b)
        };
        let p = t[0] + (t[1] - t[0]) * a + (t[2] - t[0]) * b;
        let n = (t[1] - t[0]).cross(t[2] - t[0]).normalize_or_zero();
        let mut d = rng.dir();
        if d.dot(n) < 0.0 {
            d = -d;
        }
        rs.push(Ray {
            origin: p + n * 1e-4 * (hi - lo).length(),
            dir: d,
            tmin: 0.0,
            tmax: f32::INFINITY,
        });
    }
    let m = check(&tris, &rs);
    eprintln!("bmw subset ({} tris): {m:?}", tris.len());
    assert_eq!((m.t, m.prim, m.occ), (0, 0, 0), "{m:?}");
}

/// A hand-made chain of 60 nodes (deeper than the inline stack supports): each node has
/// one internal child and one single-triangle leaf; all boxes span the whole scene.
fn chain(depth: usize) -> (Vec<BvhNode>, Vec<TriBlock>, Vec<[Vec3; 3]>) {
    let mut nodes = Vec::new();
    let mut blocks = Vec::new();
    let mut tris = Vec::new();
    for i in 0..depth {
        let z = 1.0 + i as f32 * 0.5;
        let tri = [
            Vec3::new(-1.0, -1.0, z),
            Vec3::new(3.0, -1.0, z),
            Vec3::new(-1.0, 3.0, z),
        ];
        let e1 = tri[0] - tri[1];
        let e2 = tri[2] - tri[0];
        let mut prim = [EMPTY_PRIM; 8];
        prim[0] = i as u32;
        let b = TriBlock {
            v0: [[tri[0].x; 8], [tri[0].y; 8], [tri[0].z; 8]],
            e1: [[e1.x; 8], [e1.y; 8], [e1.z; 8]],
            e2: [[e2.x; 8], [e2.y; 8], [e2.z; 8]],
            prim,
        };
        blocks.push(b);
        tris.push(tri);
        let mut n = BvhNode {
            p: [-2.0, -2.0, -2.0],
            // step 1.0 (exponent 127): boxes up to 255 units.
            e: [127; 3],
            imask: if i + 1 < depth { 1 } else { 0 },
            child_base: i as u32 + 1,
            tri_block_base: i as u32,
            ..Default::default()
        };
        if i + 1 < depth {
            n.child_meta[0] = 0b0010_0000 | 24;
        }
        n.child_meta[1] = 0b0010_0000;
        for q in 0..6 {
            n.q[q] = if q % 2 == 0 { [0; 8] } else { [255; 8] };
        }
        nodes.push(n);
    }
    (nodes, blocks, tris)
}

#[test]
fn deep_tree_from_parts_uses_heap_stack() {
    let (nodes, blocks, tris) = chain(60);
    let mut bvh = TriBvh::from_parts(nodes.clone(), blocks.clone()).unwrap();
    assert!(bvh.s.stack_need > traverse::INLINE_STACK);
    let mut rng = Rng(7);
    for scalar in [false, true] {
        bvh.set_force_scalar(scalar);
        for _ in 0..500 {
            let o = Vec3::new(
                rng.range(-0.5, 0.5),
                rng.range(-0.5, 0.5),
                rng.range(-1.0, 40.0),
            );
            let ray = Ray {
                origin: o,
                dir: Vec3::new(0.01, 0.02, 1.0),
                tmin: 0.0,
                tmax: f32::INFINITY,
            };
            assert_eq!(bvh.intersect(&ray), brute(&tris, &ray, &mut |_, _, _| true));
            let back = Ray {
                dir: -ray.dir,
                ..ray
            };
            assert_eq!(
                bvh.occluded(&back),
                brute(&tris, &back, &mut |_, _, _| true).is_some()
            );
        }
    }
    // A cycle (child pointing back to the root) must be rejected.
    let mut bad = nodes;
    bad[10].child_base = 0;
    assert!(TriBvh::from_parts(bad, blocks).is_err());
}

#[test]
fn sort_key_is_monotone() {
    let v = [
        f32::NEG_INFINITY,
        -1e30,
        -1.0,
        -1e-40,
        -0.0,
        0.0,
        1e-40,
        0.5,
        1.0,
        3e38,
        f32::INFINITY,
    ];
    for w in v.windows(2) {
        assert!(
            traverse::sort_key(w[0]) <= traverse::sort_key(w[1]),
            "{w:?}"
        );
        if w[0] != w[1] {
            assert!(traverse::sort_key(w[0]) < traverse::sort_key(w[1]), "{w:?}");
        }
    }
}

/// The BVH of `tris` cut at node `k` into two runs, the first holding nodes `..k` and
/// the blocks their leaves use (`None` if some node below `k` uses a block after one
/// that a node from `k` on uses: the split is then not a valid pair of parts).
fn split_runs(bvh: &TriBvh, k: usize) -> Option<Vec<BvhRun>> {
    let p = bvh.parts();
    let leaf_blocks = |n: &BvhNode| {
        let mut end = 0u32;
        for slot in 0..8 {
            let m = n.child_meta[slot];
            if m != 0 && n.imask & (1 << slot) == 0 {
                end = end.max((m & 0x1f) as u32 + (m >> 5).count_ones());
            }
        }
        let nb = end.div_ceil(BLOCK_LANES as u32);
        (nb > 0).then_some((n.tri_block_base, n.tri_block_base + nb))
    };
    let first_after = p.nodes[k..]
        .iter()
        .filter_map(leaf_blocks)
        .map(|r| r.0)
        .min()?;
    if p.nodes[..k]
        .iter()
        .filter_map(leaf_blocks)
        .any(|r| r.1 > first_after)
    {
        return None;
    }
    let b = first_after as usize;
    Some(vec![
        BvhRun {
            nodes: p.nodes[k..].to_vec().into(),
            node_base: k as u32,
            blocks: p.blocks[b..].to_vec().into(),
            block_base: b as u32,
        },
        BvhRun {
            nodes: p.nodes[..k].to_vec().into(),
            node_base: 0,
            blocks: p.blocks[..b].to_vec().into(),
            block_base: 0,
        },
    ])
}

#[test]
fn a_bvh_held_in_parts_answers_as_the_whole_and_incomplete_parts_are_refused() {
    let mut rng = Rng(7);
    let tris = random_soup(&mut rng, 4000);
    let whole = TriBvh::build(&tris);
    let n = whole.node_count();
    let (nn, nb) = (n as u32, whole.block_count() as u32);
    let k = (n / 3..n)
        .find(|&k| split_runs(&whole, k).is_some())
        .expect("a node to split at");
    let parted = PartedBvh::new(split_runs(&whole, k).unwrap(), nn, nb).unwrap();
    assert_eq!(parted.parts().len(), 2);
    assert_eq!(
        parted.abs_max(),
        whole.abs_max(),
        "padding derived from the data"
    );
    assert_eq!(parted.stack_need(), whole.stack_need());
    let rs = rays(&mut rng, 20_000, Vec3::splat(-10.0), Vec3::splat(10.0));
    let mut hits = 0;
    for r in &rs {
        let best = Best {
            t: r.tmax.next_down(),
            prim: u32::MAX,
        };
        let a = whole.intersect_beating(r, best);
        assert_eq!(parted.intersect_beating(r, best), a, "{r:?}");
        assert_eq!(parted.occluded(r), whole.occluded(r), "{r:?}");
        let odd = &mut |p: u32, _: f32, _: f32| p % 2 == 1;
        let odd2 = &mut |p: u32, _: f32, _: f32| p % 2 == 1;
        assert_eq!(
            parted.intersect_beating_filtered(r, best, odd),
            whole.intersect_beating_filtered(r, best, odd2)
        );
        hits += a.is_some() as u32;
    }
    assert!(hits > 1000, "{hits} hits");
    // A part missing, or one too many, is an error rather than rays that stop short.
    let mut missing = split_runs(&whole, k).unwrap();
    missing.remove(0);
    let e = PartedBvh::new(missing, nn, nb).unwrap_err().to_string();
    assert!(e.contains(&format!("of {nn} nodes")), "{e}");
    let mut twice = split_runs(&whole, k).unwrap();
    twice.extend(split_runs(&whole, k).unwrap());
    assert!(PartedBvh::new(twice, nn, nb).is_err());
}
