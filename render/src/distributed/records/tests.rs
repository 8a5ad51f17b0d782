//! Round trips and corruption of the record codec.
use super::*;

fn path() -> PathState {
    PathState {
        pixel: UVec2::new(17, 3),
        sample: 12,
        dim: 9,
        weight: 0.93,
        beta: Vec3::new(0.5, 0.25, 0.125),
        depth: 2,
        skips: 1,
        eta_scale: 2.25,
        any_non_specular: true,
        prev_p: Vec3::new(1.0, 2.0, 3.0),
        prev_pdf: 0.3,
        prev_specular: false,
    }
}

/// [`path`] as a camera path's initial state at origin `o` (nothing but its identity
/// travels).
fn fresh_path(o: Vec3) -> PathState {
    PathState {
        beta: Vec3::ONE,
        depth: 0,
        skips: 0,
        eta_scale: 1.0,
        any_non_specular: false,
        prev_specular: true,
        prev_pdf: 0.0,
        prev_p: o,
        ..path()
    }
}

fn round(rec: &Record) -> (Record, usize) {
    let mut w = Writer::default();
    rec.encode(&mut w, 640);
    let n = w.len();
    let bytes = w.finish();
    let mut r = Reader::open(&bytes).unwrap();
    let mut back = Record::decode(&mut r, 640).unwrap();
    assert!(r.at_end());
    // The filter weight is not sent (the receiver recomputes it from pixel and sample).
    match (&mut back, rec) {
        (Record::Ray(b), Record::Ray(o)) if !o.shadow => {
            assert!(b.path.weight.is_nan());
            b.path.weight = o.path.weight;
            if let (Some(bh), Some(oh)) = (&mut b.hit, &o.hit)
                && let (PrimHit::Tri { b1, b2, .. }, PrimHit::Tri { b1: o1, b2: o2, .. }) =
                    (&mut bh.prim, oh.prim)
            {
                assert!(b1.is_nan() && b2.is_nan());
                (*b1, *b2) = (o1, o2);
            }
        }
        (Record::Miss(b), Record::Miss(o)) => b.path.weight = o.path.weight,
        _ => {}
    }
    (back, n)
}

#[test]
fn records_round_trip_exactly() {
    let camera = fresh_path(Vec3::new(0.1, 0.2, 0.3));
    let recs = vec![
        Record::Ray(Box::new(RayMsg {
            shadow: false,
            camera: false,
            o: Vec3::new(0.1, 0.2, 0.3),
            d: Vec3::new(0.0, 0.6, 0.8),
            tmax: f32::INFINITY,
            path: camera,
            l: Vec3::ZERO,
            started: false,
            done: false,
            hit: None,
            entries: vec![],
        })),
        Record::Ray(Box::new(RayMsg {
            shadow: false,
            camera: false,
            o: Vec3::new(-1.0, 2.0, 3.0),
            d: Vec3::new(0.6, 0.0, -0.8),
            tmax: f32::INFINITY,
            path: path(),
            l: Vec3::ZERO,
            started: true,
            done: false,
            hit: Some(HitRef {
                t: 2.5,
                inst: 3,
                prim: PrimHit::Tri {
                    prim: 123456,
                    b1: 0.25,
                    b2: 0.5,
                },
                treelet: 7,
            }),
            entries: vec![
                Entry {
                    inst: 0,
                    node: 77,
                    t: 1.0,
                    treelet: UNKNOWN_TREELET,
                },
                Entry {
                    inst: 2,
                    node: u32::MAX,
                    t: 0.5,
                    treelet: UNKNOWN_TREELET,
                },
            ],
        })),
        Record::Ray(Box::new(RayMsg {
            shadow: true,
            camera: false,
            o: Vec3::ONE,
            d: Vec3::new(2.0, 0.0, 0.0),
            tmax: 0.9999,
            path: shadow_path(UVec2::new(5, 6), Vec3::ONE),
            l: Vec3::new(0.1, 0.2, 0.3),
            started: false,
            done: false,
            hit: None,
            entries: vec![],
        })),
        Record::Miss(Box::new(MissMsg {
            d: Vec3::Z,
            path: path(),
        })),
        Record::Sample(SampleMsg {
            pixel: 99999,
            rgb: Vec3::new(1.0, 2.0, 3.0),
        }),
        Record::Weights(WeightTile {
            x0: 1,
            y0: 2,
            w: 2,
            h: 1,
            samples: 4,
            weights: vec![0.5, 7.25],
        }),
        Record::Camera(CameraTask {
            x0: 0,
            y0: 16,
            w: 16,
            h: 16,
            s0: 0,
            s1: 64,
        }),
    ];
    for rec in &recs {
        let (back, n) = round(rec);
        if let Record::Ray(r) = rec {
            eprintln!(
                "ray record (shadow {}, hit {}, {} entries): {n} bytes",
                r.shadow,
                r.hit.is_some(),
                r.entries.len()
            );
        }
        // A camera path's state is implied: pixel, sample, dimension and weight only.
        assert_eq!(&back, rec);
    }
}

