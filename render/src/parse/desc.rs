//! The parsed scene description: every directive of a pbrt-v4 file with its parameters
//! and the transform and attribute state in effect, before anything is loaded or built.

use super::loc::Loc;
use super::params::ParamSet;
use glam::Mat4;
use std::path::PathBuf;

/// A directive that creates something (`Shape "sphere" ...`): its type and parameters.
#[derive(Debug)]
pub struct Entity {
    /// The type string (`"sphere"`, `"diffuse"`, ...).
    pub ty: String,
    /// Its parameters.
    pub params: ParamSet,
    /// Where the directive is.
    pub loc: Loc,
}

/// The camera and where it is.
#[derive(Debug)]
pub struct CameraDesc {
    /// The `Camera` directive.
    pub entity: Entity,
    /// Camera space to world space (the inverse of the CTM at `Camera`).
    pub world_from_camera: Mat4,
}

/// Which material a shape uses.
#[derive(Clone, Debug)]
pub enum MaterialRef {
    /// An anonymous `Material`, by index into [`SceneDesc::materials`].
    Index(usize),
    /// A `NamedMaterial`, resolved when the scene is built.
    Named(String, Loc),
}

/// A `Shape` with the state it was declared in.
#[derive(Debug)]
pub struct ShapeDesc {
    /// The `Shape` directive.
    pub entity: Entity,
    /// Object space to world space (or to instance space inside `ObjectBegin`).
    pub world_from_object: Mat4,
    /// `ReverseOrientation` was in effect.
    pub reverse_orientation: bool,
    /// The material in effect.
    pub material: MaterialRef,
    /// The `AreaLightSource` in effect, by index into [`SceneDesc::area_lights`].
    pub area_light: Option<usize>,
}

/// A `LightSource` and its transform.
#[derive(Debug)]
pub struct LightDesc {
    /// The `LightSource` directive.
    pub entity: Entity,
    /// Light space to world space.
    pub world_from_light: Mat4,
}

/// Whether a texture produces floats or colours.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TextureKind {
    /// `"float"`
    Float,
    /// `"spectrum"`
    Spectrum,
}

/// A `Texture` directive.
#[derive(Debug)]
pub struct TextureDesc {
    /// The texture's name.
    pub name: String,
    /// Float or spectrum.
    pub kind: TextureKind,
    /// Class (`imagemap`, `scale`, ...) and parameters.
    pub entity: Entity,
    /// Texture space to world space (used by 3D mappings).
    pub world_from_texture: Mat4,
}

/// An `ObjectBegin`/`ObjectEnd` block: shapes defined once and instanced.
#[derive(Debug)]
pub struct ObjectDesc {
    /// Its name.
    pub name: String,
    /// Its shapes, in instance space.
    pub shapes: Vec<ShapeDesc>,
    /// Where `ObjectBegin` is.
    pub loc: Loc,
}

/// An `ObjectInstance`.
#[derive(Debug)]
pub struct InstanceDesc {
    /// The object's name.
    pub object: String,
    /// Instance space to world space.
    pub world_from_instance: Mat4,
    /// Where the directive is.
    pub loc: Loc,
}

/// A whole parsed scene.
#[derive(Debug)]
pub struct SceneDesc {
    /// `Camera`, if given.
    pub camera: Option<CameraDesc>,
    /// `Film`, if given.
    pub film: Option<Entity>,
    /// `Sampler`, if given.
    pub sampler: Option<Entity>,
    /// `Integrator`, if given.
    pub integrator: Option<Entity>,
    /// `PixelFilter`, if given.
    pub filter: Option<Entity>,
    /// Textures in definition order (later ones may refer to earlier ones).
    pub textures: Vec<TextureDesc>,
    /// Anonymous materials; index 0 is pbrt's default (diffuse 0.5).
    pub materials: Vec<Entity>,
    /// `MakeNamedMaterial`s, in definition order.
    pub named_materials: Vec<(String, Entity)>,
    /// `AreaLightSource` directives referenced by shapes.
    pub area_lights: Vec<Entity>,
    /// `LightSource`s.
    pub lights: Vec<LightDesc>,
    /// Shapes outside object definitions.
    pub shapes: Vec<ShapeDesc>,
    /// Object definitions.
    pub objects: Vec<ObjectDesc>,
    /// Object instances.
    pub instances: Vec<InstanceDesc>,
    /// The directory relative file names are resolved against (the main file's).
    pub base_dir: PathBuf,
    /// The main file, for problems that concern the scene as a whole.
    pub file_loc: Loc,
}

impl SceneDesc {
    /// Resolve a file name from the scene against the main file's directory, as pbrt-v4
    /// does.
    pub fn resolve(&self, name: &str) -> PathBuf {
        let p = std::path::Path::new(name);
        if p.is_absolute() {
            p.to_path_buf()
        } else {
            self.base_dir.join(p)
        }
    }
}
