//! The pbrt-v4 directive parser: turns token streams (with `Include`/`Import`) into a
//! [`SceneDesc`], keeping the graphics state (transforms, materials, area lights,
//! attributes) the way pbrt-v4 does.

use super::desc::*;
use super::loc::{Loc, ParseError, syntax};
use super::params::{Param, ParamSet, Values};
use super::tokenizer::{Tok, Tokenizer};
use crate::diag::Diagnostics;
use glam::{Mat4, Vec3, Vec4};
use std::collections::HashMap;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::Arc;

mod directives;

#[derive(Clone)]
struct GraphicsState {
    ctm: Mat4,
    reverse_orientation: bool,
    material: MaterialRef,
    area_light: Option<usize>,
    /// Which of pbrt's two transforms (shutter open / close) the transform directives
    /// change; only the first is used for rendering.
    active_start: bool,
    active_end: bool,
}

/// Read a file whole, gunzipping it if it starts with the gzip magic bytes.
pub fn read_maybe_gz(path: &Path) -> std::io::Result<Vec<u8>> {
    let raw = std::fs::read(path)?;
    if raw.len() >= 2 && raw[0] == 0x1f && raw[1] == 0x8b {
        let mut out = Vec::with_capacity(raw.len() * 4);
        flate2::read::MultiGzDecoder::new(&raw[..]).read_to_end(&mut out)?;
        Ok(out)
    } else {
        Ok(raw)
    }
}

/// Parse the scene file at `path` (and everything it includes).
pub fn parse_file(path: &Path, diag: &mut Diagnostics) -> Result<SceneDesc, ParseError> {
    let data = read_maybe_gz(path).map_err(|e| ParseError::Io {
        loc: Loc::file(path),
        path: path.to_path_buf(),
        source: e,
    })?;
    let base_dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
    parse_bytes(Arc::from(path), data, base_dir, diag)
}

/// Parse scene text held in memory; `name` is used in locations and `base_dir` resolves
/// relative file names.
pub fn parse_str(
    name: &str,
    text: &str,
    base_dir: &Path,
    diag: &mut Diagnostics,
) -> Result<SceneDesc, ParseError> {
    parse_bytes(
        Arc::from(Path::new(name)),
        text.as_bytes().to_vec(),
        base_dir.to_path_buf(),
        diag,
    )
}

fn parse_bytes(
    file: Arc<Path>,
    data: Vec<u8>,
    base_dir: PathBuf,
    diag: &mut Diagnostics,
) -> Result<SceneDesc, ParseError> {
    let mut desc = SceneDesc {
        camera: None,
        film: None,
        sampler: None,
        integrator: None,
        filter: None,
        textures: Vec::new(),
        materials: Vec::new(),
        named_materials: Vec::new(),
        area_lights: Vec::new(),
        lights: Vec::new(),
        shapes: Vec::new(),
        objects: Vec::new(),
        instances: Vec::new(),
        base_dir,
        file_loc: Loc::file(&file),
    };
    desc.materials.push(Entity {
        ty: "diffuse".into(),
        params: ParamSet::default(),
        loc: Loc::file(&file),
    });
    let mut p = Parser {
        stack: vec![Tokenizer::new(file, data)],
        desc,
        diag,
        gs: GraphicsState {
            ctm: Mat4::IDENTITY,
            reverse_orientation: false,
            material: MaterialRef::Index(0),
            area_light: None,
            active_start: true,
            active_end: true,
        },
        gs_stack: Vec::new(),
        named_cs: HashMap::new(),
        in_world: false,
        current_object: None,
        attr_defaults: HashMap::new(),
    };
    p.run()?;
    Ok(p.desc)
}

struct Parser<'d> {
    stack: Vec<Tokenizer>,
    desc: SceneDesc,
    diag: &'d mut Diagnostics,
    gs: GraphicsState,
    gs_stack: Vec<(GraphicsState, HashMap<String, ParamSet>, Loc, &'static str)>,
    named_cs: HashMap<String, Mat4>,
    in_world: bool,
    current_object: Option<ObjectDesc>,
    /// `Attribute "shape" ...` defaults, per target.
    attr_defaults: HashMap<String, ParamSet>,
}

