//! pbrt-v4's `LayeredBxDF` (coated diffuse / coated conductor): a dielectric interface
//! over a diffuse or conductor base, with an optional homogeneous Henyey–Greenstein
//! medium between them, evaluated by stochastic random walks through the layers.
//!
//! `f()`, `sample_f()` and `pdf()` are Monte Carlo estimates. As in pbrt their random
//! numbers come from a PCG32 seeded by hashing the call's arguments (`f`: `wo` and `wi`;
//! `sample_f`: `wo` and `(uc, u)`; `pdf`: `wi` and `wo`), so every call is a
//! deterministic function of its arguments.

use super::conductor::ConductorBxdf;
use super::dielectric::DielectricBxdf;
use super::diffuse::DiffuseBxdf;
use super::frame::{Frame, abs_cos_theta, same_hemisphere};
use super::microfacet::TrowbridgeReitz;
use super::rng::Pcg32;
use super::{BsdfSample, BxdfFlags, SampleFlags, TransportMode, nonzero};
use crate::math::hash::hash_floats;
use crate::math::warp::{exponential as sample_exponential, power_heuristic, spherical_direction};
use glam::{Vec2, Vec3};
use std::f32::consts::PI;

/// Parameters of pbrt's coated materials that are not the base's own; `Default` gives
/// pbrt-v4's defaults (`eta`/`interface.eta` 1.5, smooth interface, thickness 0.01,
/// albedo 0, g 0, maxdepth 10, nsamples 1, two-sided).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LayeredParams {
    /// Index of refraction of the coat (`eta` / `interface.eta`); 0 is treated as 1.
    pub interface_eta: f32,
    /// Coat roughness, already converted to alpha (the material applies
    /// `remaproughness`); default smooth.
    pub interface: TrowbridgeReitz,
    /// Coat thickness (in units of the medium's mean free path, σt = 1).
    pub thickness: f32,
    /// Single-scattering albedo of the medium in the coat; 0 means no medium (but the
    /// layer still attenuates by `exp(-thickness/|cos|)` per crossing, as pbrt).
    pub albedo: Vec3,
    /// Henyey–Greenstein asymmetry of the medium.
    pub g: f32,
    /// Maximum number of scattering events of a random walk.
    pub max_depth: u32,
    /// Number of random walks averaged per `f()` / `pdf()` call.
    pub n_samples: u32,
    /// Whether the back face behaves like the front (pbrt's coated BxDFs are two-sided).
    pub two_sided: bool,
}

impl Default for LayeredParams {
    fn default() -> Self {
        LayeredParams {
            interface_eta: 1.5,
            interface: TrowbridgeReitz::new(0.0, 0.0),
            thickness: 0.01,
            albedo: Vec3::ZERO,
            g: 0.0,
            max_depth: 10,
            n_samples: 1,
            two_sided: true,
        }
    }
}

/// The base layer under the coat.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LayerBottom {
    /// Lambertian base (coated diffuse).
    Diffuse(DiffuseBxdf),
    /// Metal base (coated conductor), with index relative to the coat.
    Conductor(ConductorBxdf),
}

impl LayerBottom {
    fn flags(&self) -> BxdfFlags {
        match self {
            LayerBottom::Diffuse(b) => b.flags(),
            LayerBottom::Conductor(b) => b.flags(),
        }
    }
}

/// Dielectric coat over a base, evaluated stochastically (pbrt-v4's `LayeredBxDF`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LayeredBxdf {
    top: DielectricBxdf,
    bottom: LayerBottom,
    thickness: f32,
    g: f32,
    albedo: Vec3,
    max_depth: u32,
    n_samples: u32,
    two_sided: bool,
}

/// Henyey–Greenstein phase function value for `cos θ = wo · wi` (both pointing away).
fn henyey_greenstein(cos_theta: f32, g: f32) -> f32 {
    let denom = 1.0 + g * g + 2.0 * g * cos_theta;
    (1.0 / (4.0 * PI)) * (1.0 - g * g) / (denom * denom.max(0.0).sqrt())
}

