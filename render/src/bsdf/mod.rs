//! Surface scattering (BSDFs) matching pbrt-v4's material models, in linear-sRGB RGB.
//!
//! Every BxDF works in a local shading frame (`z` = shading normal, see [`frame`]) and
//! follows pbrt-v4's semantics: `f()` excludes delta lobes, `sample_f()` returns the
//! value, direction and density of one sample (for delta lobes `pdf` is the discrete
//! probability of that lobe), and `pdf()` is the density `sample_f()` would produce.
//! [`Bsdf`] wraps a [`Bxdf`] with its world-space [`Frame`].

pub mod conductor;
pub mod dielectric;
pub mod diffuse;
pub mod frame;
pub mod fresnel;
pub mod layered;
pub mod microfacet;
pub mod rng;

#[cfg(test)]
mod tests;
#[cfg(test)]
mod testutil;

pub use conductor::ConductorBxdf;
pub use dielectric::{DielectricBxdf, ThinDielectricBxdf};
pub use diffuse::{DiffuseBxdf, DiffuseTransmissionBxdf};
pub use frame::Frame;
pub use fresnel::{conductor_eta_k_from_reflectance, fr_complex, fr_complex_rgb, fr_dielectric};
pub use layered::{LayerBottom, LayeredBxdf, LayeredParams};
pub use microfacet::TrowbridgeReitz;

use glam::{Vec2, Vec3};
use std::ops::{BitAnd, BitOr, BitOrAssign};

/// Which quantity a path carries: radiance (camera paths) or importance (light paths).
/// Refraction scales radiance by `1/η²` but not importance, so BxDFs must know.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum TransportMode {
    /// Camera-to-light paths carrying radiance.
    Radiance,
    /// Light-to-camera paths carrying importance.
    Importance,
}

impl TransportMode {
    /// The adjoint mode (pbrt's `!mode`), used when a layered BxDF traces from `wi`.
    pub fn flip(self) -> TransportMode {
        match self {
            TransportMode::Radiance => TransportMode::Importance,
            TransportMode::Importance => TransportMode::Radiance,
        }
    }
}

/// Lobe classification (pbrt's `BxDFFlags`): lets integrators skip light sampling for
/// purely specular surfaces and pick MIS strategies.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub struct BxdfFlags(pub u8);

impl BxdfFlags {
    /// No lobes (a black surface).
    pub const UNSET: BxdfFlags = BxdfFlags(0);
    /// Scatters into the hemisphere of `wo`.
    pub const REFLECTION: BxdfFlags = BxdfFlags(1);
    /// Scatters into the opposite hemisphere.
    pub const TRANSMISSION: BxdfFlags = BxdfFlags(2);
    /// Has a diffuse lobe.
    pub const DIFFUSE: BxdfFlags = BxdfFlags(4);
    /// Has a glossy (non-delta, non-diffuse) lobe.
    pub const GLOSSY: BxdfFlags = BxdfFlags(8);
    /// Has a delta (perfectly specular) lobe.
    pub const SPECULAR: BxdfFlags = BxdfFlags(16);
    /// Diffuse reflection.
    pub const DIFFUSE_REFLECTION: BxdfFlags = BxdfFlags(1 | 4);
    /// Diffuse transmission.
    pub const DIFFUSE_TRANSMISSION: BxdfFlags = BxdfFlags(2 | 4);
    /// Glossy reflection.
    pub const GLOSSY_REFLECTION: BxdfFlags = BxdfFlags(1 | 8);
    /// Glossy transmission.
    pub const GLOSSY_TRANSMISSION: BxdfFlags = BxdfFlags(2 | 8);
    /// Specular reflection.
    pub const SPECULAR_REFLECTION: BxdfFlags = BxdfFlags(1 | 16);
    /// Specular transmission.
    pub const SPECULAR_TRANSMISSION: BxdfFlags = BxdfFlags(2 | 16);

