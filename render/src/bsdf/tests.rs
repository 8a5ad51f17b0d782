//! Statistical checks run over every BxDF: energy conservation, agreement of
//! `sample_f` with `f`/`pdf`, pdf normalisation, reciprocity, and the coated-material
//! sanity checks.
//!
//! Tolerances: Monte Carlo comparisons use `K = 5` combined standard errors (computed
//! from the samples themselves) plus a small absolute slack for float round-off and for
//! the few degenerate samples pbrt's code discards; with fixed seeds the outcome is
//! deterministic, and a 5σ bound is loose enough not to flake when sample streams
//! change, yet a systematic error of a few percent fails it.

use super::testutil::{
    Stat, TestRng, assert_agree, estimate_by_sampling, estimate_by_uniform, uniform_sphere,
};
use super::*;
use std::f32::consts::PI;

const K: f64 = 5.0;
const IMP: TransportMode = TransportMode::Importance;
const RAD: TransportMode = TransportMode::Radiance;

fn tr(ax: f32, ay: f32) -> TrowbridgeReitz {
    TrowbridgeReitz::new(ax, ay)
}

/// Gold-like and copper-like conductor indices (rough RGB values, only for tests).
const AU_ETA: Vec3 = Vec3::new(0.18, 0.42, 1.37);
const AU_K: Vec3 = Vec3::new(3.42, 2.35, 1.77);
const CU_ETA: Vec3 = Vec3::new(0.27, 0.68, 1.32);
const CU_K: Vec3 = Vec3::new(3.61, 2.63, 2.29);

struct Case {
    name: &'static str,
    bxdf: Bxdf,
    /// Layered BxDFs return proportional pdfs and stochastic values.
    layered: bool,
    /// Allowed relative disagreement between the `sample_f` and `f` albedo estimates
    /// beyond the statistical bound (see `ROUGH_COAT_BIAS`).
    rel_bias: f64,
}

/// pbrt-v4's `LayeredBxDF::f` weights its exit-interface next-event estimate with
/// `PowerHeuristic(bs.pdf, exit.PDF(-w, wi))`, mixing a density over the inside
/// direction with one over the outside direction. With a rough coat the two MIS
/// weights then do not sum to one and `f()` is biased against `sample_f()`. We keep
/// pbrt's formula (reference renders are made with it); the measured disagreement is
/// ~6% for the cases below (it vanishes when the weight uses `exit.pdf(wi, -w)`, which
/// `rough_coat_walk_is_consistent`). Measured: `sample_f` 5–10% below `f` for the
/// rough-coat cases here, so they get a 15% relative allowance, and the rest of the
/// walk is checked tightly by `rough_coat_walk_is_consistent`.
const ROUGH_COAT_BIAS: f64 = 0.15;

fn layered_params(f: impl FnOnce(&mut LayeredParams)) -> LayeredParams {
    let mut p = LayeredParams::default();
    f(&mut p);
    p
}