/// Samples `wi` with density `henyey_greenstein(wo · wi, g)`; returns `(wi, pdf)`.
/// `g` is limited to ±0.99 for numerical stability, as pbrt does.
fn sample_henyey_greenstein(wo: Vec3, g: f32, u: Vec2) -> (Vec3, f32) {
    let g = g.clamp(-0.99, 0.99);
    // Inverse CDF of the scattering-angle cosine measured from the propagation
    // direction -wo; cos θ about wo is its negation.
    let cos_theta = if g.abs() < 1e-3 {
        1.0 - 2.0 * u.x
    } else {
        let s = (1.0 - g * g) / (1.0 + g - 2.0 * g * u.x);
        -(1.0 + g * g - s * s) / (2.0 * g)
    };
    let sin_theta = (1.0 - cos_theta * cos_theta).max(0.0).sqrt();
    let phi = 2.0 * PI * u.y;
    let wi = Frame::from_z(wo).from_local(spherical_direction(sin_theta, cos_theta, phi));
    (wi, henyey_greenstein(cos_theta, g))
}

/// Transmittance through a slab of height `dz` along `w` (σt = 1).
fn tr(dz: f32, w: Vec3) -> f32 {
    if dz.abs() <= f32::MIN_POSITIVE {
        return 1.0;
    }
    (-(dz / w.z).abs()).exp()
}

/// Either interface of the layer stack (pbrt's `TopOrBottomBxDF`).
#[derive(Clone, Copy)]
enum Iface<'a> {
    Top(&'a DielectricBxdf),
    Bottom(&'a LayerBottom),
}

impl Iface<'_> {
    fn flags(&self) -> BxdfFlags {
        match self {
            Iface::Top(t) => t.flags(),
            Iface::Bottom(b) => b.flags(),
        }
    }
    fn f(&self, wo: Vec3, wi: Vec3, mode: TransportMode) -> Vec3 {
        match self {
            Iface::Top(t) => t.f(wo, wi, mode),
            Iface::Bottom(LayerBottom::Diffuse(b)) => b.f(wo, wi, mode),
            Iface::Bottom(LayerBottom::Conductor(b)) => b.f(wo, wi, mode),
        }
    }
    fn pdf(&self, wo: Vec3, wi: Vec3, mode: TransportMode, allowed: SampleFlags) -> f32 {
        match self {
            Iface::Top(t) => t.pdf(wo, wi, mode, allowed),
            Iface::Bottom(LayerBottom::Diffuse(b)) => b.pdf(wo, wi, mode, allowed),
            Iface::Bottom(LayerBottom::Conductor(b)) => b.pdf(wo, wi, mode, allowed),
        }
    }
    /// Sample, keeping only pbrt's "usable" ones (nonzero f and pdf, non-grazing wi).
    fn sample(
        &self,
        wo: Vec3,
        uc: f32,
        u: Vec2,
        mode: TransportMode,
        allowed: SampleFlags,
    ) -> Option<BsdfSample> {
        let s = match self {
            Iface::Top(t) => t.sample_f(wo, uc, u, mode, allowed),
            Iface::Bottom(LayerBottom::Diffuse(b)) => b.sample_f(wo, uc, u, mode, allowed),
            Iface::Bottom(LayerBottom::Conductor(b)) => b.sample_f(wo, uc, u, mode, allowed),
        }?;
        s.is_valid().then_some(s)
    }
}

/// Density used to MIS-weight a walk direction `w` (inside the layer) that leaves
/// through the exit interface towards `wi`, against the presampled `wis`.
#[derive(Clone, Copy)]
enum ExitMis {
    /// pbrt-v4: `exit.PDF(-w, wi)`, a density over the outside direction `wi`, while
    /// the competing strategy's density is over `w`; the two weights then need not sum
    /// to one, biasing `f()` for rough coats by a few percent. Kept to match pbrt.
    Pbrt,
    /// Density of sampling `-w` from `wi` (what `wis` used): weights sum to one.
    #[cfg(test)]
    Consistent,
}

