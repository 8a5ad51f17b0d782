//! The manifest of a prepared scene (`manifest.json`) and the conversions between the
//! renderer's scene description (materials, textures, lights, camera, film) and it.
//! Textures and images become tables referenced by index, so shared sub-textures stay
//! shared and images are stored once, in blobs.

use crate::film::{Filter, FilterKind, PixelBounds};
use crate::geometry::Bounds;
use crate::geometry::bilinear::BilinearPatch;
use crate::geometry::mesh::Tri;
use crate::geometry::quadric::Quadric;
use crate::imageio::{Image, WrapMode};
use crate::light::{AreaGeom, EnvMap, Light, LightKind};
use crate::material::{Coating, ConductorSpec, Material, MaterialKind, Roughness};
use crate::scene::{FilmSettings, RenderSettings};
use crate::texture::{Checks, ColorTex, FloatTex, ImageLookup, Mapping, Tex, TexValue};
use glam::{Mat3, Mat4, Vec3};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::sync::Arc;

/// The manifest's name in a prepared scene's store (next to its blobs).
pub const MANIFEST: &str = "manifest.json";

/// The xxh3-64 of a manifest's bytes, as jobs name the scene they render (16 hex
/// digits): a worker pointed at another scene's store refuses it.
pub fn manifest_hash(bytes: &[u8]) -> String {
    format!("{:016x}", xxhash_rust::xxh3::xxh3_64(bytes))
}

/// The `format` string of every manifest.
pub const MANIFEST_FORMAT: &str = "rayfarm-prepared-scene";
/// The manifest version this code writes and reads.
pub const MANIFEST_VERSION: u32 = 1;

/// A prepared scene's table of contents.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Manifest {
    /// [`MANIFEST_FORMAT`].
    pub format: String,
    /// [`MANIFEST_VERSION`].
    pub version: u32,
    /// The scene file it was prepared from.
    pub source: String,
    /// The treelet byte budget it was cut with.
    pub treelet_bytes: u64,
    /// Camera.
    pub camera: crate::camera::CameraSpec,
    /// Film.
    pub film: FilmSpec,
    /// Sampling settings.
    pub settings: RenderSettings,
    /// Float textures; materials and other textures refer to them by index.
    pub float_textures: Vec<TexSpec<f32>>,
    /// Colour textures, likewise.
    pub color_textures: Vec<TexSpec<Vec3>>,
    /// Materials, indexed by the geometry's material ids.
    pub materials: Vec<MaterialSpec>,
    /// Lights (area lights carry their own geometry).
    pub lights: Vec<LightSpec>,
    /// Images and where their pixels are.
    pub images: Vec<ImageSpec>,
    /// Bottom-level BVHs.
    pub blases: Vec<BlasSpec>,
    /// Instances of BLASes (the top level).
    pub instances: Vec<InstanceSpec>,
    /// Treelet blobs.
    pub treelets: Vec<TreeletSpec>,
    /// Texture partition blobs.
    pub texture_partitions: Vec<PartitionSpec>,
    /// The treelet holding the top level, where camera rays start.
    pub root_treelet: u32,
    /// Expected number of treelet boundaries a ray crosses (from surface areas).
    pub expected_crossings_per_ray: f64,
}

/// Film settings as stored.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FilmSpec {
    /// Full resolution.
    pub resolution: glam::UVec2,
    /// Crop window.
    pub bounds: PixelBounds,
    /// Pixel filter.
    pub filter: FilterKind,
    /// Exposure multiplier.
    pub imaging_ratio: f32,
    /// Sample clamp (none: unlimited; JSON has no infinity).
    pub max_component: Option<f32>,
    /// Output name from the scene.
    pub filename: String,
    /// Crop window fractions, if given.
    pub crop: Option<[f32; 4]>,
}