fn cases() -> Vec<Case> {
    let (ceta, ck) = conductor_eta_k_from_reflectance(Vec3::new(0.9, 0.6, 0.3));
    let mut v = vec![
        Case {
            name: "diffuse white",
            bxdf: Bxdf::diffuse(Vec3::ONE),
            layered: false,
            rel_bias: 0.0,
        },
        Case {
            name: "diffuse colour",
            bxdf: Bxdf::diffuse(Vec3::new(0.8, 0.4, 0.1)),
            layered: false,
            rel_bias: 0.0,
        },
        Case {
            name: "conductor smooth",
            bxdf: Bxdf::conductor(AU_ETA, AU_K, tr(0.0, 0.0)),
            layered: false,
            rel_bias: 0.0,
        },
        Case {
            name: "conductor rough",
            bxdf: Bxdf::conductor(AU_ETA, AU_K, tr(0.3, 0.3)),
            layered: false,
            rel_bias: 0.0,
        },
        Case {
            name: "conductor aniso",
            bxdf: Bxdf::conductor(CU_ETA, CU_K, tr(0.45, 0.12)),
            layered: false,
            rel_bias: 0.0,
        },
        Case {
            name: "conductor refl-param",
            bxdf: Bxdf::conductor(ceta, ck, tr(0.7, 0.7)),
            layered: false,
            rel_bias: 0.0,
        },
        Case {
            name: "dielectric smooth",
            bxdf: Bxdf::dielectric(1.5, tr(0.0, 0.0)),
            layered: false,
            rel_bias: 0.0,
        },
        Case {
            name: "dielectric rough",
            bxdf: Bxdf::dielectric(1.5, tr(0.3, 0.3)),
            layered: false,
            rel_bias: 0.0,
        },
        Case {
            name: "dielectric aniso",
            bxdf: Bxdf::dielectric(1.33, tr(0.4, 0.15)),
            layered: false,
            rel_bias: 0.0,
        },
        Case {
            name: "dielectric eta<1",
            bxdf: Bxdf::dielectric(1.0 / 1.5, tr(0.5, 0.5)),
            layered: false,
            rel_bias: 0.0,
        },
        Case {
            name: "dielectric eta=1",
            bxdf: Bxdf::dielectric(1.0, tr(0.3, 0.3)),
            layered: false,
            rel_bias: 0.0,
        },
        Case {
            name: "thin dielectric",
            bxdf: Bxdf::thin_dielectric(1.5),
            layered: false,
            rel_bias: 0.0,
        },
        Case {
            name: "diffuse transmission",
            bxdf: Bxdf::diffuse_transmission(Vec3::new(0.5, 0.3, 0.2), Vec3::new(0.3, 0.6, 0.1)),
            layered: false,
            rel_bias: 0.0,
        },
    ];
    v.extend([
        Case {
            name: "coated diffuse default",
            bxdf: Bxdf::coated_diffuse(Vec3::new(0.7, 0.5, 0.2), &LayeredParams::default()),
            layered: true,
            rel_bias: 0.0,
        },
        Case {
            // A thick non-scattering coat makes the exp(-d/|cos|) attenuation matter.
            name: "coated diffuse thick absorbing",
            bxdf: Bxdf::coated_diffuse(Vec3::splat(0.8), &layered_params(|p| p.thickness = 0.5)),
            layered: true,
            rel_bias: 0.0,
        },
        Case {
            name: "coated diffuse rough + medium",
            bxdf: Bxdf::coated_diffuse(
                Vec3::new(0.6, 0.6, 0.6),
                &layered_params(|p| {
                    p.interface = tr(0.3, 0.3);
                    p.albedo = Vec3::new(0.8, 0.5, 0.2);
                    p.g = 0.4;
                    p.thickness = 0.2;
                    // f() (next-event estimation at every vertex) and sample_f() (path
                    // must exit within max_depth events) truncate the walk differently;
                    // with a scattering medium the default depth 10 makes them differ
                    // by ~6% (pbrt has the same bias). A deep walk makes both converge
                    // so the consistency check is meaningful.
                    p.max_depth = 100;
                }),
            ),
            layered: true,
            rel_bias: ROUGH_COAT_BIAS,
        },
        Case {
            name: "coated conductor default",
            bxdf: Bxdf::coated_conductor(CU_ETA, CU_K, tr(0.0, 0.0), &LayeredParams::default()),
            layered: true,
            rel_bias: 0.0,
        },
        Case {
            name: "coated conductor rough",
            bxdf: Bxdf::coated_conductor(
                AU_ETA,
                AU_K,
                tr(0.4, 0.15),
                &layered_params(|p| p.interface = tr(0.2, 0.2)),
            ),
            layered: true,
            rel_bias: ROUGH_COAT_BIAS,
        },
    ]);
    v
}

/// Outgoing directions: normal, oblique, near-grazing, with varied azimuth (for the
/// anisotropic lobes), on both sides.
fn wos() -> Vec<Vec3> {
    [
        Vec3::new(0.0, 0.0, 1.0),
        Vec3::new(0.5, 0.3, 0.8),
        Vec3::new(-0.2, 0.95, 0.2),
        Vec3::new(0.3, -0.4, -0.85),
        Vec3::new(-0.9, -0.1, -0.35),
    ]
    .into_iter()
    .map(Vec3::normalize)
    .collect()
}

fn n_samples(c: &Case) -> u32 {
    if c.layered { 60_000 } else { 150_000 }
}

/// (1) Directional albedo ∫ f |cos| ≤ 1 (in Importance mode, and in Radiance mode for
/// BxDFs whose transmission is not η²-scaled), and exactly 1 for white diffuse.
#[test]
fn energy_is_conserved() {
    let mut rng = TestRng::new(1);
    for c in cases() {
        let dielectric = matches!(c.bxdf, Bxdf::Dielectric(_));
        let modes: &[TransportMode] = if dielectric { &[IMP] } else { &[IMP, RAD] };
        for &mode in modes {
            for wo in wos() {
                let e = estimate_by_sampling(
                    &c.bxdf,
                    wo,
                    mode,
                    SampleFlags::ALL,
                    n_samples(&c) / 2,
                    &mut rng,
                );
                let (m, s) = (e.albedo.mean(), e.albedo.se());
                for ch in 0..3 {
                    assert!(
                        m[ch] <= 1.0 + K * s[ch] + 1e-3,
                        "{} {wo} {mode:?}: albedo {} ± {}",
                        c.name,
                        m[ch],
                        s[ch]
                    );
                }
                if c.name == "diffuse white" {
                    // Every sample weighs exactly R = 1.
                    assert!(m.iter().all(|x| (x - 1.0).abs() < 1e-4), "{m:?}");
                }
            }
        }
    }
}