impl ExitMis {
    fn exit_pdf(self, exit: Iface<'_>, w: Vec3, wi: Vec3, mode: TransportMode) -> f32 {
        match self {
            ExitMis::Pbrt => exit.pdf(-w, wi, mode, SampleFlags::TRANSMISSION),
            #[cfg(test)]
            ExitMis::Consistent => exit.pdf(wi, -w, mode.flip(), SampleFlags::TRANSMISSION),
        }
    }
}

/// The layered walks' random numbers: uniform in [0, 1).
struct Rand(Pcg32);

impl Rand {
    fn new(a: &[f32], b: &[f32]) -> Rand {
        Rand(Pcg32::new(hash_floats(a), hash_floats(b)))
    }
    fn u(&mut self) -> f32 {
        self.0.uniform()
    }
    fn u2(&mut self) -> Vec2 {
        let x = self.u();
        Vec2::new(x, self.u())
    }
}

impl LayeredBxdf {
    fn with_bottom(bottom: LayerBottom, p: &LayeredParams) -> LayeredBxdf {
        let sane = |x: f32, lo: f32, hi: f32, def: f32| {
            if x.is_nan() { def } else { x.clamp(lo, hi) }
        };
        LayeredBxdf {
            top: DielectricBxdf::new(p.interface_eta, p.interface),
            bottom,
            thickness: sane(p.thickness, f32::MIN_POSITIVE, f32::MAX, 0.01),
            g: sane(p.g, -1.0, 1.0, 0.0),
            albedo: Vec3::select(p.albedo.is_nan_mask(), Vec3::ZERO, p.albedo)
                .clamp(Vec3::ZERO, Vec3::ONE),
            max_depth: p.max_depth,
            n_samples: p.n_samples.max(1),
            two_sided: p.two_sided,
        }
    }

    /// Coated diffuse with base reflectance `reflectance` (clamped to [0, 1]).
    pub fn coated_diffuse(reflectance: Vec3, params: &LayeredParams) -> LayeredBxdf {
        let r = Vec3::select(reflectance.is_nan_mask(), Vec3::ZERO, reflectance)
            .clamp(Vec3::ZERO, Vec3::ONE);
        Self::with_bottom(LayerBottom::Diffuse(DiffuseBxdf::new(r)), params)
    }

    /// Coated conductor; `eta`/`k` are relative to the outside and get divided by the
    /// coat's index, as pbrt's `CoatedConductorMaterial` does.
    pub fn coated_conductor(
        eta: Vec3,
        k: Vec3,
        distrib: TrowbridgeReitz,
        params: &LayeredParams,
    ) -> LayeredBxdf {
        let ieta = if params.interface_eta == 0.0 || !params.interface_eta.is_finite() {
            1.0
        } else {
            params.interface_eta
        };
        let base = ConductorBxdf::new(distrib, eta / ieta, k / ieta);
        Self::with_bottom(LayerBottom::Conductor(base), params)
    }

    /// The coat interface.
    pub fn top(&self) -> &DielectricBxdf {
        &self.top
    }

    /// The base layer.
    pub fn bottom(&self) -> &LayerBottom {
        &self.bottom
    }

    /// Reflection; specular if the coat is, plus diffuse/glossy from the base or medium.
    pub fn flags(&self) -> BxdfFlags {
        let top = self.top.flags();
        let bottom = self.bottom.flags();
        let mut fl = BxdfFlags::REFLECTION;
        if top.is_specular() {
            fl |= BxdfFlags::SPECULAR;
        }
        if top.is_diffuse() || bottom.is_diffuse() || nonzero(self.albedo) {
            fl |= BxdfFlags::DIFFUSE;
        } else if top.is_glossy() || bottom.is_glossy() {
            fl |= BxdfFlags::GLOSSY;
        }
        if top.has_transmission() && bottom.has_transmission() {
            fl |= BxdfFlags::TRANSMISSION;
        }
        fl
    }

