//! Shading frames and the local-frame trigonometry every BxDF is written in.
//!
//! BxDFs work in a local shading frame whose `z` axis is the shading normal, so
//! `cos θ = w.z` and so on (pbrt-v4's convention); [`Frame`] converts to and from
//! render space.

use glam::Vec3;

/// Orthonormal basis `(x, y, z)`; `z` is the shading normal, `x` follows `∂p/∂u` so
/// anisotropic roughness is oriented like pbrt's (`Frame::FromXZ(normalize(dpdus), ns)`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Frame {
    /// Tangent (first local axis).
    pub x: Vec3,
    /// Bitangent, `z × x`.
    pub y: Vec3,
    /// Normal (local `+z`).
    pub z: Vec3,
}

impl Frame {
    /// Frame with normal `n` and an arbitrary (but deterministic) tangent; for when no
    /// surface parameterisation exists, and for the phase function's sampling frame.
    pub fn from_z(n: Vec3) -> Frame {
        let z = n.normalize_or(Vec3::Z);
        // Branchless orthonormal basis of Duff et al., "Building an Orthonormal Basis,
        // Revisited" (JCGT 2017).
        let sign = 1.0f32.copysign(z.z);
        let a = -1.0 / (sign + z.z);
        let b = z.x * z.y * a;
        let x = Vec3::new(1.0 + sign * z.x * z.x * a, sign * b, -sign * z.x);
        let y = Vec3::new(b, sign + z.y * z.y * a, -z.y);
        Frame { x, y, z }
    }

    /// Frame from a shading normal `ns` and tangent `dpdu`, like pbrt's
    /// `Frame::FromXZ(Normalize(dpdus), ns)`. `dpdu` is Gram–Schmidt orthogonalised
    /// against `ns` first (a no-op for pbrt's already orthogonal shading tangents) and a
    /// degenerate or non-finite tangent falls back to [`Frame::from_z`].
    pub fn from_xz(dpdu: Vec3, ns: Vec3) -> Frame {
        let z = ns.normalize_or(Vec3::Z);
        let t = dpdu - z * z.dot(dpdu);
        let len2 = t.length_squared();
        if !(len2 > 1e-20 && len2.is_finite()) {
            return Frame::from_z(z);
        }
        let x = t / len2.sqrt();
        Frame {
            x,
            y: z.cross(x),
            z,
        }
    }

    /// Render-space vector to local coordinates.
    pub fn to_local(&self, v: Vec3) -> Vec3 {
        Vec3::new(v.dot(self.x), v.dot(self.y), v.dot(self.z))
    }

    /// Local coordinates to render space.
    pub fn from_local(&self, v: Vec3) -> Vec3 {
        self.x * v.x + self.y * v.y + self.z * v.z
    }
}

/// `cos θ` of a local direction.
#[inline]
pub fn cos_theta(w: Vec3) -> f32 {
    w.z
}

/// `|cos θ|` of a local direction.
#[inline]
pub fn abs_cos_theta(w: Vec3) -> f32 {
    w.z.abs()
}

/// `cos² θ`.
#[inline]
pub fn cos2_theta(w: Vec3) -> f32 {
    w.z * w.z
}

/// `sin² θ`, clamped to be non-negative.
#[inline]
pub fn sin2_theta(w: Vec3) -> f32 {
    (1.0 - cos2_theta(w)).max(0.0)
}

/// `tan² θ` (infinite at the horizon).
#[inline]
pub fn tan2_theta(w: Vec3) -> f32 {
    sin2_theta(w) / cos2_theta(w)
}

/// `cos φ` (1 at the pole, where φ is undefined).
#[inline]
pub fn cos_phi(w: Vec3) -> f32 {
    let s = sin2_theta(w).sqrt();
    if s == 0.0 {
        1.0
    } else {
        (w.x / s).clamp(-1.0, 1.0)
    }
}

/// `sin φ` (0 at the pole).
#[inline]
pub fn sin_phi(w: Vec3) -> f32 {
    let s = sin2_theta(w).sqrt();
    if s == 0.0 {
        0.0
    } else {
        (w.y / s).clamp(-1.0, 1.0)
    }
}

/// Whether two local directions lie strictly on the same side of the surface.
#[inline]
pub fn same_hemisphere(a: Vec3, b: Vec3) -> bool {
    a.z * b.z > 0.0
}

