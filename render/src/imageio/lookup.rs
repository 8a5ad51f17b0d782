//! Texel access with pbrt-v4's wrap modes and filtering conventions.
//!
//! pbrt-v4 conventions reproduced here (src/pbrt/util/image.h):
//! * `Bilerp(st)`: `x = st.x * width - 0.5`, `y = st.y * height - 0.5`, texels
//!   `(floor(x), floor(y))` and their `+1` neighbours, weights from the fractional parts —
//!   so texel `(i, j)`'s centre is at `st = ((i + 0.5) / width, (j + 0.5) / height)`.
//! * `LookupNearest(st)`: texel `(int(st.x * width), int(st.y * height))` (truncation).
//! * `st.y = 0` is the top row. Bilerp does not flip: pbrt's image *textures* flip with
//!   `st.y = 1 - st.y` before the lookup (textures.h), env maps do not.
//! * `RemapPixelCoords`: Repeat = modulo, Clamp = clamp, Black = 0 outside,
//!   OctahedralSphere = mirror with the equal-area square's border identification.

use glam::{IVec2, Vec2, Vec3};

use super::super::math::equal_area::wrap_equal_area_square;
use super::Image;

/// What a lookup outside the image returns (pbrt-v4 `WrapMode`; texture `"wrap"`
/// parameter). `OctahedralSphere` is for equal-area environment maps.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum WrapMode {
    /// Tile the image (coordinates modulo the size).
    Repeat,
    /// Zero outside the image.
    Black,
    /// Repeat the edge texels.
    Clamp,
    /// Equal-area octahedral sphere border identification (env maps).
    OctahedralSphere,
}

impl WrapMode {
    /// Parses pbrt's names: `"repeat"`, `"black"`, `"clamp"`, `"octahedralsphere"`.
    pub fn parse(s: &str) -> Option<WrapMode> {
        match s {
            "repeat" => Some(WrapMode::Repeat),
            "black" => Some(WrapMode::Black),
            "clamp" => Some(WrapMode::Clamp),
            "octahedralsphere" => Some(WrapMode::OctahedralSphere),
            _ => None,
        }
    }
}

impl Image {
    /// Remaps texel coordinates into the image; `None` = outside under `Black`.
    fn remap(&self, x: i64, y: i64, wrap: WrapMode) -> Option<(usize, usize)> {
        let (w, h) = (self.width as i64, self.height as i64);
        if w == 0 || h == 0 {
            return None;
        }
        if (0..w).contains(&x) && (0..h).contains(&y) {
            return Some((x as usize, y as usize));
        }
        match wrap {
            WrapMode::Black => None,
            WrapMode::Clamp => Some((x.clamp(0, w - 1) as usize, y.clamp(0, h - 1) as usize)),
            WrapMode::Repeat => Some((x.rem_euclid(w) as usize, y.rem_euclid(h) as usize)),
            WrapMode::OctahedralSphere => {
                // Reduce far-out coordinates first so the i32 conversion cannot overflow;
                // the mapping has period 2 * size in each axis.
                let (x, y) = (reduce(x, w), reduce(y, h));
                let q = wrap_equal_area_square(
                    IVec2::new(x as i32, y as i32),
                    IVec2::new(w as i32, h as i32),
                );
                Some((q.x as usize, q.y as usize))
            }
        }
    }

    /// Reads channel `c` of an in-range texel; missing data reads as 0.
    fn sample_at(&self, x: usize, y: usize, c: usize) -> f32 {
        let nc = self.channels as usize;
        let c = if nc == 1 && c < 3 {
            0
        } else if c >= nc {
            // Alpha of an image without alpha is opaque; other missing channels are 0.
            return if c == 3 { 1.0 } else { 0.0 };
        } else {
            c
        };
        let idx = (y * self.width as usize + x) * nc + c;
        self.pixels.get(idx).copied().unwrap_or(0.0)
    }

    /// Channel `c` of texel `(x, y)` after applying `wrap` (pbrt `GetChannel`). A 1-channel
    /// image answers its value for `c` = 0, 1, 2; `c = 3` of an image without alpha is 1.
    pub fn texel(&self, x: i64, y: i64, c: usize, wrap: WrapMode) -> f32 {
        match self.remap(x, y, wrap) {
            Some((x, y)) => self.sample_at(x, y, c),
            None => 0.0,
        }
    }