    /// Roughens both interfaces.
    pub fn regularize(&mut self) {
        self.top.regularize();
        if let LayerBottom::Conductor(c) = &mut self.bottom {
            c.regularize();
        }
    }

    /// Stochastic estimate of the layered BSDF value (pbrt's random walk with next-event
    /// estimation through the exit interface and MIS).
    pub fn f(&self, wo: Vec3, wi: Vec3, mode: TransportMode) -> Vec3 {
        self.f_walk(wo, wi, mode, ExitMis::Pbrt)
    }

    /// [`Self::f`] with the exit-interface MIS weights computed in a consistent
    /// measure; lets the tests check the rest of the walk tightly against `sample_f`.
    #[cfg(test)]
    pub(super) fn f_consistent_mis(&self, wo: Vec3, wi: Vec3, mode: TransportMode) -> Vec3 {
        self.f_walk(wo, wi, mode, ExitMis::Consistent)
    }

    fn f_walk(&self, mut wo: Vec3, mut wi: Vec3, mode: TransportMode, mis: ExitMis) -> Vec3 {
        if self.two_sided && wo.z < 0.0 {
            wo = -wo;
            wi = -wi;
        }
        let top = Iface::Top(&self.top);
        let bottom = Iface::Bottom(&self.bottom);
        let entered_top = self.two_sided || wo.z > 0.0;
        let enter = if entered_top { top } else { bottom };
        let same = same_hemisphere(wo, wi);
        let exit_is_bottom = same ^ entered_top;
        let (exit, non_exit) = if exit_is_bottom {
            (bottom, top)
        } else {
            (top, bottom)
        };
        let exit_z = if exit_is_bottom { 0.0 } else { self.thickness };
        let exit_specular = exit.flags().is_specular();
        let non_exit_specular = non_exit.flags().is_specular();
        let n = self.n_samples as f32;

        let mut f = if same {
            n * enter.f(wo, wi, mode)
        } else {
            Vec3::ZERO
        };
        let mut rng = Rand::new(&wo.to_array(), &wi.to_array());
        let trans = SampleFlags::TRANSMISSION;

        for _ in 0..self.n_samples {
            let Some(wos) = enter.sample(wo, rng.u(), rng.u2(), mode, trans) else {
                continue;
            };
            let Some(wis) = exit.sample(wi, rng.u(), rng.u2(), mode.flip(), trans) else {
                continue;
            };
            let mut beta = wos.f * abs_cos_theta(wos.wi) / wos.pdf;
            let mut z = if entered_top { self.thickness } else { 0.0 };
            let mut w = wos.wi;

            for depth in 0..self.max_depth {
                // Russian roulette once the walk is long and its weight small.
                if depth > 3 && beta.max_element() < 0.25 {
                    let q = (1.0 - beta.max_element()).max(0.0);
                    if rng.u() < q {
                        break;
                    }
                    beta /= 1.0 - q;
                }

                if !nonzero(self.albedo) {
                    z = if z == self.thickness {
                        0.0
                    } else {
                        self.thickness
                    };
                    beta *= tr(self.thickness, w);
                } else {
                    let dz = sample_exponential(rng.u(), 1.0 / w.z.abs());
                    let zp = if w.z > 0.0 { z + dz } else { z - dz };
                    if zp == z {
                        continue;
                    }
                    if 0.0 < zp && zp < self.thickness {
                        // Scattering in the medium: NEE through the exit along wis...
                        let wt = if exit_specular {
                            1.0
                        } else {
                            let ph = henyey_greenstein((-w).dot(-wis.wi), self.g);
                            power_heuristic(wis.pdf, ph)
                        };
                        f += beta
                            * self.albedo
                            * henyey_greenstein((-w).dot(-wis.wi), self.g)
                            * wt
                            * tr(zp - exit_z, wis.wi)
                            * wis.f
                            / wis.pdf;
                        // ...then continue the walk by sampling the phase function.
                        let (pw, ppdf) = sample_henyey_greenstein(-w, self.g, rng.u2());
                        if ppdf == 0.0 || pw.z == 0.0 {
                            continue;
                        }
                        // HG sampling is exact: p / pdf = 1.
                        beta *= self.albedo;
                        w = pw;
                        z = zp;
                        if ((z < exit_z && w.z > 0.0) || (z > exit_z && w.z < 0.0))
                            && !exit_specular
                        {
                            let f_exit = exit.f(-w, wi, mode);
                            if nonzero(f_exit) {
                                let exit_pdf = mis.exit_pdf(exit, w, wi, mode);
                                let wt = power_heuristic(ppdf, exit_pdf);
                                f += beta * tr(zp - exit_z, pw) * f_exit * wt;
                            }
                        }
                        continue;
                    }
                    z = zp.clamp(0.0, self.thickness);
                }

                if z == exit_z {
                    // Reflection back into the layer at the exit interface.
                    let refl = SampleFlags::REFLECTION;
                    let Some(bs) = exit.sample(-w, rng.u(), rng.u2(), mode, refl) else {
                        break;
                    };
                    beta *= bs.f * abs_cos_theta(bs.wi) / bs.pdf;
                    w = bs.wi;
                } else {
                    if !non_exit_specular {
                        // NEE: scatter at the non-exit interface towards wis.
                        let wt = if exit_specular {
                            1.0
                        } else {
                            let p = non_exit.pdf(-w, -wis.wi, mode, SampleFlags::ALL);
                            power_heuristic(wis.pdf, p)
                        };
                        f += beta
                            * non_exit.f(-w, -wis.wi, mode)
                            * abs_cos_theta(wis.wi)
                            * wt
                            * tr(self.thickness, wis.wi)
                            * wis.f
                            / wis.pdf;
                    }
                    let refl = SampleFlags::REFLECTION;
                    let Some(bs) = non_exit.sample(-w, rng.u(), rng.u2(), mode, refl) else {
                        break;
                    };
                    beta *= bs.f * abs_cos_theta(bs.wi) / bs.pdf;
                    w = bs.wi;

                    if !exit_specular {
                        // NEE: leave through the exit along the BSDF-sampled direction.
                        let f_exit = exit.f(-w, wi, mode);
                        if nonzero(f_exit) {
                            let wt = if non_exit_specular {
                                1.0
                            } else {
                                let exit_pdf = mis.exit_pdf(exit, w, wi, mode);
                                power_heuristic(bs.pdf, exit_pdf)
                            };
                            f += beta * tr(self.thickness, bs.wi) * f_exit * wt;
                        }
                    }
                }
            }
        }
        f / n
    }