/// White diffuse also integrates to 1 through `f` (uniform sphere sampling).
#[test]
fn white_diffuse_albedo_by_uniform_sampling() {
    let mut rng = TestRng::new(2);
    let b = Bxdf::diffuse(Vec3::ONE);
    for wo in wos() {
        let (fs, ps) = estimate_by_uniform(&b, wo, RAD, SampleFlags::ALL, 200_000, &mut rng);
        for (what, st) in [("albedo", fs), ("pdf", ps)] {
            let (m, s) = (st.mean()[0], st.se()[0]);
            assert!((m - 1.0).abs() < K * s, "{what} {wo}: {m} ± {s}");
        }
    }
}

/// (2) and (3): the non-specular albedo estimated with `sample_f` equals the one
/// estimated by integrating `f` over uniform directions, and the probability that
/// `sample_f` yields a non-specular sample equals ∫ pdf (pdf normalisation, ≤ 1 where
/// samples can fail, e.g. microfacet reflections below the horizon).
#[test]
fn sampling_agrees_with_f_and_pdf() {
    let mut rng = TestRng::new(3);
    for c in cases() {
        let allowed_sets: &[SampleFlags] = match c.bxdf {
            Bxdf::Dielectric(_) | Bxdf::DiffuseTransmission(_) => &[
                SampleFlags::ALL,
                SampleFlags::REFLECTION,
                SampleFlags::TRANSMISSION,
            ],
            _ => &[SampleFlags::ALL],
        };
        for &allowed in allowed_sets {
            for &mode in &[RAD, IMP] {
                for wo in wos() {
                    let n = n_samples(&c);
                    let what = format!("{} {wo} {mode:?} {allowed:?}", c.name);
                    let e = estimate_by_sampling(&c.bxdf, wo, mode, allowed, n, &mut rng);
                    let (fs, ps) = estimate_by_uniform(&c.bxdf, wo, mode, allowed, n, &mut rng);
                    if c.rel_bias > 0.0 {
                        let (a, b) = (e.albedo_non_specular.mean()[0], fs.mean()[0]);
                        eprintln!(
                            "{what}: sample_f {a:.4} vs f {b:.4} ({:+.1}%)",
                            100.0 * (a / b - 1.0)
                        );
                    }
                    let slack = 2e-3 + c.rel_bias * fs.mean().iter().cloned().fold(0.0, f64::max);
                    assert_agree(
                        &format!("{what} albedo"),
                        &e.albedo_non_specular,
                        &fs,
                        K,
                        slack,
                    );
                    if !c.layered {
                        let m = ps.mean()[0];
                        assert!(m <= 1.0 + K * ps.se()[0] + 1e-3, "{what}: ∫pdf = {m}");
                        assert_agree(&format!("{what} ∫pdf"), &e.non_specular_hits, &ps, K, 2e-3);
                    }
                }
            }
        }
    }
}

/// With the exit MIS weight in a consistent measure (the one deviation from pbrt that
/// explains `ROUGH_COAT_BIAS`), the rough-coat `f()` walk agrees with `sample_f()`
/// within the statistical bound: everything else in the walk is checked tightly.
#[test]
fn rough_coat_walk_is_consistent() {
    let mut rng = TestRng::new(8);
    for c in cases().iter().filter(|c| c.rel_bias > 0.0) {
        let (Bxdf::CoatedDiffuse(l) | Bxdf::CoatedConductor(l)) = &c.bxdf else {
            panic!("{} is not layered", c.name);
        };
        for &mode in &[RAD, IMP] {
            for wo in wos() {
                let n = n_samples(c);
                let e = estimate_by_sampling(&c.bxdf, wo, mode, SampleFlags::ALL, n, &mut rng);
                let mut fs = Stat::default();
                for _ in 0..n {
                    let wi = uniform_sphere(rng.vec2());
                    fs.add(l.f_consistent_mis(wo, wi, mode) * wi.z.abs() * 4.0 * PI);
                }
                let what = format!("{} {wo} {mode:?}", c.name);
                assert_agree(&what, &e.albedo_non_specular, &fs, K, 2e-3);
            }
        }
    }
}