    /// RGB of texel `(x, y)` after applying `wrap` (alpha ignored, gray replicated).
    pub fn texel_rgb(&self, x: i64, y: i64, wrap: WrapMode) -> Vec3 {
        match self.remap(x, y, wrap) {
            Some((x, y)) => self.rgb_at(x, y),
            None => Vec3::ZERO,
        }
    }

    fn rgb_at(&self, x: usize, y: usize) -> Vec3 {
        let nc = self.channels as usize;
        let idx = (y * self.width as usize + x) * nc;
        if nc < 3 {
            Vec3::splat(self.pixels.get(idx).copied().unwrap_or(0.0))
        } else {
            match self.pixels.get(idx..idx + 3) {
                Some(s) => Vec3::new(s[0], s[1], s[2]),
                None => Vec3::ZERO,
            }
        }
    }

    /// RGB of an in-image texel; coordinates past the edge are clamped.
    pub fn rgb(&self, x: u32, y: u32) -> Vec3 {
        self.texel_rgb(x as i64, y as i64, WrapMode::Clamp)
    }

    /// Bilinear setup shared by the bilerp functions: base texel and fractional weights.
    fn bilerp_setup(&self, st: Vec2) -> Option<(i64, i64, f32, f32)> {
        if !st.is_finite() {
            return None;
        }
        let x = st.x * self.width as f32 - 0.5;
        let y = st.y * self.height as f32 - 0.5;
        let (xf, yf) = (x.floor(), y.floor());
        // `as i64` saturates for huge values; wrap modes handle any i64.
        Some((xf as i64, yf as i64, x - xf, y - yf))
    }

    /// Bilinearly filtered RGB at `st` (pbrt `Bilerp`); texel centres reproduce texel
    /// values exactly. Non-finite `st` gives black.
    pub fn bilerp_rgb(&self, st: Vec2, wrap: WrapMode) -> Vec3 {
        let Some((xi, yi, dx, dy)) = self.bilerp_setup(st) else {
            return Vec3::ZERO;
        };
        let v00 = self.texel_rgb(xi, yi, wrap);
        let v10 = self.texel_rgb(xi.saturating_add(1), yi, wrap);
        let v01 = self.texel_rgb(xi, yi.saturating_add(1), wrap);
        let v11 = self.texel_rgb(xi.saturating_add(1), yi.saturating_add(1), wrap);
        (1.0 - dx) * (1.0 - dy) * v00
            + dx * (1.0 - dy) * v10
            + (1.0 - dx) * dy * v01
            + dx * dy * v11
    }

    /// Bilinearly filtered channel `c` at `st` (pbrt `BilerpChannel`).
    pub fn bilerp_channel(&self, st: Vec2, c: usize, wrap: WrapMode) -> f32 {
        let Some((xi, yi, dx, dy)) = self.bilerp_setup(st) else {
            return 0.0;
        };
        let v00 = self.texel(xi, yi, c, wrap);
        let v10 = self.texel(xi.saturating_add(1), yi, c, wrap);
        let v01 = self.texel(xi, yi.saturating_add(1), c, wrap);
        let v11 = self.texel(xi.saturating_add(1), yi.saturating_add(1), c, wrap);
        (1.0 - dx) * (1.0 - dy) * v00
            + dx * (1.0 - dy) * v10
            + (1.0 - dx) * dy * v01
            + dx * dy * v11
    }

    fn nearest_coords(&self, st: Vec2) -> Option<(i64, i64)> {
        if !st.is_finite() {
            return None;
        }
        // Truncation toward zero, as pbrt's Point2i(p.x * res.x, ...).
        Some((
            (st.x * self.width as f32) as i64,
            (st.y * self.height as f32) as i64,
        ))
    }

    /// Nearest-texel RGB at `st` (pbrt `LookupNearest`): what pbrt-v4's
    /// `ImageInfiniteLight` uses for `Le` (with `OctahedralSphere`).
    pub fn lookup_nearest_rgb(&self, st: Vec2, wrap: WrapMode) -> Vec3 {
        match self.nearest_coords(st) {
            Some((x, y)) => self.texel_rgb(x, y, wrap),
            None => Vec3::ZERO,
        }
    }

    /// Nearest-texel channel `c` at `st` (pbrt `LookupNearestChannel`).
    pub fn lookup_nearest_channel(&self, st: Vec2, c: usize, wrap: WrapMode) -> f32 {
        match self.nearest_coords(st) {
            Some((x, y)) => self.texel(x, y, c, wrap),
            None => 0.0,
        }
    }