    /// Samples a direction by a random walk through the layers. The returned pdf is
    /// that of the sampled path, only proportional to the true density
    /// (`pdf_is_proportional`), but `f |cos| / pdf` is an unbiased weight.
    ///
    /// pbrt only supports `allowed == ALL` here; for other selections we sample as for
    /// `ALL` and reject samples of a disallowed kind.
    pub fn sample_f(
        &self,
        wo: Vec3,
        uc: f32,
        u: Vec2,
        mode: TransportMode,
        allowed: SampleFlags,
    ) -> Option<BsdfSample> {
        let s = self.sample_walk(wo, uc, u, mode)?;
        let ok = if s.is_reflection() {
            allowed.reflection()
        } else {
            allowed.transmission()
        };
        ok.then_some(s)
    }

    fn sample_walk(
        &self,
        mut wo: Vec3,
        uc: f32,
        u: Vec2,
        mode: TransportMode,
    ) -> Option<BsdfSample> {
        let mut flip_wi = false;
        if self.two_sided && wo.z < 0.0 {
            wo = -wo;
            flip_wi = true;
        }
        let top = Iface::Top(&self.top);
        let bottom = Iface::Bottom(&self.bottom);
        let entered_top = self.two_sided || wo.z > 0.0;
        let enter = if entered_top { top } else { bottom };
        let mut bs = enter.sample(wo, uc, u, mode, SampleFlags::ALL)?;
        if bs.is_reflection() {
            if flip_wi {
                bs.wi = -bs.wi;
            }
            bs.pdf_is_proportional = true;
            return Some(bs);
        }
        let mut w = bs.wi;
        let mut specular_path = bs.is_specular();
        let mut rng = Rand::new(&wo.to_array(), &[uc, u.x, u.y]);

        let mut f = bs.f * abs_cos_theta(bs.wi);
        let mut pdf = bs.pdf;
        let mut z = if entered_top { self.thickness } else { 0.0 };

        for depth in 0..self.max_depth {
            let rr_beta = f.max_element() / pdf;
            if depth > 3 && rr_beta < 0.25 {
                let q = (1.0 - rr_beta).max(0.0);
                if rng.u() < q {
                    return None;
                }
                pdf *= 1.0 - q;
            }
            if w.z == 0.0 {
                return None;
            }

            if nonzero(self.albedo) {
                let dz = sample_exponential(rng.u(), 1.0 / abs_cos_theta(w));
                let zp = if w.z > 0.0 { z + dz } else { z - dz };
                if zp == z {
                    return None;
                }
                if 0.0 < zp && zp < self.thickness {
                    let (pw, ppdf) = sample_henyey_greenstein(-w, self.g, rng.u2());
                    if ppdf == 0.0 || pw.z == 0.0 {
                        return None;
                    }
                    f *= self.albedo * ppdf;
                    pdf *= ppdf;
                    specular_path = false;
                    w = pw;
                    z = zp;
                    continue;
                }
                z = zp.clamp(0.0, self.thickness);
            } else {
                z = if z == self.thickness {
                    0.0
                } else {
                    self.thickness
                };
                f *= tr(self.thickness, w);
            }

            let iface = if z == 0.0 { bottom } else { top };
            let bs = iface.sample(-w, rng.u(), rng.u2(), mode, SampleFlags::ALL)?;
            f *= bs.f;
            pdf *= bs.pdf;
            specular_path &= bs.is_specular();
            w = bs.wi;

            if bs.is_transmission() {
                let mut flags = if same_hemisphere(wo, w) {
                    BxdfFlags::REFLECTION
                } else {
                    BxdfFlags::TRANSMISSION
                };
                flags |= if specular_path {
                    BxdfFlags::SPECULAR
                } else {
                    BxdfFlags::GLOSSY
                };
                if flip_wi {
                    w = -w;
                }
                return Some(BsdfSample {
                    f,
                    wi: w,
                    pdf,
                    flags,
                    eta: 1.0,
                    pdf_is_proportional: true,
                });
            }
            f *= abs_cos_theta(bs.wi);
        }
        None
    }