/// A texture, with sub-textures and images by index.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub enum TexSpec<T> {
    /// A constant.
    Constant(T),
    /// An image lookup.
    Image {
        /// Image index.
        image: u32,
        /// Coordinates.
        mapping: Mapping,
        /// Wrap mode.
        wrap: WrapMode,
        /// Multiplier.
        scale: f32,
        /// 1 − value.
        invert: bool,
        /// Nearest texel.
        point: bool,
    },
    /// tex × float texture.
    Scale(u32, u32),
    /// Mix by a float texture.
    Mix(u32, u32, u32),
    /// Mix by the normal's direction.
    DirectionMix(u32, u32, Vec3),
    /// Checks of two textures.
    Checkerboard(Checks, u32, u32),
    /// Bilinear over four values.
    Bilerp(Mapping, [T; 4]),
}

/// Roughness textures.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RoughSpec {
    /// u roughness (float texture).
    pub u: u32,
    /// v roughness (float texture).
    pub v: u32,
    /// sqrt remapping.
    pub remap: bool,
}

/// Conductor constants.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub enum ConductorSpecS {
    /// eta and k colour textures.
    EtaK(u32, u32),
    /// Reflectance colour texture.
    Reflectance(u32),
}

/// Coating parameters.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CoatingSpec {
    /// Interface roughness.
    pub roughness: RoughSpec,
    /// Interface index.
    pub eta: f32,
    /// Thickness (float texture).
    pub thickness: u32,
    /// Albedo (colour texture).
    pub albedo: u32,
    /// g (float texture).
    pub g: u32,
    /// Walk depth.
    pub max_depth: u32,
    /// Walks per evaluation.
    pub n_samples: u32,
}

/// A material kind with texture indices.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub enum MaterialKindSpec {
    /// Diffuse (reflectance texture).
    Diffuse(u32),
    /// Conductor.
    Conductor(ConductorSpecS, RoughSpec),
    /// Dielectric.
    Dielectric(f32, RoughSpec),
    /// Thin dielectric.
    ThinDielectric(f32),
    /// Diffuse transmission (reflectance, transmittance).
    DiffuseTransmission(u32, u32),
    /// Coated diffuse.
    CoatedDiffuse(u32, CoatingSpec),
    /// Coated conductor.
    CoatedConductor(ConductorSpecS, RoughSpec, CoatingSpec),
    /// Mix of two materials by a float texture.
    Mix([u32; 2], u32),
    /// No surface.
    Interface,
}

/// A material.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct MaterialSpec {
    /// Scattering model.
    pub kind: MaterialKindSpec,
    /// Bump map (float texture).
    pub displacement: Option<u32>,
    /// Normal map (image).
    pub normal_map: Option<u32>,
}

/// A light.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub enum LightSpec {
    /// Point light.
    Point {
        /// Position.
        p: Vec3,
        /// Intensity.
        i: Vec3,
    },
    /// Spotlight.
    Spot {
        /// Position.
        p: Vec3,
        /// Light frame.
        light_from_world: Mat3,
        /// Intensity.
        i: Vec3,
        /// Falloff start cosine.
        cos_start: f32,
        /// Cone cosine.
        cos_end: f32,
    },
    /// Directional light.
    Distant {
        /// Direction towards the light.
        w: Vec3,
        /// Radiance.
        l: Vec3,
    },
    /// Constant environment.
    UniformInfinite {
        /// Radiance.
        l: Vec3,
    },
    /// Environment map.
    ImageInfinite {
        /// Image index.
        image: u32,
        /// Multiplier.
        scale: f32,
        /// Rotation.
        world_from_light: Mat3,
    },
    /// Area light.
    Area {
        /// Emitting shape.
        shape: AreaGeomSpec,
        /// Radiance.
        l: Vec3,
        /// Both sides emit.
        two_sided: bool,
        /// Emission image.
        image: Option<u32>,
    },
}

/// An area light's shape.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub enum AreaGeomSpec {
    /// Triangle.
    Triangle(Tri),
    /// Quadric.
    Quadric(Quadric),
    /// Bilinear patch.
    Patch(BilinearPatch),
}

/// An image and where its pixels are stored.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ImageSpec {
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
    /// Channels (1, 3 or 4).
    pub channels: u32,
    /// Treelets holding a copy (small images used by their materials).
    pub copied_into: Vec<u32>,
    /// Tiles in texture partitions (larger images, and those lights use).
    pub tiles: Vec<TileSpec>,
}