/// Mirror `wo` about `n` (both pointing away from the surface).
#[inline]
pub fn reflect(wo: Vec3, n: Vec3) -> Vec3 {
    -wo + 2.0 * wo.dot(n) * n
}

/// `n` flipped, if needed, into the hemisphere of `v`.
#[inline]
pub fn face_forward(n: Vec3, v: Vec3) -> Vec3 {
    if n.dot(v) < 0.0 { -n } else { n }
}

/// Refracts `wi` (pointing away from the surface) through the interface with normal `n`
/// and relative index `eta` = η_inside / η_outside, where "outside" is the side `n`
/// points to. Returns the transmitted direction and the relative index `etap` actually
/// crossed (`eta` or `1/eta` when `wi` is on the other side), or `None` on total
/// internal reflection. Same conventions as pbrt-v4's `Refract`.
#[inline]
pub fn refract(wi: Vec3, n: Vec3, eta: f32) -> Option<(Vec3, f32)> {
    let mut cos_i = n.dot(wi);
    let (mut eta, mut n) = (eta, n);
    if cos_i < 0.0 {
        eta = 1.0 / eta;
        cos_i = -cos_i;
        n = -n;
    }
    let sin2_i = (1.0 - cos_i * cos_i).max(0.0);
    let sin2_t = sin2_i / (eta * eta);
    if sin2_t >= 1.0 {
        return None;
    }
    let cos_t = (1.0 - sin2_t).max(0.0).sqrt();
    Some((-wi / eta + (cos_i / eta - cos_t) * n, eta))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn assert_orthonormal(f: &Frame) {
        for (a, b) in [(f.x, f.y), (f.y, f.z), (f.x, f.z)] {
            assert!(a.dot(b).abs() < 1e-5);
        }
        for v in [f.x, f.y, f.z] {
            assert!((v.length() - 1.0).abs() < 1e-5);
        }
        // Right-handed: x × y = z.
        assert!((f.x.cross(f.y) - f.z).length() < 1e-5);
    }

    #[test]
    fn from_xz_keeps_normal_and_tangent_direction() {
        let n = Vec3::new(0.3, -0.4, 0.8).normalize();
        let dpdu = Vec3::new(1.0, 2.0, 0.1);
        let f = Frame::from_xz(dpdu, n);
        assert_orthonormal(&f);
        assert!((f.z - n).length() < 1e-6);
        // x lies in the plane of dpdu and n, on dpdu's side.
        assert!(f.x.dot(dpdu) > 0.0);
        assert!(f.x.cross(f.z).dot(dpdu.cross(n)) > 0.99 * dpdu.cross(n).length());
        let v = Vec3::new(-0.2, 0.7, 0.1);
        assert!((f.from_local(f.to_local(v)) - v).length() < 1e-6);
        assert!((f.to_local(n) - Vec3::Z).length() < 1e-6);
    }

    #[test]
    fn degenerate_tangent_falls_back() {
        let n = Vec3::new(0.0, 0.0, -1.0);
        for dpdu in [Vec3::ZERO, n * 3.0, Vec3::splat(f32::NAN)] {
            let f = Frame::from_xz(dpdu, n);
            assert_orthonormal(&f);
            assert_eq!(f.z, n);
        }
        for z in [Vec3::X, Vec3::NEG_Z, Vec3::new(0.1, 0.2, -0.97).normalize()] {
            assert_orthonormal(&Frame::from_z(z));
        }
    }

    #[test]
    fn refract_obeys_snell_and_reports_etap() {
        let wo = Vec3::new(0.6, 0.0, 0.8);
        let (wt, etap) = refract(wo, Vec3::Z, 1.5).unwrap();
        assert_eq!(etap, 1.5);
        assert!(wt.z < 0.0);
        assert!((wt.length() - 1.0).abs() < 1e-6);
        // sin θi = η sin θt.
        assert!((0.6 - 1.5 * (1.0 - wt.z * wt.z).sqrt()).abs() < 1e-6);
        // Reverse path from inside gives back wo with etap = 1/η.
        let (back, etap2) = refract(wt, Vec3::Z, 1.5).unwrap();
        assert!((etap2 - 1.0 / 1.5).abs() < 1e-7);
        assert!((back - wo).length() < 1e-5);
        // Total internal reflection from inside beyond the critical angle.
        assert!(refract(Vec3::new(0.8, 0.0, -0.6), Vec3::Z, 1.5).is_none());
    }
}