#[test]
fn truncated_and_garbage_records_are_errors() {
    let rec = Record::Ray(Box::new(RayMsg {
        shadow: false,
        camera: false,
        o: Vec3::ONE,
        d: Vec3::X,
        tmax: 5.0,
        path: path(),
        l: Vec3::ZERO,
        started: true,
        done: false,
        hit: None,
        entries: vec![Entry {
            inst: 1,
            node: 2,
            t: 3.0,
            treelet: UNKNOWN_TREELET,
        }],
    }));
    let mut w = Writer::default();
    rec.encode(&mut w, 64);
    let bytes = w.finish();
    for n in 0..bytes.len() {
        let r = Reader::open(&bytes[..n]).and_then(|mut r| Record::decode(&mut r, 64));
        assert!(r.is_err(), "cut at {n}");
    }
    assert!(
        Reader::open(&[200, 1, 2])
            .and_then(|mut r| Record::decode(&mut r, 64))
            .is_err()
    );
}

fn ray_with(d: Vec3, camera: bool, p: PathState) -> Record {
    Record::Ray(Box::new(RayMsg {
        shadow: false,
        camera,
        o: Vec3::new(0.5, -1.5, 2.25),
        d,
        tmax: f32::INFINITY,
        path: p,
        l: Vec3::ZERO,
        started: true,
        done: false,
        hit: None,
        entries: vec![],
    }))
}

#[test]
fn snapped_directions_travel_as_codes_and_decode_bit_exactly() {
    let off = Vec3::new(0.3, -0.4, 0.5).normalize();
    let on = crate::direction::snap(off);
    let (back_on, n_on) = round(&ray_with(on, false, path()));
    let (back_off, n_off) = round(&ray_with(off, false, path()));
    assert_eq!(back_on, ray_with(on, false, path()));
    assert_eq!(back_off, ray_with(off, false, path()));
    // Two u16 instead of three f32.
    assert_eq!(n_off - n_on, 8);
}

#[test]
fn camera_rays_travel_as_pixel_and_sample() {
    let fresh = fresh_path(Vec3::new(0.5, -1.5, 2.25));
    let d = crate::direction::snap(Vec3::new(0.0, 0.6, 0.8));
    let (back, n) = round(&ray_with(d, true, fresh));
    let (_, n_plain) = round(&ray_with(d, false, fresh));
    assert_eq!(n_plain - n, 12 + 4, "no origin and no direction code");
    let Record::Ray(b) = back else {
        panic!("not a ray")
    };
    assert!(b.camera && b.o.is_nan() && b.d.is_nan());
    assert_eq!(
        (b.path.pixel, b.path.sample, b.path.dim),
        (fresh.pixel, 12, 9)
    );
    // A path that has bounced is never sent as a camera ray, whatever the flag says.
    let (back, _) = round(&ray_with(d, true, path()));
    let Record::Ray(b) = back else {
        panic!("not a ray")
    };
    assert!(!b.camera);
    assert_eq!(b.o, Vec3::new(0.5, -1.5, 2.25));
}