    /// True if no flag is set.
    pub fn is_empty(self) -> bool {
        self.0 == 0
    }
    /// True if any flag of `other` is set.
    pub fn intersects(self, other: BxdfFlags) -> bool {
        self.0 & other.0 != 0
    }
    /// Has a reflection lobe.
    pub fn has_reflection(self) -> bool {
        self.intersects(Self::REFLECTION)
    }
    /// Has a transmission lobe.
    pub fn has_transmission(self) -> bool {
        self.intersects(Self::TRANSMISSION)
    }
    /// Has a diffuse lobe.
    pub fn is_diffuse(self) -> bool {
        self.intersects(Self::DIFFUSE)
    }
    /// Has a glossy lobe.
    pub fn is_glossy(self) -> bool {
        self.intersects(Self::GLOSSY)
    }
    /// Has a delta lobe.
    pub fn is_specular(self) -> bool {
        self.intersects(Self::SPECULAR)
    }
    /// Has a diffuse or glossy lobe (one that light sampling can hit).
    pub fn is_non_specular(self) -> bool {
        self.intersects(BxdfFlags(4 | 8))
    }
}

impl BitOr for BxdfFlags {
    type Output = BxdfFlags;
    fn bitor(self, rhs: BxdfFlags) -> BxdfFlags {
        BxdfFlags(self.0 | rhs.0)
    }
}

impl BitOrAssign for BxdfFlags {
    fn bitor_assign(&mut self, rhs: BxdfFlags) {
        self.0 |= rhs.0;
    }
}

impl BitAnd for BxdfFlags {
    type Output = BxdfFlags;
    fn bitand(self, rhs: BxdfFlags) -> BxdfFlags {
        BxdfFlags(self.0 & rhs.0)
    }
}

/// Which hemispheres a sampling call may pick (pbrt's `BxDFReflTransFlags`); layered
/// BxDFs use it to force refraction into or reflection inside the layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct SampleFlags(pub u8);

impl SampleFlags {
    /// Nothing may be sampled.
    pub const NONE: SampleFlags = SampleFlags(0);
    /// Only reflection.
    pub const REFLECTION: SampleFlags = SampleFlags(1);
    /// Only transmission.
    pub const TRANSMISSION: SampleFlags = SampleFlags(2);
    /// Both.
    pub const ALL: SampleFlags = SampleFlags(3);

    /// Reflection allowed.
    pub fn reflection(self) -> bool {
        self.0 & 1 != 0
    }
    /// Transmission allowed.
    pub fn transmission(self) -> bool {
        self.0 & 2 != 0
    }
    /// Whether a BxDF with `flags` has any lobe this selection allows (pbrt tests
    /// `bxdf.Flags() & sampleFlags`, relying on the shared bit layout).
    pub fn allows_any(self, flags: BxdfFlags) -> bool {
        flags.0 & self.0 & 3 != 0
    }
}

/// One sample of a BxDF.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BsdfSample {
    /// BxDF value for `(wo, wi)` (for delta lobes: including the `1/|cos θi|`).
    pub f: Vec3,
    /// Sampled incident direction (local frame in [`Bxdf`], render space in [`Bsdf`]).
    pub wi: Vec3,
    /// Density over solid angle, or the discrete lobe probability for delta lobes.
    pub pdf: f32,
    /// Lobe the sample came from.
    pub flags: BxdfFlags,
    /// Relative index crossed by a transmission sample (1 otherwise); integrators track
    /// it for Russian roulette like pbrt's `etaScale`.
    pub eta: f32,
    /// The layered BxDFs' stochastic `sample_f` returns a pdf only proportional to the
    /// true one; integrators must then use `pdf()` for MIS weights (as pbrt does),
    /// while `f * |cos| / pdf` remains the correct path weight.
    pub pdf_is_proportional: bool,
}

impl BsdfSample {
    /// Sample with `eta = 1` and an exact pdf.
    pub fn new(f: Vec3, wi: Vec3, pdf: f32, flags: BxdfFlags) -> BsdfSample {
        BsdfSample {
            f,
            wi,
            pdf,
            flags,
            eta: 1.0,
            pdf_is_proportional: false,
        }
    }
    /// Reflection sample.
    pub fn is_reflection(&self) -> bool {
        self.flags.has_reflection()
    }
    /// Transmission sample.
    pub fn is_transmission(&self) -> bool {
        self.flags.has_transmission()
    }
    /// Delta-lobe sample.
    pub fn is_specular(&self) -> bool {
        self.flags.is_specular()
    }
    /// pbrt's test for a usable sample: nonzero value and density, not grazing.
    pub fn is_valid(&self) -> bool {
        self.f != Vec3::ZERO && self.pdf > 0.0 && self.wi.z != 0.0
    }
}