    /// Stochastic approximation of the sampling density, mixed 90/10 with the uniform
    /// sphere density as pbrt does (keeps MIS weights robust where the estimate is
    /// poor). `allowed` can only zero out a whole hemisphere (pbrt requires `ALL`).
    pub fn pdf(
        &self,
        mut wo: Vec3,
        mut wi: Vec3,
        mode: TransportMode,
        allowed: SampleFlags,
    ) -> f32 {
        if self.two_sided && wo.z < 0.0 {
            wo = -wo;
            wi = -wi;
        }
        let same = same_hemisphere(wo, wi);
        if (same && !allowed.reflection()) || (!same && !allowed.transmission()) {
            return 0.0;
        }
        let top = Iface::Top(&self.top);
        let bottom = Iface::Bottom(&self.bottom);
        let mut rng = Rand::new(&wi.to_array(), &wo.to_array());
        let entered_top = self.two_sided || wo.z > 0.0;
        let all = SampleFlags::ALL;
        let trans = SampleFlags::TRANSMISSION;
        let n = self.n_samples as f32;

        let mut pdf_sum = 0.0;
        if same {
            let enter = if entered_top { top } else { bottom };
            pdf_sum += n * enter.pdf(wo, wi, mode, SampleFlags::REFLECTION);
        }
        let usable = |s: &Option<BsdfSample>| s.filter(|s| nonzero(s.f) && s.pdf > 0.0);
        for _ in 0..self.n_samples {
            if same {
                // TRT: transmit in, reflect at the far interface, transmit out.
                let (r_if, t_if) = if entered_top {
                    (bottom, top)
                } else {
                    (top, bottom)
                };
                let wos = usable(&raw_sample(t_if, wo, rng.u(), rng.u2(), mode, trans));
                let wis = usable(&raw_sample(t_if, wi, rng.u(), rng.u2(), mode.flip(), trans));
                let (Some(wos), Some(wis)) = (wos, wis) else {
                    continue;
                };
                if !t_if.flags().is_non_specular() {
                    pdf_sum += r_if.pdf(-wos.wi, -wis.wi, mode, all);
                } else {
                    let rs = usable(&raw_sample(r_if, -wos.wi, rng.u(), rng.u2(), mode, all));
                    let Some(rs) = rs else {
                        continue;
                    };
                    if !r_if.flags().is_non_specular() {
                        pdf_sum += t_if.pdf(-rs.wi, wi, mode, all);
                    } else {
                        // MIS of the two ways to connect the TRT path.
                        let r_pdf = r_if.pdf(-wos.wi, -wis.wi, mode, all);
                        pdf_sum += power_heuristic(wis.pdf, r_pdf) * r_pdf;
                        let t_pdf = t_if.pdf(-rs.wi, wi, mode, all);
                        pdf_sum += power_heuristic(rs.pdf, t_pdf) * t_pdf;
                    }
                }
            } else {
                // TT: through both interfaces.
                let (to_if, ti_if) = if entered_top {
                    (top, bottom)
                } else {
                    (bottom, top)
                };
                let Some(wos) = to_if.sample(wo, rng.u(), rng.u2(), mode, all) else {
                    continue;
                };
                if wos.is_reflection() {
                    continue;
                }
                let Some(wis) = ti_if.sample(wi, rng.u(), rng.u2(), mode.flip(), all) else {
                    continue;
                };
                if wis.is_reflection() {
                    continue;
                }
                pdf_sum += if to_if.flags().is_specular() {
                    ti_if.pdf(-wos.wi, wi, mode, all)
                } else if ti_if.flags().is_specular() {
                    to_if.pdf(wo, -wis.wi, mode, all)
                } else {
                    (to_if.pdf(wo, -wis.wi, mode, all) + ti_if.pdf(-wos.wi, wi, mode, all)) / 2.0
                };
            }
        }
        let uniform = 1.0 / (4.0 * PI);
        0.1 * uniform + 0.9 * (pdf_sum / n)
    }
}

