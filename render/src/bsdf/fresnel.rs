//! Fresnel reflectance of dielectric and conducting interfaces (pbrt-v4's
//! `FrDielectric` / `FrComplex` models), per RGB channel for conductors.

use glam::Vec3;

/// Unpolarised Fresnel reflectance of a dielectric interface with relative index `eta`
/// (inside over outside). `cos_theta_i` is signed: negative means the light arrives
/// from the inside, in which case `1/eta` applies. Returns 1 on total internal
/// reflection.
pub fn fr_dielectric(cos_theta_i: f32, eta: f32) -> f32 {
    let mut cos_i = cos_theta_i.clamp(-1.0, 1.0);
    let mut eta = eta;
    if cos_i < 0.0 {
        eta = 1.0 / eta;
        cos_i = -cos_i;
    }
    let sin2_i = 1.0 - cos_i * cos_i;
    let sin2_t = sin2_i / (eta * eta);
    if sin2_t >= 1.0 {
        return 1.0;
    }
    let cos_t = (1.0 - sin2_t).max(0.0).sqrt();
    let r_parl = (eta * cos_i - cos_t) / (eta * cos_i + cos_t);
    let r_perp = (cos_i - eta * cos_t) / (cos_i + eta * cos_t);
    (r_parl * r_parl + r_perp * r_perp) / 2.0
}

/// Minimal complex arithmetic for the conductor Fresnel equations.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Complex {
    /// Real part.
    pub re: f32,
    /// Imaginary part.
    pub im: f32,
}

impl Complex {
    /// `re + i im`.
    pub const fn new(re: f32, im: f32) -> Complex {
        Complex { re, im }
    }
    fn add(self, o: Complex) -> Complex {
        Complex::new(self.re + o.re, self.im + o.im)
    }
    fn sub(self, o: Complex) -> Complex {
        Complex::new(self.re - o.re, self.im - o.im)
    }
    fn mul(self, o: Complex) -> Complex {
        Complex::new(
            self.re * o.re - self.im * o.im,
            self.re * o.im + self.im * o.re,
        )
    }
    fn scale(self, s: f32) -> Complex {
        Complex::new(self.re * s, self.im * s)
    }
    fn div(self, o: Complex) -> Complex {
        let d = o.norm();
        Complex::new(
            (self.re * o.re + self.im * o.im) / d,
            (self.im * o.re - self.re * o.im) / d,
        )
    }
    /// Squared magnitude `|z|²`.
    pub fn norm(self) -> f32 {
        self.re * self.re + self.im * self.im
    }
    /// Principal square root (non-negative real part).
    pub fn sqrt(self) -> Complex {
        let m = self.norm().sqrt();
        if m == 0.0 {
            return Complex::new(0.0, 0.0);
        }
        let t = (0.5 * (m + self.re.abs())).sqrt();
        let u = 0.5 * self.im / t;
        if self.re >= 0.0 {
            Complex::new(t, u)
        } else {
            Complex::new(u.abs(), t.copysign(self.im))
        }
    }
}

/// Fresnel reflectance of a conductor with complex relative index `eta` (`η + i k`) at
/// incidence cosine `cos_theta_i` (clamped to `[0, 1]`), as pbrt-v4's `FrComplex`.
pub fn fr_complex(cos_theta_i: f32, eta: Complex) -> f32 {
    let cos_i = cos_theta_i.clamp(0.0, 1.0);
    let sin2_i = 1.0 - cos_i * cos_i;
    let sin2_t = Complex::new(sin2_i, 0.0).div(eta.mul(eta));
    let cos_t = Complex::new(1.0, 0.0).sub(sin2_t).sqrt();
    let ci = Complex::new(cos_i, 0.0);
    let eci = eta.scale(cos_i);
    let ect = eta.mul(cos_t);
    let r_parl = eci.sub(cos_t).div(eci.add(cos_t));
    let r_perp = ci.sub(ect).div(ci.add(ect));
    (r_parl.norm() + r_perp.norm()) / 2.0
}

/// [`fr_complex`] for each RGB channel of `eta` and `k`.
pub fn fr_complex_rgb(cos_theta_i: f32, eta: Vec3, k: Vec3) -> Vec3 {
    Vec3::new(
        fr_complex(cos_theta_i, Complex::new(eta.x, k.x)),
        fr_complex(cos_theta_i, Complex::new(eta.y, k.y)),
        fr_complex(cos_theta_i, Complex::new(eta.z, k.z)),
    )
}