/// (4) For non-specular samples with exact pdfs, the sample's `pdf` and `f` equal what
/// `pdf()` and `f()` return for the sampled direction (up to float round-off). Layered
/// samples instead must be flagged `pdf_is_proportional`.
#[test]
fn sample_values_match_evaluation() {
    let mut rng = TestRng::new(4);
    for c in cases() {
        for &mode in &[RAD, IMP] {
            for wo in wos() {
                let mut checked = 0;
                for _ in 0..3000 {
                    let (uc, u) = (rng.f32(), rng.vec2());
                    let Some(s) = c.bxdf.sample_f(wo, uc, u, mode, SampleFlags::ALL) else {
                        continue;
                    };
                    assert!(
                        s.f.is_finite() && s.pdf.is_finite() && s.pdf >= 0.0,
                        "{}",
                        c.name
                    );
                    assert!(
                        (s.wi.length() - 1.0).abs() < 1e-3,
                        "{}: |wi| = {}",
                        c.name,
                        s.wi.length()
                    );
                    assert_eq!(s.is_reflection(), s.wi.z * wo.z > 0.0, "{} {wo}", c.name);
                    if c.layered {
                        assert!(s.pdf_is_proportional, "{}", c.name);
                        continue;
                    }
                    assert!(!s.pdf_is_proportional);
                    if s.is_specular() {
                        continue;
                    }
                    let p = c.bxdf.pdf(wo, s.wi, mode, SampleFlags::ALL);
                    let f = c.bxdf.f(wo, s.wi, mode);
                    let tol = |x: f32| 2e-3 * x.abs() + 1e-5;
                    assert!(
                        (p - s.pdf).abs() <= tol(s.pdf),
                        "{} {wo}: pdf {} vs {p}",
                        c.name,
                        s.pdf
                    );
                    assert!(
                        (f - s.f).abs().max_element() <= tol(s.f.max_element()),
                        "{} {wo}: f {} vs {f}",
                        c.name,
                        s.f
                    );
                    checked += 1;
                }
                // (pbrt flags index-matched rough glass as glossy though it only ever
                // samples the straight-through delta direction.)
                let expect_some =
                    !c.bxdf.flags().is_non_specular() || c.layered || c.name == "dielectric eta=1";
                assert!(
                    expect_some || checked > 100,
                    "{} {wo}: only {checked} samples",
                    c.name
                );
            }
        }
    }
}

/// True when `(wo, wi)` puts the dielectric's (generalized) half vector within ~1° of
/// grazing for either direction: there the Fresnel term computed from the dense side
/// suffers catastrophic cancellation in f32 (`1 − sin²θt` near the critical angle), in
/// pbrt as here, so reciprocity only holds to a few percent.
fn ill_conditioned(b: &Bxdf, wo: Vec3, wi: Vec3) -> bool {
    let Bxdf::Dielectric(d) = b else {
        return false;
    };
    let (wo, wi) = (wo.as_dvec3(), wi.as_dvec3());
    let etap = if wo.z * wi.z > 0.0 {
        1.0
    } else if wo.z > 0.0 {
        f64::from(d.eta)
    } else {
        1.0 / f64::from(d.eta)
    };
    let wm = (wi * etap + wo).normalize();
    wo.dot(wm).abs().min(wi.dot(wm).abs()) < 0.02
}