/// Any of pbrt-v4's BxDFs that our materials produce.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Bxdf {
    /// Lambertian reflection (`diffuse` material).
    Diffuse(DiffuseBxdf),
    /// Smooth or rough metal (`conductor`).
    Conductor(ConductorBxdf),
    /// Smooth or rough glass (`dielectric`).
    Dielectric(DielectricBxdf),
    /// Infinitely thin glass sheet (`thindielectric`).
    ThinDielectric(ThinDielectricBxdf),
    /// Lambertian reflection plus transmission (`diffusetransmission`).
    DiffuseTransmission(DiffuseTransmissionBxdf),
    /// Dielectric coat over a diffuse base (`coateddiffuse`).
    CoatedDiffuse(LayeredBxdf),
    /// Dielectric coat over a conductor (`coatedconductor`).
    CoatedConductor(LayeredBxdf),
}

macro_rules! dispatch {
    ($self:expr, $b:ident => $e:expr) => {
        match $self {
            Bxdf::Diffuse($b) => $e,
            Bxdf::Conductor($b) => $e,
            Bxdf::Dielectric($b) => $e,
            Bxdf::ThinDielectric($b) => $e,
            Bxdf::DiffuseTransmission($b) => $e,
            Bxdf::CoatedDiffuse($b) => $e,
            Bxdf::CoatedConductor($b) => $e,
        }
    };
}

impl Bxdf {
    /// Lambertian reflector with reflectance `r`.
    pub fn diffuse(r: Vec3) -> Bxdf {
        Bxdf::Diffuse(DiffuseBxdf::new(r))
    }
    /// Conductor with per-channel complex index `eta + i k` (relative to the outside).
    pub fn conductor(eta: Vec3, k: Vec3, distrib: TrowbridgeReitz) -> Bxdf {
        Bxdf::Conductor(ConductorBxdf::new(distrib, eta, k))
    }
    /// Dielectric interface with relative index `eta`.
    pub fn dielectric(eta: f32, distrib: TrowbridgeReitz) -> Bxdf {
        Bxdf::Dielectric(DielectricBxdf::new(eta, distrib))
    }
    /// Thin dielectric sheet with index `eta`.
    pub fn thin_dielectric(eta: f32) -> Bxdf {
        Bxdf::ThinDielectric(ThinDielectricBxdf::new(eta))
    }
    /// Diffuse reflection `r` plus diffuse transmission `t`.
    pub fn diffuse_transmission(r: Vec3, t: Vec3) -> Bxdf {
        Bxdf::DiffuseTransmission(DiffuseTransmissionBxdf::new(r, t))
    }
    /// pbrt's `CoatedDiffuseBxDF`: `params`' dielectric coat over a Lambertian base of
    /// reflectance `reflectance` (clamped to [0, 1]).
    pub fn coated_diffuse(reflectance: Vec3, params: &LayeredParams) -> Bxdf {
        Bxdf::CoatedDiffuse(LayeredBxdf::coated_diffuse(reflectance, params))
    }
    /// pbrt's `CoatedConductorBxDF`. `eta`/`k` are the conductor's index relative to the
    /// outside medium (as written in the scene, or from
    /// [`conductor_eta_k_from_reflectance`]); like pbrt's material they are divided by
    /// the coat's index here, since the metal sits under the coating.
    pub fn coated_conductor(
        eta: Vec3,
        k: Vec3,
        distrib: TrowbridgeReitz,
        params: &LayeredParams,
    ) -> Bxdf {
        Bxdf::CoatedConductor(LayeredBxdf::coated_conductor(eta, k, distrib, params))
    }

    /// Lobes present.
    pub fn flags(&self) -> BxdfFlags {
        dispatch!(self, b => b.flags())
    }

    /// Value for local directions `wo`, `wi` (delta lobes excluded).
    pub fn f(&self, wo: Vec3, wi: Vec3, mode: TransportMode) -> Vec3 {
        dispatch!(self, b => b.f(wo, wi, mode))
    }

