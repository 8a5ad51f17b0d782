//! Building a renderable [`Scene`] from a parsed pbrt-v4 description: textures,
//! materials, shapes (loading PLY files, subdividing), lights, camera and film. Every
//! parameter the renderer reads is marked; those left unread are reported as warnings.

mod lights;
mod materials;
mod params;
mod shapes;
mod stream;
mod textures;

pub use stream::{BlasSink, StreamedWorld, build_scene_streamed, load_scene_streamed};

use crate::camera::{CameraParams, CameraSpec};
use crate::diag::Diagnostics;
use crate::film::{Filter, FilterKind, PixelBounds};
use crate::geometry::Bounds;
use crate::imageio::{ColorEncoding, Image, ImageError, pbrt_effective_encoding, read_image};
use crate::light::LightSampler;
use crate::parse::{Entity, Loc, ParamError, ParseError, SceneDesc, parse_file};
use crate::scene::{FilmSettings, RenderSettings, Scene};
use crate::world::World;
use crate::world::split::{MAX_BLAS_TRIANGLES, split_large};
use glam::{UVec2, Vec2};
use materials::Materials;
use params::Textures;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Why a scene could not be built. Every variant names the file and line.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// Syntax or structure of the scene file.
    #[error(transparent)]
    Parse(#[from] ParseError),
    /// A parameter of the wrong type or shape.
    #[error(transparent)]
    Param(#[from] ParamError),
    /// Something the scene asks for that cannot be done.
    #[error("{loc}: {msg}")]
    Invalid {
        /// Where.
        loc: Loc,
        /// What.
        msg: String,
    },
    /// A PLY file could not be read.
    #[error("{loc}: {source}")]
    Ply {
        /// The directive that named it.
        loc: Loc,
        /// The reader's error (names the file).
        source: crate::geometry::ply::PlyError,
    },
    /// An image could not be read.
    #[error("{loc}: {source}")]
    Image {
        /// The directive that named it.
        loc: Loc,
        /// The reader's error (names the file).
        source: ImageError,
    },
    /// A spectrum could not be read.
    #[error("{loc}: {source}")]
    Spectrum {
        /// The parameter.
        loc: Loc,
        /// The error.
        source: crate::spectrum::SpectrumError,
    },
    /// Loop subdivision failed on the mesh.
    #[error("{loc}: loopsubdiv: {source}")]
    Subdiv {
        /// The shape.
        loc: Loc,
        /// The error.
        source: crate::geometry::loop_subdiv::SubdivError,
    },
    /// A built BLAS could not be handed on (a streamed build's sink failed).
    #[error("storing the built BLAS '{name}': {source}")]
    Sink {
        /// The BLAS.
        name: String,
        /// The sink's error.
        source: Box<dyn std::error::Error + Send + Sync>,
    },
}

/// Shorthand for [`SceneError::Invalid`].
pub(crate) fn invalid(loc: &Loc, msg: impl Into<String>) -> SceneError {
    SceneError::Invalid {
        loc: loc.clone(),
        msg: msg.into(),
    }
}

/// Command-line overrides of the scene's settings.
#[derive(Clone, Debug, Default)]
pub struct Overrides {
    /// Samples per pixel.
    pub spp: Option<u32>,
    /// Film resolution.
    pub resolution: Option<UVec2>,
    /// Maximum path depth.
    pub max_depth: Option<u32>,
    /// Sampler seed.
    pub seed: Option<u64>,
}

/// How the scene's acceleration structures are built (the image does not depend on it).
#[derive(Clone, Debug)]
pub struct BuildOptions {
    /// Triangles of one BLAS at most: a larger mesh or world is split spatially into
    /// several before its BVH is built ([`split_large`]).
    pub max_blas_triangles: usize,
}

impl Default for BuildOptions {
    fn default() -> Self {
        BuildOptions {
            max_blas_triangles: MAX_BLAS_TRIANGLES,
        }
    }
}

/// Figures about the loaded scene.
#[derive(Clone, Debug, Default)]
pub struct SceneInfo {
    /// Triangles stored (instanced geometry counted once).
    pub triangles: usize,
    /// Analytic shapes (spheres, disks, curved patches).
    pub analytic_shapes: usize,
    /// Instances (including the non-instanced world).
    pub instances: usize,
    /// Lights (each emissive triangle counts).
    pub lights: usize,
    /// Seconds to parse.
    pub parse_seconds: f64,
    /// Seconds to load assets and build the BVHs.
    pub build_seconds: f64,
}

/// Load and build the scene in `path`.
pub fn load_scene(
    path: &Path,
    ov: &Overrides,
    diag: &mut Diagnostics,
) -> Result<(Scene, SceneInfo), SceneError> {
    load_scene_with(path, ov, &BuildOptions::default(), diag)
}

/// [`load_scene`] with explicit build options.
pub fn load_scene_with(
    path: &Path,
    ov: &Overrides,
    build: &BuildOptions,
    diag: &mut Diagnostics,
) -> Result<(Scene, SceneInfo), SceneError> {
    let t0 = std::time::Instant::now();
    let desc = parse_file(path, diag)?;
    let parse_seconds = t0.elapsed().as_secs_f64();
    let t1 = std::time::Instant::now();
    let (scene, mut info) = build_scene_with(&desc, ov, build, diag)?;
    info.parse_seconds = parse_seconds;
    info.build_seconds = t1.elapsed().as_secs_f64();
    Ok((scene, info))
}

/// State shared by the builders of the different parts.
pub(crate) struct Ctx<'a> {
    pub desc: &'a SceneDesc,
    pub diag: &'a mut Diagnostics,
    images: HashMap<(PathBuf, String), Arc<Image>>,
}