/// (5) Reciprocity f(wo, wi) = f(wi, wo) for the reflection lobes, and the adjoint
/// relation f(wo, wi, Radiance) = f(wi, wo, Importance) for rough transmission
/// (where plain reciprocity fails by η²).
#[test]
fn reciprocity() {
    let mut rng = TestRng::new(5);
    let bxdfs = [
        Bxdf::diffuse(Vec3::new(0.3, 0.6, 0.9)),
        Bxdf::conductor(AU_ETA, AU_K, tr(0.3, 0.3)),
        Bxdf::conductor(CU_ETA, CU_K, tr(0.45, 0.12)),
        Bxdf::dielectric(1.5, tr(0.3, 0.3)),
        Bxdf::dielectric(1.33, tr(0.4, 0.15)),
        Bxdf::diffuse_transmission(Vec3::new(0.5, 0.3, 0.2), Vec3::new(0.3, 0.6, 0.1)),
    ];
    let mut n_transmit = 0;
    for b in &bxdfs {
        let mut nonzero_pairs = 0;
        for _ in 0..5000 {
            let wo = uniform_sphere(rng.vec2());
            let wi = uniform_sphere(rng.vec2());
            if ill_conditioned(b, wo, wi) {
                continue;
            }
            let a = b.f(wo, wi, RAD);
            let tol = 1e-3 * a.abs().max_element() + 1e-6;
            if wo.z * wi.z > 0.0 || matches!(b, Bxdf::DiffuseTransmission(_)) {
                let r = b.f(wi, wo, RAD);
                assert!((a - r).abs().max_element() <= tol, "{b:?}: {a} vs {r}");
            } else {
                let r = b.f(wi, wo, IMP);
                assert!(
                    (a - r).abs().max_element() <= tol,
                    "{b:?} T: {a} vs {r} wo {wo} wi {wi}"
                );
                if a != Vec3::ZERO {
                    n_transmit += 1;
                }
            }
            if a != Vec3::ZERO {
                nonzero_pairs += 1;
            }
        }
        assert!(nonzero_pairs > 1000, "{b:?}: {nonzero_pairs}");
    }
    eprintln!("reciprocity: {n_transmit} transmission pairs");
    // About half the pairs straddle the surface; after dropping ill-conditioned and
    // zero-valued ones ~800 remain: require enough that the check is not vacuous.
    assert!(n_transmit > 500);
}

/// Rough transmission in Radiance mode is the Importance value divided by η'², sample
/// by sample (same random numbers, same direction).
#[test]
fn rough_transmission_radiance_scaling() {
    let b = Bxdf::dielectric(1.5, tr(0.3, 0.3));
    let mut rng = TestRng::new(6);
    let mut seen = [0, 0];
    for wo in wos() {
        for _ in 0..2000 {
            let (uc, u) = (rng.f32(), rng.vec2());
            let (Some(r), Some(i)) = (
                b.sample_f(wo, uc, u, RAD, SampleFlags::ALL),
                b.sample_f(wo, uc, u, IMP, SampleFlags::ALL),
            ) else {
                continue;
            };
            assert_eq!(r.wi, i.wi);
            if r.is_transmission() {
                let expect_etap = if wo.z > 0.0 { 1.5 } else { 1.0 / 1.5 };
                assert!((r.eta - expect_etap).abs() < 1e-6);
                assert!((r.f.x * r.eta * r.eta - i.f.x).abs() <= 1e-4 * i.f.x.abs() + 1e-7);
                seen[usize::from(wo.z > 0.0)] += 1;
            } else {
                assert_eq!(r.f, i.f);
            }
        }
    }
    assert!(seen[0] > 100 && seen[1] > 100, "{seen:?}");
}

fn albedo(b: &Bxdf, wo: Vec3, n: u32, seed: u64) -> Stat {
    let mut rng = TestRng::new(seed);
    estimate_by_sampling(b, wo, RAD, SampleFlags::ALL, n, &mut rng).albedo
}

/// Coated diffuse without medium and with a tiny layer: its reflectance lies between
/// the Fresnel reflection of the bare coat and the uncoated diffuse reflectance (the
/// coat keeps part of the light in by total internal reflection, so less diffuse light
/// escapes). Checked away from grazing incidence, where the coat's own Fresnel
/// reflection (→1) legitimately exceeds the base albedo.
#[test]
fn coated_diffuse_between_fresnel_and_uncoated() {
    let r = 0.5f32;
    let params = layered_params(|p| p.thickness = 1e-5);
    let b = Bxdf::coated_diffuse(Vec3::splat(r), &params);
    for (i, cos) in [1.0f32, 0.8, 0.6].into_iter().enumerate() {
        let wo = Vec3::new((1.0 - cos * cos).sqrt(), 0.0, cos);
        let a = albedo(&b, wo, 100_000, 10 + i as u64);
        let (m, s) = (a.mean()[0], a.se()[0]);
        let fresnel = f64::from(fr_dielectric(cos, 1.5));
        eprintln!("coated diffuse R=0.5 cos {cos}: {m:.4} ± {s:.4} (Fresnel {fresnel:.4})");
        assert!(m > fresnel + K * s, "cos {cos}: {m} vs Fresnel {fresnel}");
        assert!(m < f64::from(r) - K * s, "cos {cos}: {m} vs uncoated {r}");
    }
}