/// A band of rows of an image in a texture partition.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TileSpec {
    /// Partition id.
    pub partition: u32,
    /// First row.
    pub y: u32,
    /// Rows.
    pub rows: u32,
}

/// A bottom-level BVH.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct BlasSpec {
    /// What it is ("world", "world (alpha)" or the object's name).
    pub name: String,
    /// Treelet holding its root.
    pub root_treelet: u32,
    /// Nodes in its BVH.
    pub nodes: u32,
    /// Triangle blocks in its BVH.
    pub blocks: u32,
    /// Triangles.
    pub triangles: u64,
    /// Analytic shapes.
    pub analytic: u32,
    /// Bounds (object space).
    pub bounds: [Vec3; 2],
    /// Copied whole into the root treelet (small instanced object).
    pub copied: bool,
    /// Index of its root node in the renumbered node array (`u32::MAX`: no triangles).
    pub root_node: u32,
    /// Largest absolute vertex coordinate (box-test padding of partial traversals).
    pub abs_max: f32,
    /// Traversal stack entries its BVH may need.
    pub stack_need: u32,
}

/// A placed BLAS.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct InstanceSpec {
    /// BLAS index.
    pub blas: u32,
    /// Object to world.
    pub world_from_object: Mat4,
}

/// A treelet blob.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TreeletSpec {
    /// Treelet id.
    pub id: u32,
    /// Blob name (content hash).
    pub blob: String,
    /// Blob size.
    pub bytes: u64,
    /// Bounds of its geometry (in the space of each part's BLAS; union).
    pub bounds: [Vec3; 2],
    /// Nodes.
    pub nodes: u64,
    /// Triangles.
    pub triangles: u64,
    /// Its parts: which BLAS, which nodes and blocks.
    pub parts: Vec<PartSpec>,
    /// Names of instanced objects copied whole into it.
    pub instances_copied: Vec<String>,
}

/// A part of a treelet: a range of one BLAS's (renumbered) nodes and blocks.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PartSpec {
    /// BLAS index.
    pub blas: u32,
    /// First node.
    pub node_begin: u32,
    /// Node count.
    pub nodes: u32,
    /// First block.
    pub block_begin: u32,
    /// Block count.
    pub blocks: u32,
    /// Triangles.
    pub triangles: u64,
}

/// A texture partition blob.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PartitionSpec {
    /// Partition id.
    pub id: u32,
    /// Blob name.
    pub blob: String,
    /// Blob size.
    pub bytes: u64,
    /// Images with tiles in it.
    pub images: Vec<u32>,
}

impl From<&Bounds> for [Vec3; 2] {
    fn from(b: &Bounds) -> [Vec3; 2] {
        [b.min, b.max]
    }
}

/// Builds the texture, material and image tables from the scene's objects.
#[derive(Default)]
pub struct SpecTables {
    /// Float textures.
    pub float_textures: Vec<TexSpec<f32>>,
    /// Colour textures.
    pub color_textures: Vec<TexSpec<Vec3>>,
    /// Images (pixels kept here until they are written to blobs).
    pub images: Vec<Arc<Image>>,
    float_ids: HashMap<usize, u32>,
    color_ids: HashMap<usize, u32>,
    image_ids: HashMap<usize, u32>,
    /// Images used by lights (stored in texture partitions).
    pub light_images: Vec<u32>,
}

/// Which table a texture value type lives in (floats or colours).
pub trait TexTable<T> {
    /// The table and its dedup index.
    fn table(t: &mut SpecTables) -> (&mut Vec<TexSpec<T>>, &mut HashMap<usize, u32>);
}
impl TexTable<f32> for f32 {
    fn table(t: &mut SpecTables) -> (&mut Vec<TexSpec<f32>>, &mut HashMap<usize, u32>) {
        (&mut t.float_textures, &mut t.float_ids)
    }
}
impl TexTable<Vec3> for Vec3 {
    fn table(t: &mut SpecTables) -> (&mut Vec<TexSpec<Vec3>>, &mut HashMap<usize, u32>) {
        (&mut t.color_textures, &mut t.color_ids)
    }
}

