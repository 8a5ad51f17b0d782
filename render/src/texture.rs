//! Float and colour textures (pbrt-v4's `constant`, `scale`, `mix`, `directionmix`,
//! `checkerboard`, `bilerp` and `imagemap`), evaluated at a surface point. Textures form
//! trees of shared nodes, so one texture can feed many materials.

use crate::imageio::{Image, WrapMode};
use glam::{Mat4, Vec2, Vec3};
use std::f32::consts::PI;
use std::sync::Arc;

/// What a texture needs to know about the point it is evaluated at.
#[derive(Clone, Copy, Debug, Default)]
pub struct TexCtx {
    /// World-space position.
    pub p: Vec3,
    /// Surface (u, v) parameters.
    pub uv: Vec2,
    /// Shading normal.
    pub n: Vec3,
}

/// How a surface point becomes 2D texture coordinates.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub enum Mapping {
    /// `uv`: s = su·u + du, t = sv·v + dv.
    Uv {
        /// Scale and offset.
        su: f32,
        /// Scale and offset.
        sv: f32,
        /// Scale and offset.
        du: f32,
        /// Scale and offset.
        dv: f32,
    },
    /// `spherical`: (θ/π, φ/2π) of the direction from the texture-space origin.
    Spherical {
        /// World to texture space.
        tex_from_world: Mat4,
    },
    /// `cylindrical`: ((π + atan2(y, x)) / 2π, z) in texture space.
    Cylindrical {
        /// World to texture space.
        tex_from_world: Mat4,
    },
    /// `planar`: projections on two vectors plus offsets.
    Planar {
        /// World to texture space.
        tex_from_world: Mat4,
        /// s axis.
        vs: Vec3,
        /// t axis.
        vt: Vec3,
        /// s offset.
        ds: f32,
        /// t offset.
        dt: f32,
    },
}

impl Mapping {
    /// Texture coordinates at `ctx`.
    pub fn map(&self, ctx: &TexCtx) -> Vec2 {
        match self {
            Mapping::Uv { su, sv, du, dv } => Vec2::new(su * ctx.uv.x + du, sv * ctx.uv.y + dv),
            Mapping::Spherical { tex_from_world } => {
                let v = tex_from_world.transform_point3(ctx.p).normalize_or_zero();
                let theta = v.z.clamp(-1.0, 1.0).acos();
                let mut phi = v.y.atan2(v.x);
                if phi < 0.0 {
                    phi += 2.0 * PI;
                }
                Vec2::new(theta / PI, phi / (2.0 * PI))
            }
            Mapping::Cylindrical { tex_from_world } => {
                let p = tex_from_world.transform_point3(ctx.p);
                Vec2::new((PI + p.y.atan2(p.x)) / (2.0 * PI), p.z)
            }
            Mapping::Planar {
                tex_from_world,
                vs,
                vt,
                ds,
                dt,
            } => {
                let v = tex_from_world.transform_point3(ctx.p);
                Vec2::new(ds + v.dot(*vs), dt + v.dot(*vt))
            }
        }
    }
}

/// An image lookup: the `imagemap` texture.
#[derive(Clone, Debug)]
pub struct ImageLookup {
    /// The image (shared by every texture that names the same file and encoding).
    pub image: Arc<Image>,
    /// Coordinates.
    pub mapping: Mapping,
    /// Out-of-range behaviour.
    pub wrap: WrapMode,
    /// Multiplier.
    pub scale: f32,
    /// Return 1 - value.
    pub invert: bool,
    /// Nearest-texel lookup (`filter "point"`) instead of bilinear.
    pub point: bool,
}

impl ImageLookup {
    fn st(&self, ctx: &TexCtx) -> Vec2 {
        let st = self.mapping.map(ctx);
        // pbrt's image textures put t = 0 at the bottom of the image.
        Vec2::new(st.x, 1.0 - st.y)
    }