    /// Samples `wi` given `wo` using `uc` (lobe choice) and `u` (direction).
    pub fn sample_f(
        &self,
        wo: Vec3,
        uc: f32,
        u: Vec2,
        mode: TransportMode,
        allowed: SampleFlags,
    ) -> Option<BsdfSample> {
        dispatch!(self, b => b.sample_f(wo, uc, u, mode, allowed))
    }

    /// Density with which `sample_f` picks `wi` (0 for delta lobes).
    pub fn pdf(&self, wo: Vec3, wi: Vec3, mode: TransportMode, allowed: SampleFlags) -> f32 {
        dispatch!(self, b => b.pdf(wo, wi, mode, allowed))
    }

    /// Roughens near-specular microfacet lobes (pbrt's `Regularize`); no-op otherwise.
    pub fn regularize(&mut self) {
        dispatch!(self, b => b.regularize())
    }
}

/// A [`Bxdf`] placed at a surface point: converts render-space directions into the
/// shading frame and applies pbrt's `BSDF` guards.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bsdf {
    frame: Frame,
    bxdf: Bxdf,
}

impl Bsdf {
    /// BSDF with shading normal `ns` and shading tangent `dpdus` (pbrt's
    /// `BSDF(ns, dpdus, bxdf)`).
    pub fn new(ns: Vec3, dpdus: Vec3, bxdf: Bxdf) -> Bsdf {
        Bsdf {
            frame: Frame::from_xz(dpdus, ns),
            bxdf,
        }
    }
    /// Lobes present.
    pub fn flags(&self) -> BxdfFlags {
        self.bxdf.flags()
    }
    /// The wrapped BxDF.
    pub fn bxdf(&self) -> &Bxdf {
        &self.bxdf
    }
    /// The shading frame.
    pub fn frame(&self) -> &Frame {
        &self.frame
    }
    /// Render space to shading frame.
    pub fn render_to_local(&self, v: Vec3) -> Vec3 {
        self.frame.to_local(v)
    }
    /// Shading frame to render space.
    pub fn local_to_render(&self, v: Vec3) -> Vec3 {
        self.frame.from_local(v)
    }

    /// Value for render-space `wo`, `wi`; zero when `wo` lies in the shading plane.
    pub fn f(&self, wo_render: Vec3, wi_render: Vec3, mode: TransportMode) -> Vec3 {
        let wi = self.render_to_local(wi_render);
        let wo = self.render_to_local(wo_render);
        if wo.z == 0.0 {
            return Vec3::ZERO;
        }
        self.bxdf.f(wo, wi, mode)
    }

    /// Samples a render-space `wi`; `None` for grazing `wo`, disallowed lobes, and
    /// samples with zero value, zero density or grazing `wi` (as pbrt).
    pub fn sample_f(
        &self,
        wo_render: Vec3,
        uc: f32,
        u: Vec2,
        mode: TransportMode,
        allowed: SampleFlags,
    ) -> Option<BsdfSample> {
        let wo = self.render_to_local(wo_render);
        if wo.z == 0.0 || !allowed.allows_any(self.bxdf.flags()) {
            return None;
        }
        let mut bs = self.bxdf.sample_f(wo, uc, u, mode, allowed)?;
        if !bs.is_valid() || !bs.pdf.is_finite() || !bs.f.is_finite() {
            return None;
        }
        bs.wi = self.local_to_render(bs.wi);
        Some(bs)
    }

    /// Density of sampling render-space `wi`; zero for grazing `wo`.
    pub fn pdf(
        &self,
        wo_render: Vec3,
        wi_render: Vec3,
        mode: TransportMode,
        allowed: SampleFlags,
    ) -> f32 {
        let wo = self.render_to_local(wo_render);
        let wi = self.render_to_local(wi_render);
        if wo.z == 0.0 {
            return 0.0;
        }
        self.bxdf.pdf(wo, wi, mode, allowed)
    }

    /// Regularises the wrapped BxDF.
    pub fn regularize(&mut self) {
        self.bxdf.regularize();
    }
}

/// True if any channel is nonzero (pbrt's `bool(SampledSpectrum)`).
#[inline]
fn nonzero(v: Vec3) -> bool {
    v != Vec3::ZERO
}
