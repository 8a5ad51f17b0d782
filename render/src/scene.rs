//! A scene ready to render: camera, film, sampling settings, geometry, materials and
//! lights, built from a pbrt-v4 file by [`crate::builder`].

use crate::builder::Overrides;
use crate::camera::{CameraSpec, PerspectiveCamera};
use crate::film::{Filter, PixelBounds};
use crate::light::{Light, LightSampler};
use crate::material::Material;
use crate::world::World;
use glam::{UVec2, Vec3};

/// Film settings.
#[derive(Clone, Debug)]
pub struct FilmSettings {
    /// Full image resolution.
    pub resolution: UVec2,
    /// The pixels rendered (crop window).
    pub bounds: PixelBounds,
    /// Pixel reconstruction filter.
    pub filter: Filter,
    /// Exposure multiplier (pbrt's exposure time × ISO / 100).
    pub imaging_ratio: f32,
    /// Samples whose largest channel exceeds this are scaled down to it.
    pub max_component: f32,
    /// Output file name from the scene (`Film "string filename"`).
    pub filename: String,
    /// The crop window as fractions `[x0, x1, y0, y1]`, if one was given.
    pub crop: Option<[f32; 4]>,
}

impl FilmSettings {
    /// Change the resolution, keeping the crop window (or the full frame) in proportion.
    pub fn set_resolution(&mut self, res: UVec2) {
        let was_full = self.bounds == PixelBounds::full(self.resolution);
        self.bounds = match self.crop {
            Some(c) => PixelBounds::from_crop(res, c),
            None if was_full => PixelBounds::full(res),
            None => PixelBounds {
                min: self.bounds.min.min(res),
                max: self.bounds.max.min(res),
            },
        };
        self.resolution = res;
    }
}

/// Sampling and integration settings.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct RenderSettings {
    /// Samples per pixel.
    pub spp: u32,
    /// Maximum number of bounces.
    pub max_depth: u32,
    /// Roughen near-specular surfaces after the first diffuse bounce (pbrt's
    /// `regularize`).
    pub regularize: bool,
    /// Seed of the sample generator.
    pub seed: u64,
}

/// Everything needed to render.
pub struct Scene {
    /// The camera.
    pub camera: PerspectiveCamera,
    /// What the camera was made from.
    pub camera_spec: CameraSpec,
    /// The film.
    pub film: FilmSettings,
    /// Sampling settings.
    pub settings: RenderSettings,
    /// Geometry.
    pub world: World,
    /// Materials, indexed by the primitives' material ids.
    pub materials: Vec<Material>,
    /// Lights.
    pub lights: Vec<Light>,
    /// Chooses lights for next-event estimation.
    pub light_sampler: LightSampler,
    /// Indices of the lights at infinity.
    pub infinite_lights: Vec<u32>,
    /// Centre of the scene's bounding sphere.
    pub center: Vec3,
    /// Radius of the scene's bounding sphere.
    pub radius: f32,
}

impl Scene {
    /// Apply command-line overrides (the same code for scene files and prepared scenes,
    /// so both give the same image).
    pub fn apply_overrides(&mut self, ov: &Overrides) {
        if let Some(spp) = ov.spp {
            self.settings.spp = spp;
        }
        if let Some(d) = ov.max_depth {
            self.settings.max_depth = d;
        }
        if let Some(s) = ov.seed {
            self.settings.seed = s;
        }
        if let Some(res) = ov.resolution {
            self.film.set_resolution(res);
            self.camera_spec.params.resolution = res;
            self.camera = self.camera_spec.camera();
        }
    }
}