impl SpecTables {
    /// Index of an image (added on first use).
    pub fn image(&mut self, img: &Arc<Image>) -> u32 {
        let key = Arc::as_ptr(img) as usize;
        if let Some(&i) = self.image_ids.get(&key) {
            return i;
        }
        let i = self.images.len() as u32;
        self.images.push(img.clone());
        self.image_ids.insert(key, i);
        i
    }

    /// Index of a texture (and, first, of everything it uses).
    pub fn tex<T: TexValue + TexTable<T> + Clone>(&mut self, t: &Arc<Tex<T>>) -> u32 {
        let key = Arc::as_ptr(t) as usize;
        if let Some(&i) = T::table(self).1.get(&key) {
            return i;
        }
        let spec = match &**t {
            Tex::Constant(v) => TexSpec::Constant(*v),
            Tex::Image(i) => TexSpec::Image {
                image: self.image(&i.image),
                mapping: i.mapping.clone(),
                wrap: i.wrap,
                scale: i.scale,
                invert: i.invert,
                point: i.point,
            },
            Tex::Scale(a, s) => TexSpec::Scale(self.tex(a), self.tex(s)),
            Tex::Mix(a, b, m) => TexSpec::Mix(self.tex(a), self.tex(b), self.tex(m)),
            Tex::DirectionMix(a, b, d) => TexSpec::DirectionMix(self.tex(a), self.tex(b), *d),
            Tex::Checkerboard(c, a, b) => {
                TexSpec::Checkerboard(c.clone(), self.tex(a), self.tex(b))
            }
            Tex::Bilerp(m, v) => TexSpec::Bilerp(m.clone(), *v),
        };
        let (table, ids) = T::table(self);
        let i = table.len() as u32;
        table.push(spec);
        ids.insert(key, i);
        i
    }

    fn rough(&mut self, r: &Roughness) -> RoughSpec {
        RoughSpec {
            u: self.tex(&r.u),
            v: self.tex(&r.v),
            remap: r.remap,
        }
    }

    fn conductor(&mut self, c: &ConductorSpec) -> ConductorSpecS {
        match c {
            ConductorSpec::EtaK(e, k) => ConductorSpecS::EtaK(self.tex(e), self.tex(k)),
            ConductorSpec::Reflectance(r) => ConductorSpecS::Reflectance(self.tex(r)),
        }
    }

    fn coating(&mut self, c: &Coating) -> CoatingSpec {
        CoatingSpec {
            roughness: self.rough(&c.roughness),
            eta: c.eta,
            thickness: self.tex(&c.thickness),
            albedo: self.tex(&c.albedo),
            g: self.tex(&c.g),
            max_depth: c.max_depth,
            n_samples: c.n_samples,
        }
    }

    /// A material's spec.
    pub fn material(&mut self, m: &Material) -> MaterialSpec {
        let kind = match &m.kind {
            MaterialKind::Diffuse(r) => MaterialKindSpec::Diffuse(self.tex(r)),
            MaterialKind::Conductor(c, r) => {
                MaterialKindSpec::Conductor(self.conductor(c), self.rough(r))
            }
            MaterialKind::Dielectric(e, r) => MaterialKindSpec::Dielectric(*e, self.rough(r)),
            MaterialKind::ThinDielectric(e) => MaterialKindSpec::ThinDielectric(*e),
            MaterialKind::DiffuseTransmission(r, t) => {
                MaterialKindSpec::DiffuseTransmission(self.tex(r), self.tex(t))
            }
            MaterialKind::CoatedDiffuse(r, c) => {
                MaterialKindSpec::CoatedDiffuse(self.tex(r), self.coating(c))
            }
            MaterialKind::CoatedConductor(s, r, c) => {
                MaterialKindSpec::CoatedConductor(self.conductor(s), self.rough(r), self.coating(c))
            }
            MaterialKind::Mix(ids, a) => MaterialKindSpec::Mix(*ids, self.tex(a)),
            MaterialKind::Interface => MaterialKindSpec::Interface,
        };
        MaterialSpec {
            kind,
            displacement: m.displacement.as_ref().map(|d| self.tex(d)),
            normal_map: m.normal_map.as_ref().map(|i| self.image(i)),
        }
    }