impl Parser<'_> {
    fn next(&mut self) -> Result<Option<(Tok, Loc)>, ParseError> {
        loop {
            let Some(top) = self.stack.last_mut() else {
                return Ok(None);
            };
            match top.next_token()? {
                Some(t) => return Ok(Some(t)),
                None => {
                    if self.stack.len() == 1 {
                        return Ok(None);
                    }
                    self.stack.pop();
                }
            }
        }
    }

    /// Peek in the current file only: a directive's arguments never span files.
    fn peek(&mut self) -> Result<Option<&(Tok, Loc)>, ParseError> {
        match self.stack.last_mut() {
            Some(t) => t.peek(),
            None => Ok(None),
        }
    }

    fn expect_string(&mut self, what: &str, dloc: &Loc) -> Result<(String, Loc), ParseError> {
        match self.peek()? {
            Some((Tok::Str(_), _)) => match self.next()? {
                Some((Tok::Str(s), l)) => Ok((s, l)),
                _ => unreachable!(),
            },
            Some((t, l)) => Err(syntax(
                l,
                format!("expected {what} (a quoted string), found {}", t.describe()),
            )),
            None => Err(syntax(
                dloc,
                format!("expected {what} (a quoted string) before end of file"),
            )),
        }
    }

    fn expect_nums(
        &mut self,
        n: usize,
        directive: &str,
        dloc: &Loc,
    ) -> Result<Vec<f32>, ParseError> {
        let mut out = Vec::with_capacity(n);
        // pbrt allows the numbers of Transform/ConcatTransform inside brackets.
        let bracketed = matches!(self.peek()?, Some((Tok::Open, _)));
        if bracketed {
            self.next()?;
        }
        while out.len() < n {
            match self.peek()? {
                Some((Tok::Num(_), _)) => {
                    if let Some((Tok::Num(v), _)) = self.next()? {
                        out.push(v as f32);
                    }
                }
                Some((t, l)) => {
                    return Err(syntax(
                        l,
                        format!(
                            "{directive} needs {n} numbers, found {} after {}",
                            t.describe(),
                            out.len()
                        ),
                    ));
                }
                None => {
                    return Err(syntax(
                        dloc,
                        format!(
                            "{directive} needs {n} numbers, the file ends after {}",
                            out.len()
                        ),
                    ));
                }
            }
        }
        if bracketed {
            match self.next()? {
                Some((Tok::Close, _)) => {}
                Some((t, l)) => {
                    return Err(syntax(
                        &l,
                        format!(
                            "expected ']' after {n} numbers of {directive}, found {}",
                            t.describe()
                        ),
                    ));
                }
                None => return Err(syntax(dloc, format!("missing ']' in {directive}"))),
            }
        }
        Ok(out)
    }

    /// Read the `"type name" value` pairs that follow a directive.
    fn params(&mut self) -> Result<ParamSet, ParseError> {
        let mut ps = ParamSet::default();
        while let Some((Tok::Str(_), _)) = self.peek()? {
            let Some((Tok::Str(decl), dloc)) = self.next()? else {
                unreachable!()
            };
            let values = self.param_values(&decl, &dloc)?;
            ps.push(Param::new(&decl, values, dloc)?);
        }
        Ok(ps)
    }

    fn param_values(&mut self, decl: &str, dloc: &Loc) -> Result<Values, ParseError> {
        let single = |t: Tok, l: &Loc| -> Result<Values, ParseError> {
            Ok(match t {
                Tok::Num(v) => Values::Nums(vec![v]),
                Tok::Str(s) => Values::Strs(vec![s]),
                Tok::Ident(s) if s == "true" => Values::Bools(vec![true]),
                Tok::Ident(s) if s == "false" => Values::Bools(vec![false]),
                t => {
                    return Err(syntax(
                        l,
                        format!(
                            "expected a value for parameter \"{decl}\", found {}",
                            t.describe()
                        ),
                    ));
                }
            })
        };
        match self.next()? {
            None => Err(syntax(
                dloc,
                format!("parameter \"{decl}\" has no value before end of file"),
            )),
            Some((Tok::Open, _)) => {
                let mut nums = Vec::new();
                let mut strs = Vec::new();
                let mut bools = Vec::new();
                loop {
                    match self.next()? {
                        None => {
                            return Err(syntax(
                                dloc,
                                format!("unterminated '[' in parameter \"{decl}\""),
                            ));
                        }
                        Some((Tok::Close, _)) => break,
                        Some((Tok::Num(v), _)) => nums.push(v),
                        Some((Tok::Str(s), _)) => strs.push(s),
                        Some((Tok::Ident(s), _)) if s == "true" => bools.push(true),
                        Some((Tok::Ident(s), _)) if s == "false" => bools.push(false),
                        Some((t, l)) => {
                            return Err(syntax(
                                &l,
                                format!(
                                    "unexpected {} in the values of \"{decl}\" (missing ']'?)",
                                    t.describe()
                                ),
                            ));
                        }
                    }
                }
                let kinds =
                    (!nums.is_empty()) as u8 + (!strs.is_empty()) as u8 + (!bools.is_empty()) as u8;
                if kinds > 1 {
                    return Err(syntax(
                        dloc,
                        format!("parameter \"{decl}\" mixes numbers, strings and booleans"),
                    ));
                }
                if kinds == 0 {
                    return Err(syntax(dloc, format!("parameter \"{decl}\" has no values")));
                }
                Ok(if !nums.is_empty() {
                    Values::Nums(nums)
                } else if !strs.is_empty() {
                    Values::Strs(strs)
                } else {
                    Values::Bools(bools)
                })
            }
            Some((t, l)) => single(t, &l),
        }
    }

    fn entity(&mut self, ty: String, loc: Loc, target: &str) -> Result<Entity, ParseError> {
        let mut params = self.params()?;
        if let Some(defaults) = self.attr_defaults.get(target) {
            for d in &defaults.params {
                if !params.has(&d.name) {
                    params.push(Param::new(
                        &format!("{} {}", d.ty.name(), d.name),
                        d.values.clone(),
                        d.loc.clone(),
                    )?);
                }
            }
        }
        Ok(Entity { ty, params, loc })
    }

    fn apply_transform(&mut self, m: Mat4) {
        if self.gs.active_start {
            self.gs.ctm *= m;
        }
    }

    fn set_transform(&mut self, m: Mat4) {
        if self.gs.active_start {
            self.gs.ctm = m;
        }
    }

    fn require_world(&self, what: &str, loc: &Loc, inside: bool) -> Result<(), ParseError> {
        if inside && !self.in_world {
            return Err(syntax(
                loc,
                format!("{what} is only allowed after WorldBegin"),
            ));
        }
        if !inside && self.in_world {
            return Err(syntax(
                loc,
                format!("{what} is only allowed before WorldBegin"),
            ));
        }
        Ok(())
    }

    fn run(&mut self) -> Result<(), ParseError> {
        while let Some((tok, loc)) = self.next()? {
            let name = match tok {
                Tok::Ident(s) => s,
                t => {
                    return Err(syntax(
                        &loc,
                        format!("expected a directive, found {}", t.describe()),
                    ));
                }
            };
            self.directive(&name, loc)?;
        }
        if let Some((_, _, loc, what)) = self.gs_stack.last() {
            return Err(syntax(
                loc,
                format!("{what} without a matching end before the end of the scene"),
            ));
        }
        if let Some(obj) = &self.current_object {
            return Err(syntax(&obj.loc, "ObjectBegin without ObjectEnd"));
        }
        Ok(())
    }

    fn push_state(&mut self, loc: Loc, what: &'static str) {
        self.gs_stack
            .push((self.gs.clone(), self.attr_defaults.clone(), loc, what));
    }

    fn pop_state(&mut self, loc: &Loc, what: &str, opener: &str) -> Result<(), ParseError> {
        match self.gs_stack.pop() {
            Some((gs, attrs, _, open)) => {
                if open != opener && !(opener == "AttributeBegin" && open == "TransformBegin") {
                    self.diag.warn(
                        format!("mismatched-{what}"),
                        loc,
                        format!("{what} closes a {open} block"),
                    );
                }
                if open == "TransformBegin" {
                    // TransformBegin/End only saves the transform.
                    self.gs.ctm = gs.ctm;
                } else {
                    self.gs = gs;
                    self.attr_defaults = attrs;
                }
                Ok(())
            }
            None => Err(syntax(loc, format!("{what} without a matching {opener}"))),
        }
    }

    /// Dispatch one directive to its method (in [`directives`]), as pbrt-v4's parser
    /// calls its `ParserTarget`.
    fn directive(&mut self, name: &str, loc: Loc) -> Result<(), ParseError> {
        match name {
            "Translate" => self.translate(loc)?,
            "Scale" => self.scale(loc)?,
            "Rotate" => self.rotate(loc)?,
            "LookAt" => self.look_at(loc)?,
            "Transform" => self.transform(loc)?,
            "ConcatTransform" => self.concat_transform(loc)?,
            "Identity" => self.identity(),
            "CoordinateSystem" => self.coordinate_system(loc)?,
            "CoordSysTransform" => self.coord_sys_transform(loc)?,
            "ReverseOrientation" => self.reverse_orientation(),
            "ActiveTransform" => self.active_transform(loc)?,
            "TransformTimes" => self.transform_times(loc)?,
            "Option" => self.option()?,
            "ColorSpace" => self.color_space(loc)?,
            "Camera" => self.camera(loc)?,
            "Film" => self.film(loc)?,
            "Sampler" => self.sampler(loc)?,
            "Integrator" => self.integrator(loc)?,
            "PixelFilter" => self.pixel_filter(loc)?,
            "Accelerator" => self.accelerator(loc)?,
            "MakeNamedMedium" => self.make_named_medium(loc)?,
            "MediumInterface" => self.medium_interface(loc)?,
            "WorldBegin" => self.world_begin(loc)?,
            "WorldEnd" => self.world_end(loc),
            "AttributeBegin" => self.attribute_begin(loc),
            "AttributeEnd" => self.attribute_end(loc)?,
            "TransformBegin" => self.transform_begin(loc),
            "TransformEnd" => self.transform_end(loc)?,
            "Attribute" => self.attribute(loc)?,
            "Include" | "Import" => self.include(loc)?,
            "Shape" => self.shape(loc)?,
            "ObjectBegin" => self.object_begin(loc)?,
            "ObjectEnd" => self.object_end(loc)?,
            "ObjectInstance" => self.object_instance(loc)?,
            "LightSource" => self.light_source(loc)?,
            "AreaLightSource" => self.area_light_source(loc)?,
            "Material" => self.material(loc)?,
            "MakeNamedMaterial" => self.make_named_material(loc)?,
            "NamedMaterial" => self.named_material(loc)?,
            "Texture" => self.texture(loc)?,
            _ => return Err(syntax(&loc, format!("unknown directive '{name}'"))),
        }
        Ok(())
    }
}

/// pbrt's LookAt: the camera-from-world transform of a camera at `eye` looking at `look`.
/// pbrt's camera space is left-handed (x right, y up, z forward).
pub fn look_at(eye: Vec3, look: Vec3, up: Vec3) -> Option<Mat4> {
    let dir = (look - eye).normalize_or_zero();
    let right = up.normalize_or_zero().cross(dir);
    if right.length_squared() == 0.0 || dir.length_squared() == 0.0 {
        return None;
    }
    let right = right.normalize();
    let new_up = dir.cross(right);
    let world_from_camera = Mat4::from_cols(
        right.extend(0.0),
        new_up.extend(0.0),
        dir.extend(0.0),
        Vec4::new(eye.x, eye.y, eye.z, 1.0),
    );
    Some(world_from_camera.inverse())
}