    fn rgb(&self, ctx: &TexCtx) -> Vec3 {
        let st = self.st(ctx);
        let v = if self.point {
            self.image.lookup_nearest_rgb(st, self.wrap)
        } else {
            self.image.bilerp_rgb(st, self.wrap)
        } * self.scale;
        if self.invert {
            (Vec3::ONE - v).max(Vec3::ZERO)
        } else {
            v
        }
    }

    fn float(&self, ctx: &TexCtx) -> f32 {
        let st = self.st(ctx);
        let v = if self.image.channels == 1 {
            if self.point {
                self.image.lookup_nearest_channel(st, 0, self.wrap)
            } else {
                self.image.bilerp_channel(st, 0, self.wrap)
            }
        } else {
            let c = if self.point {
                self.image.lookup_nearest_rgb(st, self.wrap)
            } else {
                self.image.bilerp_rgb(st, self.wrap)
            };
            (c.x + c.y + c.z) / 3.0
        } * self.scale;
        if self.invert { (1.0 - v).max(0.0) } else { v }
    }
}

/// Where a checkerboard's squares come from.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub enum Checks {
    /// 2D checks in texture coordinates.
    Planar(Mapping),
    /// 3D checks in texture space.
    Solid(Mat4),
}

impl Checks {
    /// Weight of the second texture (0 or 1).
    fn weight(&self, ctx: &TexCtx) -> f32 {
        let parity = match self {
            Checks::Planar(m) => {
                let st = m.map(ctx);
                st.x.floor() as i64 + st.y.floor() as i64
            }
            Checks::Solid(m) => {
                let p = m.transform_point3(ctx.p);
                p.x.floor() as i64 + p.y.floor() as i64 + p.z.floor() as i64
            }
        };
        if parity.rem_euclid(2) == 0 { 0.0 } else { 1.0 }
    }
}

/// What a texture can produce: floats and colours share every texture class.
pub trait TexValue:
    Copy + std::ops::Add<Output = Self> + std::ops::Mul<f32, Output = Self>
{
    /// Zero.
    const ZERO: Self;
    /// The value of an image lookup (floats average the colour channels).
    fn from_image(i: &ImageLookup, ctx: &TexCtx) -> Self;
}

impl TexValue for f32 {
    const ZERO: f32 = 0.0;
    fn from_image(i: &ImageLookup, ctx: &TexCtx) -> f32 {
        i.float(ctx)
    }
}

impl TexValue for Vec3 {
    const ZERO: Vec3 = Vec3::ZERO;
    fn from_image(i: &ImageLookup, ctx: &TexCtx) -> Vec3 {
        i.rgb(ctx)
    }
}

/// A texture producing `T` (see [`FloatTex`] and [`ColorTex`]).
#[derive(Clone, Debug)]
pub enum Tex<T> {
    /// A constant.
    Constant(T),
    /// An image.
    Image(ImageLookup),
    /// tex × scale (a float texture).
    Scale(Arc<Tex<T>>, Arc<Tex<f32>>),
    /// (1 − amount)·tex1 + amount·tex2.
    Mix(Arc<Tex<T>>, Arc<Tex<T>>, Arc<Tex<f32>>),
    /// Blend by |n·dir|: tex1 where the normal is along `dir`.
    DirectionMix(Arc<Tex<T>>, Arc<Tex<T>>, Vec3),
    /// tex1 on even squares, tex2 on odd.
    Checkerboard(Checks, Arc<Tex<T>>, Arc<Tex<T>>),
    /// Bilinear interpolation of four values (v00, v10, v01, v11) over (s, t).
    Bilerp(Mapping, [T; 4]),
}

/// A float-valued texture.
pub type FloatTex = Tex<f32>;
/// A colour-valued texture (linear sRGB).
pub type ColorTex = Tex<Vec3>;