    /// A light's spec.
    pub fn light(&mut self, l: &Light) -> LightSpec {
        match &l.kind {
            LightKind::Point { p, i } => LightSpec::Point { p: *p, i: *i },
            LightKind::Spot {
                p,
                light_from_world,
                i,
                cos_start,
                cos_end,
            } => LightSpec::Spot {
                p: *p,
                light_from_world: *light_from_world,
                i: *i,
                cos_start: *cos_start,
                cos_end: *cos_end,
            },
            LightKind::Distant { w, l } => LightSpec::Distant { w: *w, l: *l },
            LightKind::UniformInfinite { l } => LightSpec::UniformInfinite { l: *l },
            LightKind::ImageInfinite(e) => {
                let image = self.image(&e.image);
                self.light_images.push(image);
                LightSpec::ImageInfinite {
                    image,
                    scale: e.scale,
                    world_from_light: e.world_from_light,
                }
            }
            LightKind::Area {
                shape,
                l,
                two_sided,
                image,
            } => {
                let image = image.as_ref().map(|i| {
                    let id = self.image(i);
                    self.light_images.push(id);
                    id
                });
                LightSpec::Area {
                    shape: match shape {
                        AreaGeom::Triangle(t) => AreaGeomSpec::Triangle(*t),
                        AreaGeom::Quadric(q) => AreaGeomSpec::Quadric((**q).clone()),
                        AreaGeom::Patch(p) => AreaGeomSpec::Patch((**p).clone()),
                    },
                    l: *l,
                    two_sided: *two_sided,
                    image,
                }
            }
        }
    }
}

/// A film's spec.
pub fn film_spec(f: &FilmSettings) -> FilmSpec {
    FilmSpec {
        resolution: f.resolution,
        bounds: f.bounds,
        filter: f.filter.kind().clone(),
        imaging_ratio: f.imaging_ratio,
        max_component: f.max_component.is_finite().then_some(f.max_component),
        filename: f.filename.clone(),
        crop: f.crop,
    }
}

/// Why a manifest cannot be turned back into a scene.
#[derive(Debug, thiserror::Error)]
#[error("manifest: {0}")]
pub struct SpecError(pub String);

/// A texture value type a [`Resolver`] rebuilds textures of (floats or colours): its
/// table in the manifest and its cache in the resolver.
trait ResolveTex: Copy {
    /// The table's name in messages.
    const KIND: &'static str;
    /// The manifest's table of textures of this type.
    fn table(m: &Manifest) -> &[TexSpec<Self>];
    /// The resolver's textures of this type built so far.
    fn cache<'r>(r: &'r mut Resolver<'_>) -> &'r mut [Option<Arc<Tex<Self>>>];
}

impl ResolveTex for f32 {
    const KIND: &'static str = "float";
    fn table(m: &Manifest) -> &[TexSpec<f32>] {
        &m.float_textures
    }
    fn cache<'r>(r: &'r mut Resolver<'_>) -> &'r mut [Option<Arc<Tex<f32>>>] {
        &mut r.floats
    }
}

impl ResolveTex for Vec3 {
    const KIND: &'static str = "colour";
    fn table(m: &Manifest) -> &[TexSpec<Vec3>] {
        &m.color_textures
    }
    fn cache<'r>(r: &'r mut Resolver<'_>) -> &'r mut [Option<Arc<Tex<Vec3>>>] {
        &mut r.colors
    }
}

/// Rebuilds runtime textures, materials and lights from a manifest's tables.
pub struct Resolver<'a> {
    m: &'a Manifest,
    images: &'a [Arc<Image>],
    floats: Vec<Option<Arc<FloatTex>>>,
    colors: Vec<Option<Arc<ColorTex>>>,
}