impl Ctx<'_> {
    /// Read an image once per (file, encoding).
    pub fn image(
        &mut self,
        name: &str,
        encoding: ColorEncoding,
        loc: &Loc,
    ) -> Result<Arc<Image>, SceneError> {
        let path = self.desc.resolve(name);
        let enc = pbrt_effective_encoding(&path, encoding);
        let key = (path.clone(), format!("{enc:?}"));
        if let Some(i) = self.images.get(&key) {
            return Ok(i.clone());
        }
        let img = Arc::new(read_image(&path, enc).map_err(|e| SceneError::Image {
            loc: loc.clone(),
            source: e,
        })?);
        self.images.insert(key, img.clone());
        Ok(img)
    }

    /// Warn about every parameter of `e` nobody read.
    pub fn check_unused(&mut self, what: &str, e: &Entity) {
        for p in e.params.unused() {
            self.diag.warn(
                format!("unused:{what}:{}:{}", e.ty, p.name),
                &p.loc,
                format!(
                    "parameter \"{} {}\" of {what} \"{}\" is not supported and was ignored",
                    p.ty.name(),
                    p.name,
                    e.ty
                ),
            );
        }
    }
}

/// Build a scene from a parsed description.
pub fn build_scene(
    desc: &SceneDesc,
    ov: &Overrides,
    diag: &mut Diagnostics,
) -> Result<(Scene, SceneInfo), SceneError> {
    build_scene_with(desc, ov, &BuildOptions::default(), diag)
}

/// [`build_scene`] with explicit build options.
pub fn build_scene_with(
    desc: &SceneDesc,
    ov: &Overrides,
    build: &BuildOptions,
    diag: &mut Diagnostics,
) -> Result<(Scene, SceneInfo), SceneError> {
    build_with_geometry(desc, ov, diag, &mut |ctx, tex, mats| {
        let geo = shapes::build_shapes(ctx, tex, mats)?;
        let (blases, instances) = split_large(geo.blases, geo.instances, build.max_blas_triangles);
        let world = World::build(blases, instances);
        Ok(Geometry {
            bounds: world.bounds,
            triangles: world.unique_triangles(),
            analytic_shapes: world
                .blases
                .iter()
                .map(|b| b.quadrics.len() + b.patches.len())
                .sum(),
            instances: world.instances.len(),
            world,
            area_lights: geo.area_lights,
        })
    })
}