    /// Per-texel sampling weights (mean of R, G, B; alpha ignored), row-major — pbrt's
    /// `GetSamplingDistribution` for an RGB env map, ready for `PiecewiseConstant2D`.
    pub fn rgb_average_weights(&self) -> Vec<f32> {
        let mut out = Vec::with_capacity(self.width as usize * self.height as usize);
        for y in 0..self.height as usize {
            for x in 0..self.width as usize {
                let c = self.rgb_at(x, y);
                out.push((c.x + c.y + c.z) / 3.0);
            }
        }
        out
    }
}

/// Brings `v` into `[-n, 2n)` using the octahedral period `2n` (identity there).
fn reduce(v: i64, n: i64) -> i64 {
    if v < -n || v >= 2 * n {
        v.rem_euclid(2 * n)
    } else {
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 4x3 RGB image with texel (x, y) = (x, y, 10 x + y).
    fn ramp() -> Image {
        let mut px = Vec::new();
        for y in 0..3 {
            for x in 0..4 {
                px.extend_from_slice(&[x as f32, y as f32, (10 * x + y) as f32]);
            }
        }
        Image::new(4, 3, 3, px).unwrap()
    }

    fn approx(a: Vec3, b: Vec3) -> bool {
        (a - b).abs().max_element() <= 1e-5 * (1.0 + b.abs().max_element())
    }

    fn centre(img: &Image, x: u32, y: u32) -> Vec2 {
        Vec2::new(
            (x as f32 + 0.5) / img.width as f32,
            (y as f32 + 0.5) / img.height as f32,
        )
    }

    #[test]
    fn bilerp_at_centres_and_between() {
        let img = ramp();
        for wrap in [
            WrapMode::Repeat,
            WrapMode::Black,
            WrapMode::Clamp,
            WrapMode::OctahedralSphere,
        ] {
            for y in 0..3 {
                for x in 0..4 {
                    let st = centre(&img, x, y);
                    assert!(
                        approx(img.bilerp_rgb(st, wrap), img.rgb(x, y)),
                        "{wrap:?} {x} {y}"
                    );
                    assert!((img.bilerp_channel(st, 2, wrap) - img.rgb(x, y).z).abs() < 1e-4);
                    assert_eq!(img.lookup_nearest_rgb(st, wrap), img.rgb(x, y));
                }
            }
        }
        // Halfway between texels (1,1) and (2,1): x = 2/4 -> x*4 - 0.5 = 1.5.
        let v = img.bilerp_rgb(Vec2::new(0.5, 1.5 / 3.0), WrapMode::Clamp);
        assert!(approx(v, Vec3::new(1.5, 1.0, 16.0)), "{v}");
        // Quarter way in both: between (0,0),(1,0),(0,1),(1,1) at (0.25, 0.25).
        let st = Vec2::new(0.75 / 4.0, 0.75 / 3.0);
        let v = img.bilerp_rgb(st, WrapMode::Clamp);
        assert!(approx(v, Vec3::new(0.25, 0.25, 2.75)), "{v}");
        assert_eq!(
            img.bilerp_rgb(Vec2::new(f32::NAN, 0.5), WrapMode::Repeat),
            Vec3::ZERO
        );
        assert!(
            img.bilerp_rgb(Vec2::new(1e30, -1e30), WrapMode::Repeat)
                .is_finite()
        );
    }

    #[test]
    fn wrap_modes_out_of_range() {
        let img = ramp();
        let t = |x, y, w| img.texel_rgb(x, y, w);
        // Repeat: modulo.
        assert_eq!(t(-1, 0, WrapMode::Repeat), img.rgb(3, 0));
        assert_eq!(t(4, -1, WrapMode::Repeat), img.rgb(0, 2));
        assert_eq!(t(9, 7, WrapMode::Repeat), img.rgb(1, 1));
        // Clamp.
        assert_eq!(t(-5, 1, WrapMode::Clamp), img.rgb(0, 1));
        assert_eq!(t(6, 9, WrapMode::Clamp), img.rgb(3, 2));
        // Black.
        assert_eq!(t(-1, 1, WrapMode::Black), Vec3::ZERO);
        assert_eq!(t(1, 3, WrapMode::Black), Vec3::ZERO);
        assert_eq!(img.texel(4, 0, 0, WrapMode::Black), 0.0);
        assert_eq!(img.texel(3, 0, 2, WrapMode::Black), 30.0);
        // Bilerp at the border: Black fades to 0, Clamp keeps the edge, Repeat blends the
        // opposite edge (st.x = 0 -> halfway between texel -1 and 0).
        let st = Vec2::new(0.0, 0.5 / 3.0);
        assert!(approx(
            img.bilerp_rgb(st, WrapMode::Black),
            0.5 * img.rgb(0, 0)
        ));
        assert!(approx(img.bilerp_rgb(st, WrapMode::Clamp), img.rgb(0, 0)));
        let r = img.bilerp_rgb(st, WrapMode::Repeat);
        assert!(approx(r, 0.5 * (img.rgb(0, 0) + img.rgb(3, 0))), "{r}");
        // Black at a corner: only one of the four texels is inside.
        let v = img.bilerp_rgb(Vec2::new(1.0, 1.0), WrapMode::Black);
        assert!(approx(v, 0.25 * img.rgb(3, 2)), "{v}");
        // OctahedralSphere (pbrt RemapPixelCoords): x<0 -> (-x, h-1-y); x>=w -> (2w-1-x, h-1-y);
        // y<0 -> (w-1-x, -y); y>=h -> (w-1-x, 2h-1-y).
        assert_eq!(t(-1, 0, WrapMode::OctahedralSphere), img.rgb(1, 2));
        assert_eq!(t(4, 0, WrapMode::OctahedralSphere), img.rgb(3, 2));
        assert_eq!(t(1, -1, WrapMode::OctahedralSphere), img.rgb(2, 1));
        assert_eq!(t(1, 3, WrapMode::OctahedralSphere), img.rgb(2, 2));
        assert!(t(i64::MAX, i64::MIN, WrapMode::OctahedralSphere).is_finite());
        assert!(t(i64::MIN, i64::MAX, WrapMode::Repeat).is_finite());
        // Nearest at st = 1 lands on index w -> mirrored by the wrap, like pbrt.
        assert_eq!(
            img.lookup_nearest_rgb(Vec2::new(1.0, 0.0), WrapMode::OctahedralSphere),
            img.rgb(3, 2)
        );
        assert_eq!(
            img.lookup_nearest_rgb(Vec2::new(1.0, 0.0), WrapMode::Clamp),
            img.rgb(3, 0)
        );
        assert_eq!(
            WrapMode::parse("octahedralsphere"),
            Some(WrapMode::OctahedralSphere)
        );
        assert_eq!(WrapMode::parse("mirror"), None);
    }

    #[test]
    fn channel_semantics() {
        let gray = Image::new(2, 1, 1, vec![0.25, 0.75]).unwrap();
        assert_eq!(gray.rgb(1, 0), Vec3::splat(0.75));
        assert_eq!(gray.texel(1, 0, 2, WrapMode::Clamp), 0.75);
        assert_eq!(gray.texel(1, 0, 3, WrapMode::Clamp), 1.0);
        assert_eq!(
            gray.bilerp_rgb(Vec2::new(0.5, 0.5), WrapMode::Clamp),
            Vec3::splat(0.5)
        );
        let rgba = Image::new(1, 1, 4, vec![0.1, 0.2, 0.3, 0.4]).unwrap();
        assert_eq!(rgba.rgb(0, 0), Vec3::new(0.1, 0.2, 0.3));
        assert_eq!(rgba.texel(0, 0, 3, WrapMode::Repeat), 0.4);
        assert!((rgba.bilerp_channel(Vec2::new(0.9, 0.1), 3, WrapMode::Repeat) - 0.4).abs() < 1e-6);
        assert_eq!(rgba.rgb_average_weights(), vec![0.2]);
        // A malformed hand-built image must not panic.
        let broken = Image {
            width: 3,
            height: 3,
            channels: 3,
            pixels: vec![1.0; 5],
        };
        assert_eq!(broken.rgb(2, 2), Vec3::ZERO);
        let empty = Image {
            width: 0,
            height: 0,
            channels: 3,
            pixels: vec![],
        };
        assert_eq!(
            empty.bilerp_rgb(Vec2::splat(0.5), WrapMode::Repeat),
            Vec3::ZERO
        );
    }
}