/// Converts an artist "reflectance" colour into conductor `(eta, k)` the way pbrt-v4's
/// conductor materials do: `eta = 1`, `k = 2√r / √(1 − r)` with `r` clamped to
/// `[0, 0.9999]`, which makes the normal-incidence reflectance exactly `r`.
pub fn conductor_eta_k_from_reflectance(r: Vec3) -> (Vec3, Vec3) {
    let r = r.clamp(Vec3::ZERO, Vec3::splat(0.9999));
    // NaN input would survive clamp; map it to black rather than propagate.
    let r = Vec3::select(r.is_nan_mask(), Vec3::ZERO, r);
    let k = 2.0 * r.map(f32::sqrt) / (Vec3::ONE - r).max(Vec3::ZERO).map(f32::sqrt);
    (Vec3::ONE, k)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Conductor reflectance by the closed-form real-arithmetic expression (Lagarde,
    /// "Memo on Fresnel equations", 2013), an independent route to `fr_complex`.
    fn lagarde(cos_i: f64, eta: f64, k: f64) -> f64 {
        let c2 = cos_i * cos_i;
        let s2 = 1.0 - c2;
        let t0 = eta * eta - k * k - s2;
        let a2b2 = (t0 * t0 + 4.0 * eta * eta * k * k).sqrt();
        let t1 = a2b2 + c2;
        let a = (0.5 * (a2b2 + t0)).max(0.0).sqrt();
        let t2 = 2.0 * cos_i * a;
        let rs = (t1 - t2) / (t1 + t2);
        let t3 = c2 * a2b2 + s2 * s2;
        let t4 = t2 * s2;
        let rp = rs * (t3 - t4) / (t3 + t4);
        0.5 * (rp + rs)
    }

    #[test]
    fn dielectric_normal_incidence() {
        for eta in [1.0f32, 1.33, 1.5, 2.4] {
            let r0 = ((eta - 1.0) / (eta + 1.0)).powi(2);
            assert!((fr_dielectric(1.0, eta) - r0).abs() < 1e-6, "eta {eta}");
            // From the inside at normal incidence the reflectance is the same.
            assert!((fr_dielectric(-1.0, eta) - r0).abs() < 1e-6, "eta {eta}");
        }
        assert!((fr_dielectric(1.0, 1.5) - 0.04).abs() < 1e-6);
    }

    #[test]
    fn dielectric_total_internal_reflection() {
        let eta = 1.5f32;
        let critical_cos = (1.0 - 1.0 / (eta * eta)).sqrt();
        assert_eq!(fr_dielectric(-(critical_cos - 1e-3), eta), 1.0);
        assert_eq!(fr_dielectric(-0.1, eta), 1.0);
        assert!(fr_dielectric(-(critical_cos + 1e-3), eta) < 1.0);
        // Entering from outside never has TIR; grazing tends to 1.
        assert!(fr_dielectric(1e-4, eta) > 0.99 && fr_dielectric(1e-4, eta) <= 1.0);
    }

    #[test]
    fn dielectric_brewster_angle_kills_parallel_term() {
        let eta = 1.5f32;
        let theta_b = eta.atan();
        let (ci, si) = (theta_b.cos(), theta_b.sin());
        let ct = (1.0 - (si / eta).powi(2)).sqrt();
        let r_perp = (ci - eta * ct) / (ci + eta * ct);
        assert!((fr_dielectric(ci, eta) - r_perp * r_perp / 2.0).abs() < 1e-6);
    }

    #[test]
    fn complex_sqrt_is_principal() {
        for (re, im) in [
            (4.0f32, 0.0f32),
            (-4.0, 0.0),
            (3.0, 4.0),
            (-3.0, -4.0),
            (0.0, 2.0),
        ] {
            let z = Complex::new(re, im);
            let s = z.sqrt();
            assert!(s.re >= 0.0);
            let sq = s.mul(s);
            assert!(
                (sq.re - re).abs() < 1e-5 && (sq.im - im).abs() < 1e-5,
                "{re} {im}"
            );
        }
    }

    #[test]
    fn fr_complex_matches_closed_form() {
        // Gold- and aluminium-like values, and a weak absorber.
        for (eta, k) in [(0.18f32, 3.42f32), (1.2, 7.0), (1.5, 0.3), (0.05, 2.0)] {
            for i in 0..=20 {
                let c = i as f32 / 20.0;
                let ours = fr_complex(c, Complex::new(eta, k));
                let theirs = lagarde(f64::from(c), f64::from(eta), f64::from(k)) as f32;
                assert!(
                    (ours - theirs).abs() < 2e-4,
                    "eta {eta} k {k} cos {c}: {ours} vs {theirs}"
                );
            }
        }
    }

    #[test]
    fn fr_complex_with_zero_k_is_dielectric() {
        for eta in [1.33f32, 1.5, 2.0] {
            for i in 0..=20 {
                let c = i as f32 / 20.0;
                let a = fr_complex(c, Complex::new(eta, 0.0));
                let b = fr_dielectric(c, eta);
                assert!((a - b).abs() < 1e-5, "eta {eta} cos {c}: {a} vs {b}");
            }
        }
        let rgb = fr_complex_rgb(0.7, Vec3::new(1.3, 1.5, 1.7), Vec3::ZERO);
        assert!((rgb.y - fr_dielectric(0.7, 1.5)).abs() < 1e-5);
    }

    #[test]
    fn reflectance_conversion_reproduces_normal_incidence_reflectance() {
        let r = Vec3::new(0.9, 0.5, 0.05);
        let (eta, k) = conductor_eta_k_from_reflectance(r);
        assert_eq!(eta, Vec3::ONE);
        let f = fr_complex_rgb(1.0, eta, k);
        assert!((f - r).abs().max_element() < 1e-5, "{f}");
        // Out-of-range and NaN inputs are clamped, not propagated.
        let (_, k) = conductor_eta_k_from_reflectance(Vec3::new(2.0, -1.0, f32::NAN));
        assert!(k.is_finite());
        assert!((fr_complex(1.0, Complex::new(1.0, k.x)) - 0.9999).abs() < 1e-3);
        assert_eq!(k.y, 0.0);
        assert_eq!(k.z, 0.0);
    }
}