/// The scene's geometry as a builder made it, with its figures (the world may be empty
/// when its BLASes were handed on as they were built).
pub(crate) struct Geometry {
    world: World,
    bounds: Bounds,
    area_lights: Vec<crate::light::Light>,
    triangles: usize,
    analytic_shapes: usize,
    instances: usize,
}

/// What builds the geometry once textures and materials exist.
pub(crate) type GeometryBuilder<'g> =
    dyn FnMut(&mut Ctx, &Textures, &Materials) -> Result<Geometry, SceneError> + 'g;

/// Build a scene from a parsed description, its geometry by `geometry`.
pub(crate) fn build_with_geometry(
    desc: &SceneDesc,
    ov: &Overrides,
    diag: &mut Diagnostics,
    geometry: &mut GeometryBuilder,
) -> Result<(Scene, SceneInfo), SceneError> {
    let mut ctx = Ctx {
        desc,
        diag,
        images: HashMap::new(),
    };
    let mut film = film_settings(&mut ctx)?;
    let (camera_spec, exposure) = camera(&mut ctx, &film)?;
    film.imaging_ratio *= exposure;
    let settings = render_settings(&mut ctx)?;

    let textures = textures::build_textures(&mut ctx)?;
    let materials = materials::build_materials(&mut ctx, &textures)?;
    let geo = geometry(&mut ctx, &textures, &materials)?;
    let mut lights = geo.area_lights;
    let world = geo.world;
    let (center, radius) = geo.bounds.bounding_sphere();
    lights::build_lights(&mut ctx, &mut lights)?;
    let infinite_lights = lights
        .iter()
        .enumerate()
        .filter(|(_, l)| l.is_infinite())
        .map(|(i, _)| i as u32)
        .collect();
    let light_sampler = LightSampler::new(&lights, radius.max(1e-3));
    if lights.is_empty() {
        ctx.diag.warn(
            "no-lights",
            &ctx.desc.file_loc,
            "the scene has no lights: the image will be black",
        );
    }
    let info = SceneInfo {
        triangles: geo.triangles,
        analytic_shapes: geo.analytic_shapes,
        instances: geo.instances,
        lights: lights.len(),
        ..Default::default()
    };
    let mut scene = Scene {
        camera: camera_spec.camera(),
        camera_spec,
        film,
        settings,
        world,
        materials: materials.materials,
        lights,
        light_sampler,
        infinite_lights,
        center,
        radius,
    };
    scene.apply_overrides(ov);
    Ok((scene, info))
}