/// Interface sample without the `wi.z != 0` filter (pbrt's pdf() code omits it).
fn raw_sample(
    i: Iface<'_>,
    wo: Vec3,
    uc: f32,
    u: Vec2,
    mode: TransportMode,
    allowed: SampleFlags,
) -> Option<BsdfSample> {
    match i {
        Iface::Top(t) => t.sample_f(wo, uc, u, mode, allowed),
        Iface::Bottom(LayerBottom::Diffuse(b)) => b.sample_f(wo, uc, u, mode, allowed),
        Iface::Bottom(LayerBottom::Conductor(b)) => b.sample_f(wo, uc, u, mode, allowed),
    }
}

#[cfg(test)]
mod tests {
    use super::super::testutil::{Stat, TestRng, uniform_sphere};
    use super::*;

    /// HG sampling: density equals the phase function (checked through ∫ p = 1 and the
    /// sample pdf), and the mean cosine of the scattering angle equals g (the defining
    /// property of the asymmetry parameter). Bounds: 5 standard errors.
    #[test]
    fn henyey_greenstein_sampling() {
        let mut rng = TestRng::new(9);
        let wo = Vec3::new(0.3, -0.5, 0.81).normalize();
        for g in [-0.5f32, 0.0, 0.3, 0.8] {
            let (mut cosines, mut integral) = (Stat::default(), Stat::default());
            for _ in 0..100_000 {
                let (wi, pdf) = sample_henyey_greenstein(wo, g, rng.vec2());
                assert!((wi.length() - 1.0).abs() < 1e-4);
                assert!((pdf - henyey_greenstein(wo.dot(wi), g)).abs() <= 1e-3 * pdf + 1e-6);
                cosines.add(Vec3::splat((-wo).dot(wi)));
                let w = uniform_sphere(rng.vec2());
                integral.add(Vec3::splat(henyey_greenstein(wo.dot(w), g) * 4.0 * PI));
            }
            let (m, s) = (cosines.mean()[0], cosines.se()[0]);
            assert!(
                (m - f64::from(g)).abs() < 5.0 * s + 1e-3,
                "g {g}: mean cos {m} ± {s}"
            );
            let (m, s) = (integral.mean()[0], integral.se()[0]);
            assert!((m - 1.0).abs() < 5.0 * s + 1e-3, "g {g}: ∫p = {m} ± {s}");
        }
    }