/// Smooth coat over Lambertian with a negligible, non-absorbing layer has a closed
/// form (the "adding" geometric series, exact here because the coat reflects
/// specularly and the base re-randomises directions):
/// `A(θ) = F(θ) + (1 − F(θ)) R (1 − r_i) / (1 − R r_i)`, with `r_i` the cosine-weighted
/// internal Fresnel reflectance of the coat. Both `sample_f` and `f` (its non-specular
/// part plus the specular `F`) must reproduce it within 5σ (+0.2% for the residual
/// `exp(-1e-5/|cos|)` attenuation).
#[test]
fn coated_diffuse_matches_adding_formula() {
    // r_i = ∫ F(-μ) 2μ dμ by the midpoint rule (F is smooth apart from the TIR kink,
    // so 20000 cells give ~1e-6 accuracy).
    let m = 20_000;
    let r_i: f64 = (0..m)
        .map(|j| {
            let mu = (j as f64 + 0.5) / m as f64;
            f64::from(fr_dielectric(-mu as f32, 1.5)) * 2.0 * mu / m as f64
        })
        .sum();
    assert!((r_i - 0.596).abs() < 0.005, "r_i = {r_i}");
    let params = layered_params(|p| {
        p.thickness = 1e-5;
        p.max_depth = 200;
    });
    let mut rng = TestRng::new(12);
    for r in [0.3f32, 0.8] {
        let b = Bxdf::coated_diffuse(Vec3::splat(r), &params);
        for cos in [1.0f32, 0.6, 0.3] {
            let wo = Vec3::new(0.0, (1.0 - cos * cos).sqrt(), cos);
            let f = f64::from(fr_dielectric(cos, 1.5));
            let r64 = f64::from(r);
            let expect = f + (1.0 - f) * r64 * (1.0 - r_i) / (1.0 - r64 * r_i);
            let e = estimate_by_sampling(&b, wo, RAD, SampleFlags::ALL, 60_000, &mut rng);
            let (ms, ss) = (e.albedo.mean()[0], e.albedo.se()[0]);
            let (fs, _) = estimate_by_uniform(&b, wo, RAD, SampleFlags::ALL, 60_000, &mut rng);
            let (mf, sf) = (fs.mean()[0] + f, fs.se()[0]);
            eprintln!(
                "adding R={r} cos {cos}: expect {expect:.4}, sample_f {ms:.4} ± {ss:.4}, f {mf:.4} ± {sf:.4}"
            );
            assert!(
                (ms - expect).abs() < K * ss + 2e-3,
                "sample_f R {r} cos {cos}: {ms} vs {expect}"
            );
            assert!(
                (mf - expect).abs() < K * sf + 2e-3,
                "f R {r} cos {cos}: {mf} vs {expect}"
            );
        }
    }
}

/// White furnace: coated diffuse with a white base.
///
/// * Smooth coat, negligible layer (thickness 1e-5) and a deep walk (max depth 200):
///   nothing absorbs, so the albedo must be 1 (measured 0.9999).
/// * pbrt's defaults (thickness 0.01, max depth 10): the layer attenuates each crossing
///   by `exp(-0.01/|cos|)` and the walk is truncated. Each round trip inside escapes
///   with probability ~0.4 (internal diffuse Fresnel reflectance of η = 1.5 is ~0.6)
///   and depth 10 allows ~5 round trips, so truncation removes at most ~0.6^5 ≈ 8%;
///   absorption adds ~2% per crossing. Hence 0.8 < albedo < 1 (measured ≈ 0.86–0.89).
/// * Rough coat (alpha 0.5), negligible layer, deep walk: the only loss is the rough
///   interface's missing multiple scattering (large from inside the coat: the bare
///   rough interface keeps only ~0.65–0.75 of the energy there). Its albedo must lie
///   between the coat's own reflection and the coat's albedo from outside (every path
///   starts with one interaction with the coat from outside, and no later event adds
///   energy); measured ≈ 0.51–0.55.
#[test]
fn coated_diffuse_white_furnace() {
    let deep = |rough: f32| {
        layered_params(|p| {
            p.thickness = 1e-5;
            p.max_depth = 200;
            p.interface = tr(rough, rough);
        })
    };
    let lossless = Bxdf::coated_diffuse(Vec3::ONE, &deep(0.0));
    let dflt = Bxdf::coated_diffuse(Vec3::ONE, &LayeredParams::default());
    let rough = Bxdf::coated_diffuse(Vec3::ONE, &deep(0.5));
    let coat = Bxdf::dielectric(1.5, tr(0.5, 0.5));
    for (i, cos) in [1.0f32, 0.5, 0.2].into_iter().enumerate() {
        let wo = Vec3::new(0.0, (1.0 - cos * cos).sqrt(), cos);
        let a = albedo(&lossless, wo, 60_000, 20 + i as u64);
        let (m, s) = (a.mean()[0], a.se()[0]);
        let d = albedo(&dflt, wo, 60_000, 30 + i as u64);
        let (md, sd) = (d.mean()[0], d.se()[0]);
        let rr = albedo(&rough, wo, 40_000, 40 + i as u64);
        let (mr, sr) = (rr.mean()[0], rr.se()[0]);
        let mut rng = TestRng::new(50 + i as u64);
        let c_all = estimate_by_sampling(&coat, wo, IMP, SampleFlags::ALL, 100_000, &mut rng);
        let c_refl =
            estimate_by_sampling(&coat, wo, IMP, SampleFlags::REFLECTION, 100_000, &mut rng);
        let (ca, cas) = (c_all.albedo.mean()[0], c_all.albedo.se()[0]);
        let (cr, crs) = (c_refl.albedo.mean()[0], c_refl.albedo.se()[0]);
        eprintln!(
            "white furnace cos {cos}: lossless {m:.4} ± {s:.4}, pbrt defaults {md:.4} ± {sd:.4}, \
             rough coat {mr:.4} ± {sr:.4} (coat reflection {cr:.4}, coat albedo {ca:.4})"
        );
        assert!(
            (m - 1.0).abs() < K * s + 0.01,
            "lossless cos {cos}: {m} ± {s}"
        );
        assert!(
            md < 1.0 + K * sd && md > 0.8,
            "defaults cos {cos}: {md} ± {sd}"
        );
        let k = K * (sr * sr + cas * cas).sqrt();
        assert!(mr < ca + k, "rough cos {cos}: {mr} vs coat albedo {ca}");
        let k = K * (sr * sr + crs * crs).sqrt();
        assert!(mr > cr + k, "rough cos {cos}: {mr} vs coat reflection {cr}");
    }
}