fn film_settings(ctx: &mut Ctx) -> Result<FilmSettings, SceneError> {
    let default = Entity {
        ty: "rgb".into(),
        params: Default::default(),
        loc: ctx.desc.file_loc.clone(),
    };
    let e = ctx.desc.film.as_ref().unwrap_or(&default);
    match e.ty.as_str() {
        "rgb" => {}
        "gbuffer" | "spectral" => ctx.diag.warn(
            "film-type",
            &e.loc,
            format!("Film \"{}\" is rendered as \"rgb\"", e.ty),
        ),
        other => return Err(invalid(&e.loc, format!("unknown film type \"{other}\""))),
    }
    let p = &e.params;
    let xres = p.int("xresolution", 1280)?;
    let yres = p.int("yresolution", 720)?;
    if xres <= 0 || yres <= 0 || xres > 1 << 16 || yres > 1 << 16 {
        return Err(invalid(
            &e.loc,
            format!("film resolution {xres}x{yres} is out of range"),
        ));
    }
    let res = UVec2::new(xres as u32, yres as u32);
    let mut bounds = PixelBounds::full(res);
    let mut crop = None;
    if let Some((c, loc)) = p.floats("cropwindow")? {
        if c.len() != 4 {
            return Err(invalid(loc, "cropwindow needs 4 values [x0 x1 y0 y1]"));
        }
        let c = [
            c[0].min(c[1]),
            c[0].max(c[1]),
            c[2].min(c[3]),
            c[2].max(c[3]),
        ];
        bounds = PixelBounds::from_crop(res, c);
        crop = Some(c);
    }
    if let Some((b, loc)) = p.ints("pixelbounds")? {
        if b.len() != 4 {
            return Err(invalid(loc, "pixelbounds needs 4 values [x0 x1 y0 y1]"));
        }
        let c = |v: i64, m: u32| v.clamp(0, m as i64) as u32;
        bounds = PixelBounds {
            min: UVec2::new(c(b[0], res.x), c(b[2], res.y)),
            max: UVec2::new(c(b[1], res.x), c(b[3], res.y)),
        };
        crop = None;
    }
    if bounds.area() == 0 {
        return Err(invalid(&e.loc, "the crop window contains no pixels"));
    }
    let iso = p.float("iso", 100.0)?;
    let wb = p.float("whitebalance", 0.0)?;
    if wb != 0.0 {
        ctx.diag.warn(
            "whitebalance",
            &e.loc,
            "Film \"whitebalance\" is not supported; no white balance is applied",
        );
    }
    let sensor = p.string_or("sensor", "cie1931")?;
    if sensor != "cie1931" {
        ctx.diag.warn(
            "sensor",
            &e.loc,
            format!("Film sensor \"{sensor}\" is not supported; the CIE 1931 observer is used"),
        );
    }
    let max_component = p.float("maxcomponentvalue", f32::INFINITY)?;
    let filename = p.string_or("filename", "pbrt.exr")?;
    let _ = p.get_any("savefp16"); // Output is always 32-bit float.
    let _ = p.get_any("diagonal"); // Only used by the realistic camera.
    ctx.check_unused("Film", e);
    let filter = filter(ctx)?;
    Ok(FilmSettings {
        resolution: res,
        bounds,
        filter,
        imaging_ratio: iso / 100.0,
        max_component: if max_component > 0.0 {
            max_component
        } else {
            f32::INFINITY
        },
        filename,
        crop,
    })
}

fn filter(ctx: &mut Ctx) -> Result<Filter, SceneError> {
    let Some(e) = ctx.desc.filter.as_ref() else {
        return Ok(Filter::new(FilterKind::Gaussian {
            radius: Vec2::splat(1.5),
            sigma: 0.5,
        }));
    };
    let p = &e.params;
    let r = |d: f32| -> Result<Vec2, SceneError> {
        Ok(Vec2::new(p.float("xradius", d)?, p.float("yradius", d)?))
    };
    let kind = match e.ty.as_str() {
        "gaussian" => FilterKind::Gaussian {
            radius: r(1.5)?,
            sigma: p.float("sigma", 0.5)?,
        },
        "box" => FilterKind::Box { radius: r(0.5)? },
        "triangle" => FilterKind::Triangle { radius: r(2.0)? },
        "mitchell" => FilterKind::Mitchell {
            radius: r(2.0)?,
            b: p.float("B", 1.0 / 3.0)?,
            c: p.float("C", 1.0 / 3.0)?,
        },
        "sinc" | "lanczos" => FilterKind::Lanczos {
            radius: r(4.0)?,
            tau: p.float("tau", 3.0)?,
        },
        other => return Err(invalid(&e.loc, format!("unknown pixel filter \"{other}\""))),
    };
    let rad = match &kind {
        FilterKind::Box { radius }
        | FilterKind::Gaussian { radius, .. }
        | FilterKind::Triangle { radius }
        | FilterKind::Mitchell { radius, .. }
        | FilterKind::Lanczos { radius, .. } => *radius,
    };
    if !(rad.x > 0.0 && rad.y > 0.0 && rad.x <= 16.0 && rad.y <= 16.0) {
        return Err(invalid(
            &e.loc,
            format!("filter radius {rad} must be in (0, 16]"),
        ));
    }
    if let FilterKind::Gaussian { sigma, .. } = kind
        && sigma <= 0.0
    {
        return Err(invalid(&e.loc, "gaussian filter sigma must be positive"));
    }
    ctx.check_unused("PixelFilter", e);
    Ok(Filter::new(kind))
}

