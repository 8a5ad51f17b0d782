//! What a worker needs to shade hits and generate camera rays, rebuilt from the manifest:
//! camera, film, settings, materials and lights, and which materials it can evaluate with
//! the images it holds.

use super::DistError;
use super::treelet::SceneIndex;
use crate::camera::PerspectiveCamera;
use crate::imageio::Image;
use crate::integrator::Shading;
use crate::light::{Light, LightSampler};
use crate::material::Material;
use crate::prepared::spec::{LightSpec, Manifest, Resolver, film_from_spec};
use crate::prepared::write::{TexTables, material_images};
use crate::scene::{FilmSettings, RenderSettings};
use std::collections::BTreeSet;
use std::sync::Arc;

/// The images the lights use: every shading site needs them (next-event estimation
/// samples environment maps by their pixels), so every shading worker holds them.
pub fn light_images(m: &Manifest) -> BTreeSet<u32> {
    m.lights
        .iter()
        .filter_map(|l| match l {
            LightSpec::ImageInfinite { image, .. } => Some(*image),
            LightSpec::Area { image, .. } => *image,
            _ => None,
        })
        .collect()
}

/// The images each material reads.
pub fn material_image_sets(m: &Manifest) -> Vec<BTreeSet<u32>> {
    let t = TexTables {
        float_textures: &m.float_textures,
        color_textures: &m.color_textures,
    };
    (0..m.materials.len() as u32)
        .map(|i| {
            let mut s = BTreeSet::new();
            material_images(&m.materials, &t, i, &mut s, 0);
            s
        })
        .collect()
}

/// Shading state of one worker.
pub struct ShadingData {
    /// The camera.
    pub camera: PerspectiveCamera,
    /// The film.
    pub film: FilmSettings,
    /// Depth, seed and the rest.
    pub settings: RenderSettings,
    /// Materials (those not resident refer to image placeholders and are never used).
    pub materials: Vec<Material>,
    /// Lights.
    pub lights: Vec<Light>,
    /// Light selection.
    pub light_sampler: LightSampler,
    /// Lights at infinity.
    pub infinite_lights: Vec<u32>,
    resident: Vec<bool>,
}

impl ShadingData {
    /// Rebuild from `m` with `images` (same order as `m.images`; those not in
    /// `resident_images` have no pixels).
    pub fn new(
        m: &Manifest,
        idx: &SceneIndex,
        images: &[Arc<Image>],
        resident_images: &dyn Fn(u32) -> bool,
    ) -> Result<ShadingData, DistError> {
        let mut res = Resolver::new(m, images);
        let spec = |e: crate::prepared::spec::SpecError| DistError::Manifest(e.0);
        let materials = res.materials().map_err(spec)?;
        let lights = res.lights().map_err(spec)?;
        let resident = material_image_sets(m)
            .iter()
            .map(|s| s.iter().all(|&i| resident_images(i)))
            .collect();
        // As the single-process loader: the light sampler is sized by the world's sphere.
        let (_, radius) = idx.bounds.bounding_sphere();
        let light_sampler = LightSampler::new(&lights, radius.max(1e-3));
        let infinite_lights = lights
            .iter()
            .enumerate()
            .filter(|(_, l)| l.is_infinite())
            .map(|(i, _)| i as u32)
            .collect();
        Ok(ShadingData {
            camera: m.camera.camera(),
            film: film_from_spec(&m.film),
            settings: m.settings.clone(),
            materials,
            lights,
            light_sampler,
            infinite_lights,
            resident,
        })
    }

    /// Whether material `m` can be evaluated here.
    pub fn resident(&self, m: u32) -> bool {
        self.resident.get(m as usize).copied().unwrap_or(false)
    }

    /// The shading view the integrator takes.
    pub fn shading(&self) -> Shading<'_> {
        Shading {
            materials: &self.materials,
            lights: &self.lights,
            light_sampler: &self.light_sampler,
            infinite_lights: &self.infinite_lights,
            settings: &self.settings,
        }
    }
}