impl<'a> Resolver<'a> {
    /// A resolver over `m`, with the images already loaded (same order as `m.images`).
    pub fn new(m: &'a Manifest, images: &'a [Arc<Image>]) -> Resolver<'a> {
        Resolver {
            m,
            images,
            floats: vec![None; m.float_textures.len()],
            colors: vec![None; m.color_textures.len()],
        }
    }

    fn image(&self, i: u32) -> Result<Arc<Image>, SpecError> {
        self.images
            .get(i as usize)
            .cloned()
            .ok_or_else(|| SpecError(format!("image {i} does not exist")))
    }

    #[allow(clippy::too_many_arguments)]
    fn lookup(
        &self,
        image: u32,
        mapping: &Mapping,
        wrap: WrapMode,
        scale: f32,
        invert: bool,
        point: bool,
    ) -> Result<ImageLookup, SpecError> {
        Ok(ImageLookup {
            image: self.image(image)?,
            mapping: mapping.clone(),
            wrap,
            scale,
            invert,
            point,
        })
    }

    /// The float texture `i`. Textures only refer to textures listed before them, so
    /// the recursion is bounded by the table (cycles are rejected).
    pub fn float(&mut self, i: u32) -> Result<Arc<FloatTex>, SpecError> {
        self.texture::<f32>(i, 0)
    }

    /// The colour texture `i`.
    pub fn color(&mut self, i: u32) -> Result<Arc<ColorTex>, SpecError> {
        self.texture::<Vec3>(i, 0)
    }

    /// The texture `i` of `T`'s table (float or colour), built once and then shared;
    /// `depth` counts the textures above it, which catches cycles. Amounts and scales
    /// are float textures whatever `T` is.
    fn texture<T: ResolveTex>(&mut self, i: u32, depth: usize) -> Result<Arc<Tex<T>>, SpecError> {
        if let Some(Some(t)) = T::cache(self).get(i as usize) {
            return Ok(t.clone());
        }
        if depth > self.m.float_textures.len() + self.m.color_textures.len() {
            return Err(SpecError(format!(
                "{} texture {i} refers to itself",
                T::KIND
            )));
        }
        let spec = T::table(self.m)
            .get(i as usize)
            .ok_or_else(|| SpecError(format!("{} texture {i} does not exist", T::KIND)))?;
        let d = depth + 1;
        let t = match spec {
            TexSpec::Constant(v) => Tex::Constant(*v),
            TexSpec::Image {
                image,
                mapping,
                wrap,
                scale,
                invert,
                point,
            } => Tex::Image(self.lookup(*image, mapping, *wrap, *scale, *invert, *point)?),
            TexSpec::Scale(a, s) => {
                Tex::Scale(self.texture::<T>(*a, d)?, self.texture::<f32>(*s, d)?)
            }
            TexSpec::Mix(a, b, m) => Tex::Mix(
                self.texture::<T>(*a, d)?,
                self.texture::<T>(*b, d)?,
                self.texture::<f32>(*m, d)?,
            ),
            TexSpec::DirectionMix(a, b, v) => {
                Tex::DirectionMix(self.texture::<T>(*a, d)?, self.texture::<T>(*b, d)?, *v)
            }
            TexSpec::Checkerboard(c, a, b) => Tex::Checkerboard(
                c.clone(),
                self.texture::<T>(*a, d)?,
                self.texture::<T>(*b, d)?,
            ),
            TexSpec::Bilerp(m, v) => Tex::Bilerp(m.clone(), *v),
        };
        let t = Arc::new(t);
        T::cache(self)[i as usize] = Some(t.clone());
        Ok(t)
    }

    fn rough(&mut self, r: &RoughSpec) -> Result<Roughness, SpecError> {
        Ok(Roughness {
            u: self.float(r.u)?,
            v: self.float(r.v)?,
            remap: r.remap,
        })
    }

    fn conductor(&mut self, c: &ConductorSpecS) -> Result<ConductorSpec, SpecError> {
        Ok(match c {
            ConductorSpecS::EtaK(e, k) => ConductorSpec::EtaK(self.color(*e)?, self.color(*k)?),
            ConductorSpecS::Reflectance(r) => ConductorSpec::Reflectance(self.color(*r)?),
        })
    }

    fn coating(&mut self, c: &CoatingSpec) -> Result<Coating, SpecError> {
        Ok(Coating {
            roughness: self.rough(&c.roughness)?,
            eta: c.eta,
            thickness: self.float(c.thickness)?,
            albedo: self.color(c.albedo)?,
            g: self.float(c.g)?,
            max_depth: c.max_depth.max(1),
            n_samples: c.n_samples.max(1),
        })
    }

    /// All materials.
    pub fn materials(&mut self) -> Result<Vec<Material>, SpecError> {
        let n = self.m.materials.len() as u32;
        let mut out = Vec::with_capacity(n as usize);
        for spec in &self.m.materials {
            let kind = match &spec.kind {
                MaterialKindSpec::Diffuse(r) => MaterialKind::Diffuse(self.color(*r)?),
                MaterialKindSpec::Conductor(c, r) => {
                    MaterialKind::Conductor(self.conductor(c)?, self.rough(r)?)
                }
                MaterialKindSpec::Dielectric(e, r) => MaterialKind::Dielectric(*e, self.rough(r)?),
                MaterialKindSpec::ThinDielectric(e) => MaterialKind::ThinDielectric(*e),
                MaterialKindSpec::DiffuseTransmission(r, t) => {
                    MaterialKind::DiffuseTransmission(self.color(*r)?, self.color(*t)?)
                }
                MaterialKindSpec::CoatedDiffuse(r, c) => {
                    MaterialKind::CoatedDiffuse(self.color(*r)?, self.coating(c)?)
                }
                MaterialKindSpec::CoatedConductor(s, r, c) => MaterialKind::CoatedConductor(
                    self.conductor(s)?,
                    self.rough(r)?,
                    self.coating(c)?,
                ),
                MaterialKindSpec::Mix(ids, a) => {
                    if ids.iter().any(|&i| i >= n) {
                        return Err(SpecError(format!(
                            "mix material refers to material {ids:?} of {n}"
                        )));
                    }
                    MaterialKind::Mix(*ids, self.float(*a)?)
                }
                MaterialKindSpec::Interface => MaterialKind::Interface,
            };
            out.push(Material {
                kind,
                displacement: spec.displacement.map(|d| self.float(d)).transpose()?,
                normal_map: spec.normal_map.map(|i| self.image(i)).transpose()?,
            });
        }
        Ok(out)
    }

    /// All lights.
    pub fn lights(&mut self) -> Result<Vec<Light>, SpecError> {
        let mut out = Vec::with_capacity(self.m.lights.len());
        for l in &self.m.lights {
            let kind = match l {
                LightSpec::Point { p, i } => LightKind::Point { p: *p, i: *i },
                LightSpec::Spot {
                    p,
                    light_from_world,
                    i,
                    cos_start,
                    cos_end,
                } => LightKind::Spot {
                    p: *p,
                    light_from_world: *light_from_world,
                    i: *i,
                    cos_start: *cos_start,
                    cos_end: *cos_end,
                },
                LightSpec::Distant { w, l } => LightKind::Distant { w: *w, l: *l },
                LightSpec::UniformInfinite { l } => LightKind::UniformInfinite { l: *l },
                LightSpec::ImageInfinite {
                    image,
                    scale,
                    world_from_light,
                } => LightKind::ImageInfinite(Box::new(EnvMap::new(
                    self.image(*image)?,
                    *scale,
                    *world_from_light,
                ))),
                LightSpec::Area {
                    shape,
                    l,
                    two_sided,
                    image,
                } => LightKind::Area {
                    shape: match shape {
                        AreaGeomSpec::Triangle(t) => AreaGeom::Triangle(*t),
                        AreaGeomSpec::Quadric(q) => AreaGeom::Quadric(Box::new(q.clone())),
                        AreaGeomSpec::Patch(p) => AreaGeom::Patch(Box::new(p.clone())),
                    },
                    l: *l,
                    two_sided: *two_sided,
                    image: image.map(|i| self.image(i)).transpose()?,
                },
            };
            out.push(Light { kind });
        }
        Ok(out)
    }
}

/// The film settings of a spec.
pub fn film_from_spec(f: &FilmSpec) -> FilmSettings {
    FilmSettings {
        resolution: f.resolution,
        bounds: f.bounds,
        filter: Filter::new(f.filter.clone()),
        imaging_ratio: f.imaging_ratio,
        max_component: f.max_component.unwrap_or(f32::INFINITY),
        filename: f.filename.clone(),
        crop: f.crop,
    }
}