/// With a smooth coat, pbrt's layered pdf for a same-side `wi` is deterministic:
/// `0.1/(4π) + 0.9 cos θt(wi)/π` with θt the refracted angle of `wi`; the other side
/// only gets the uniform term. This pins the pdf estimator to pbrt's formula.
#[test]
fn smooth_coated_diffuse_pdf_formula() {
    let b = Bxdf::coated_diffuse(Vec3::splat(0.5), &LayeredParams::default());
    let mut rng = TestRng::new(7);
    for _ in 0..500 {
        let wo = uniform_sphere(rng.vec2());
        let wi = uniform_sphere(rng.vec2());
        let p = b.pdf(wo, wi, RAD, SampleFlags::ALL);
        let expect = if wo.z * wi.z > 0.0 {
            let sin2_t = (1.0 - wi.z * wi.z) / 2.25;
            0.1 / (4.0 * PI) + 0.9 * (1.0 - sin2_t).sqrt() / PI
        } else {
            0.1 / (4.0 * PI)
        };
        assert!(
            (p - expect).abs() < 1e-4 * expect,
            "{wo} {wi}: {p} vs {expect}"
        );
    }
}

/// Layered evaluation is a deterministic function of its arguments, different
/// arguments give different random walks, and it is two-sided.
#[test]
fn layered_is_deterministic_and_two_sided() {
    let b = Bxdf::coated_diffuse(
        Vec3::splat(0.5),
        &layered_params(|p| {
            p.interface = tr(0.3, 0.3);
            p.albedo = Vec3::splat(0.5);
        }),
    );
    let wo = Vec3::new(0.3, 0.2, 0.93).normalize();
    let wi = Vec3::new(-0.5, 0.1, 0.86).normalize();
    let a = b.f(wo, wi, RAD);
    assert_eq!(a, b.f(wo, wi, RAD));
    assert_eq!(
        b.pdf(wo, wi, RAD, SampleFlags::ALL),
        b.pdf(wo, wi, RAD, SampleFlags::ALL)
    );
    assert_eq!(a, b.f(-wo, -wi, RAD), "two-sided");
    let s1 = b.sample_f(wo, 0.7, Vec2::new(0.2, 0.9), RAD, SampleFlags::ALL);
    assert_eq!(
        s1,
        b.sample_f(wo, 0.7, Vec2::new(0.2, 0.9), RAD, SampleFlags::ALL)
    );
    // Nearby arguments: distinct streams, so (almost surely) distinct estimates.
    let wi2 = Vec3::new(-0.5, 0.1000001, 0.86).normalize();
    let distinct = (0..8)
        .filter(|k| {
            let w = (wi2 + Vec3::new(0.0, *k as f32 * 1e-4, 0.0)).normalize();
            b.f(wo, w, RAD) != a
        })
        .count();
    assert!(distinct >= 7);
    // Transmission is impossible through an opaque base.
    assert_eq!(b.f(wo, -wi, RAD), Vec3::ZERO);
    assert!(!b.flags().has_transmission());
    assert!(b.flags().is_diffuse() && b.flags().has_reflection());
}