fn camera(ctx: &mut Ctx, film: &FilmSettings) -> Result<(CameraSpec, f32), SceneError> {
    let Some(c) = ctx.desc.camera.as_ref() else {
        return Err(invalid(
            &ctx.desc.file_loc,
            "the scene has no Camera directive",
        ));
    };
    let e = &c.entity;
    if e.ty != "perspective" {
        return Err(invalid(
            &e.loc,
            format!(
                "camera type \"{}\" is not supported (only \"perspective\")",
                e.ty
            ),
        ));
    }
    let p = &e.params;
    let mut fov = p.float("fov", 90.0)?;
    let half = p.float("halffov", -1.0)?;
    if half > 0.0 {
        fov = 2.0 * half;
    }
    if !(fov > 0.0 && fov < 180.0) {
        return Err(invalid(
            &e.loc,
            format!("fov {fov} must be in (0, 180) degrees"),
        ));
    }
    let screen_window = match p.floats("screenwindow")? {
        Some((v, _)) if v.len() == 4 => Some([v[0], v[1], v[2], v[3]]),
        Some((_, loc)) => return Err(invalid(loc, "screenwindow needs 4 values")),
        None => None,
    };
    let fa = p.float("frameaspectratio", -1.0)?;
    let open = p.float("shutteropen", 0.0)?;
    let close = p.float("shutterclose", 1.0)?;
    let params = CameraParams {
        resolution: film.resolution,
        fov_degrees: fov,
        screen_window,
        frame_aspect: if fa > 0.0 { Some(fa) } else { None },
        lens_radius: p.float("lensradius", 0.0)?.max(0.0),
        focal_distance: p.float("focaldistance", 1e6)?,
    };
    ctx.check_unused("Camera", e);
    Ok((
        CameraSpec {
            world_from_camera: c.world_from_camera,
            params,
        },
        (close - open).max(0.0),
    ))
}

fn render_settings(ctx: &mut Ctx) -> Result<RenderSettings, SceneError> {
    let mut spp = 16;
    let mut seed = 0;
    if let Some(e) = &ctx.desc.sampler {
        spp = e.params.int("pixelsamples", 16)?;
        seed = e.params.int("seed", 0)?;
        // The sampler type only changes the noise pattern, not the expected image.
        ctx.check_unused("Sampler", e);
    }
    if spp <= 0 {
        return Err(invalid(
            &ctx.desc
                .sampler
                .as_ref()
                .map(|e| e.loc.clone())
                .unwrap_or_else(|| ctx.desc.file_loc.clone()),
            "pixelsamples must be positive",
        ));
    }
    let mut max_depth = 5;
    let mut regularize = false;
    if let Some(e) = &ctx.desc.integrator {
        match e.ty.as_str() {
            "path" | "volpath" | "simplepath" | "simplevolpath" => {}
            "bdpt" | "mlt" | "sppm" | "lightpath" | "randomwalk" => ctx.diag.warn(
                "integrator",
                &e.loc,
                format!("Integrator \"{}\" is rendered with the path tracer (same expected image, different noise)", e.ty),
            ),
            other => ctx.diag.warn(
                "integrator",
                &e.loc,
                format!("Integrator \"{other}\" is not supported; rendering with the path tracer instead (the image will differ)"),
            ),
        }
        max_depth = e.params.int("maxdepth", 5)?;
        regularize = e.params.boolean("regularize", false)?;
        // Light-sampling strategy choices change noise, not the expected image.
        let _ = e.params.get_any("lightsampler");
        for n in ["samplelights", "samplebsdf"] {
            let _ = e.params.get_any(n);
        }
        ctx.check_unused("Integrator", e);
    }
    if max_depth < 0 {
        return Err(invalid(
            &ctx.desc
                .integrator
                .as_ref()
                .map(|e| e.loc.clone())
                .unwrap_or_else(|| ctx.desc.file_loc.clone()),
            "maxdepth must not be negative",
        ));
    }
    Ok(RenderSettings {
        spp: spp as u32,
        max_depth: max_depth as u32,
        regularize,
        seed: seed as u64,
    })
}