    /// A one-sided coat seen from below is just its base (pbrt's `twoSided = false`
    /// path: the walk cannot transmit through an opaque base), while the two-sided one
    /// looks the same from both sides.
    #[test]
    fn one_sided_back_face_is_the_bare_base() {
        let r = Vec3::new(0.6, 0.3, 0.1);
        let one = LayeredBxdf::coated_diffuse(
            r,
            &LayeredParams {
                two_sided: false,
                ..LayeredParams::default()
            },
        );
        let two = LayeredBxdf::coated_diffuse(r, &LayeredParams::default());
        let wo = Vec3::new(0.2, 0.3, -0.93).normalize();
        let wi = Vec3::new(-0.6, 0.1, -0.79).normalize();
        let m = TransportMode::Radiance;
        assert!((one.f(wo, wi, m) - r / PI).abs().max_element() < 1e-7);
        assert_ne!(one.f(-wo, -wi, m), r / PI);
        assert_eq!(two.f(wo, wi, m), two.f(-wo, -wi, m));
    }

    /// `allowed` restrictions: an opaque coated base never transmits.
    #[test]
    fn sample_flag_restrictions() {
        let b = LayeredBxdf::coated_diffuse(Vec3::splat(0.5), &LayeredParams::default());
        let m = TransportMode::Radiance;
        let wo = Vec3::new(0.1, 0.2, 0.97).normalize();
        let mut rng = TestRng::new(3);
        let mut n_refl = 0;
        for _ in 0..200 {
            let (uc, u) = (rng.f32(), rng.vec2());
            assert!(
                b.sample_f(wo, uc, u, m, SampleFlags::TRANSMISSION)
                    .is_none()
            );
            if let Some(s) = b.sample_f(wo, uc, u, m, SampleFlags::REFLECTION) {
                assert!(s.wi.z > 0.0 && s.pdf_is_proportional);
                n_refl += 1;
            }
        }
        assert!(n_refl > 100);
        let wi = Vec3::new(-0.3, 0.1, 0.95).normalize();
        assert_eq!(b.pdf(wo, wi, m, SampleFlags::TRANSMISSION), 0.0);
        assert!(b.pdf(wo, wi, m, SampleFlags::REFLECTION) > 0.0);
    }
}