#[test]
fn layered_flags_follow_pbrt() {
    let smooth = Bxdf::coated_diffuse(Vec3::splat(0.5), &LayeredParams::default());
    assert_eq!(
        smooth.flags(),
        BxdfFlags::REFLECTION | BxdfFlags::SPECULAR | BxdfFlags::DIFFUSE
    );
    let cc = Bxdf::coated_conductor(CU_ETA, CU_K, tr(0.3, 0.3), &LayeredParams::default());
    assert_eq!(
        cc.flags(),
        BxdfFlags::REFLECTION | BxdfFlags::SPECULAR | BxdfFlags::GLOSSY
    );
    let cc = Bxdf::coated_conductor(CU_ETA, CU_K, tr(0.0, 0.0), &LayeredParams::default());
    assert_eq!(cc.flags(), BxdfFlags::REFLECTION | BxdfFlags::SPECULAR);
    // The conductor index is taken relative to the coat.
    if let Bxdf::CoatedConductor(l) = cc {
        match l.bottom() {
            LayerBottom::Conductor(c) => assert!((c.eta - CU_ETA / 1.5).length() < 1e-6),
            LayerBottom::Diffuse(_) => panic!("wrong base"),
        }
    }
}

/// The world-space wrapper: frame conversion, pbrt's guards.
#[test]
fn bsdf_wrapper() {
    let ns = Vec3::new(0.2, -0.3, 0.93).normalize();
    let dpdu = Vec3::new(1.0, 0.5, 0.0);
    let bx = Bxdf::conductor(CU_ETA, CU_K, tr(0.4, 0.1));
    let bsdf = Bsdf::new(ns, dpdu, bx);
    let fr = *bsdf.frame();
    let wo_l = Vec3::new(0.3, 0.4, 0.866).normalize();
    let wi_l = Vec3::new(-0.5, 0.1, 0.86).normalize();
    let (wo, wi) = (fr.from_local(wo_l), fr.from_local(wi_l));
    let a = bsdf.f(wo, wi, RAD);
    assert!((a - bx.f(wo_l, wi_l, RAD)).abs().max_element() < 1e-4 * a.max_element());
    let p = bsdf.pdf(wo, wi, RAD, SampleFlags::ALL);
    assert!((p - bx.pdf(wo_l, wi_l, RAD, SampleFlags::ALL)).abs() < 1e-3 * p);
    let s = bsdf
        .sample_f(wo, 0.5, Vec2::new(0.3, 0.6), RAD, SampleFlags::ALL)
        .unwrap();
    assert!(s.wi.dot(ns) > 0.0);
    let sl = bx
        .sample_f(wo_l, 0.5, Vec2::new(0.3, 0.6), RAD, SampleFlags::ALL)
        .unwrap();
    assert!((fr.to_local(s.wi) - sl.wi).length() < 1e-4);
    // Grazing wo (exactly in the shading plane) gives nothing.
    let b2 = Bsdf::new(Vec3::Z, Vec3::X, Bxdf::diffuse(Vec3::ONE));
    assert_eq!(b2.f(Vec3::X, Vec3::Z, RAD), Vec3::ZERO);
    assert!(
        b2.sample_f(Vec3::Y, 0.5, Vec2::splat(0.5), RAD, SampleFlags::ALL)
            .is_none()
    );
    assert_eq!(b2.pdf(Vec3::X, Vec3::Z, RAD, SampleFlags::ALL), 0.0);
    // Lobes excluded by `allowed` are rejected before sampling.
    assert!(
        b2.sample_f(
            Vec3::Z,
            0.5,
            Vec2::splat(0.5),
            RAD,
            SampleFlags::TRANSMISSION
        )
        .is_none()
    );
    // Black diffuse has no lobes.
    let black = Bsdf::new(Vec3::Z, Vec3::X, Bxdf::diffuse(Vec3::ZERO));
    assert!(
        black
            .sample_f(Vec3::Z, 0.5, Vec2::splat(0.5), RAD, SampleFlags::ALL)
            .is_none()
    );
    // Regularize roughens a mirror.
    let mut m = Bsdf::new(
        Vec3::Z,
        Vec3::X,
        Bxdf::conductor(AU_ETA, AU_K, tr(0.0, 0.0)),
    );
    assert!(m.flags().is_specular());
    m.regularize();
    assert_eq!(m.flags(), BxdfFlags::GLOSSY_REFLECTION);
}