impl<T: TexValue> Tex<T> {
    /// The value at `ctx`.
    pub fn eval(&self, ctx: &TexCtx) -> T {
        match self {
            Tex::Constant(v) => *v,
            Tex::Image(i) => T::from_image(i, ctx),
            Tex::Scale(t, s) => {
                let s = s.eval(ctx);
                if s == 0.0 { T::ZERO } else { t.eval(ctx) * s }
            }
            Tex::Mix(a, b, amount) => {
                let m = amount.eval(ctx);
                let va = if m != 1.0 { a.eval(ctx) } else { T::ZERO };
                let vb = if m != 0.0 { b.eval(ctx) } else { T::ZERO };
                va * (1.0 - m) + vb * m
            }
            Tex::DirectionMix(a, b, dir) => {
                let m = ctx.n.dot(*dir).abs();
                a.eval(ctx) * m + b.eval(ctx) * (1.0 - m)
            }
            Tex::Checkerboard(c, a, b) => {
                if c.weight(ctx) == 0.0 {
                    a.eval(ctx)
                } else {
                    b.eval(ctx)
                }
            }
            Tex::Bilerp(m, v) => {
                let st = m.map(ctx);
                let (s, t) = (st.x, st.y);
                v[0] * ((1.0 - s) * (1.0 - t))
                    + v[1] * (s * (1.0 - t))
                    + v[2] * ((1.0 - s) * t)
                    + v[3] * (s * t)
            }
        }
    }

    /// The constant value, if this texture is one.
    pub fn as_constant(&self) -> Option<T> {
        match self {
            Tex::Constant(v) => Some(*v),
            _ => None,
        }
    }
}

impl ColorTex {
    /// The value as a reflectance: clamped to [0, 1] as pbrt does for albedo spectra.
    pub fn eval_albedo(&self, ctx: &TexCtx) -> Vec3 {
        self.eval(ctx).clamp(Vec3::ZERO, Vec3::ONE)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ctx(u: f32, v: f32) -> TexCtx {
        TexCtx {
            p: Vec3::new(u, v, 0.0),
            uv: Vec2::new(u, v),
            n: Vec3::Z,
        }
    }

    fn uv(su: f32) -> Mapping {
        Mapping::Uv {
            su,
            sv: su,
            du: 0.0,
            dv: 0.0,
        }
    }

    #[test]
    fn checkerboard_and_mix() {
        let a = Arc::new(ColorTex::Constant(Vec3::X));
        let b = Arc::new(ColorTex::Constant(Vec3::Y));
        let c = ColorTex::Checkerboard(Checks::Planar(uv(4.0)), a.clone(), b.clone());
        assert_eq!(c.eval(&ctx(0.1, 0.1)), Vec3::X);
        assert_eq!(c.eval(&ctx(0.3, 0.1)), Vec3::Y);
        assert_eq!(c.eval(&ctx(0.3, 0.3)), Vec3::X);
        let m = ColorTex::Mix(a, b, Arc::new(FloatTex::Constant(0.25)));
        assert_eq!(m.eval(&ctx(0.0, 0.0)), Vec3::new(0.75, 0.25, 0.0));
        let s = FloatTex::Scale(
            Arc::new(FloatTex::Constant(3.0)),
            Arc::new(FloatTex::Constant(0.5)),
        );
        assert_eq!(s.eval(&ctx(0.0, 0.0)), 1.5);
    }

    #[test]
    fn image_texture_flips_t() {
        // A 1x2 image: top row red, bottom row green. t = 0 is the bottom in pbrt.
        let img = Image::new(1, 2, 3, vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0]).unwrap();
        let t = ColorTex::Image(ImageLookup {
            image: Arc::new(img),
            mapping: uv(1.0),
            wrap: WrapMode::Clamp,
            scale: 1.0,
            invert: false,
            point: true,
        });
        assert_eq!(t.eval(&ctx(0.5, 0.1)), Vec3::Y);
        assert_eq!(t.eval(&ctx(0.5, 0.9)), Vec3::X);
    }
}
