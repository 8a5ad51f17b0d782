//! The directives' semantics, one method a directive (as pbrt-v4's `ParserTarget`):
//! [`Parser::directive`] only reads the name and dispatches here.

use super::super::desc::*;
use super::super::loc::{Loc, ParseError, syntax};
use super::super::tokenizer::{Tok, Tokenizer};
use super::{Parser, look_at, read_maybe_gz};
use glam::{Mat4, Vec3};
use std::sync::Arc;

impl Parser<'_> {
    /// `Translate x y z`: post-multiply the current transform by a translation.
    pub(super) fn translate(&mut self, loc: Loc) -> Result<(), ParseError> {
        let v = self.expect_nums(3, "Translate", &loc)?;
        self.apply_transform(Mat4::from_translation(Vec3::new(v[0], v[1], v[2])));
        Ok(())
    }

    /// `Scale x y z`: post-multiply the current transform by a scale.
    pub(super) fn scale(&mut self, loc: Loc) -> Result<(), ParseError> {
        let v = self.expect_nums(3, "Scale", &loc)?;
        self.apply_transform(Mat4::from_scale(Vec3::new(v[0], v[1], v[2])));
        Ok(())
    }

    /// `Rotate angle x y z`: post-multiply by a rotation of `angle` degrees about an axis.
    pub(super) fn rotate(&mut self, loc: Loc) -> Result<(), ParseError> {
        let v = self.expect_nums(4, "Rotate", &loc)?;
        let axis = Vec3::new(v[1], v[2], v[3]);
        if axis.length_squared() == 0.0 {
            return Err(syntax(&loc, "Rotate axis is the zero vector"));
        }
        self.apply_transform(Mat4::from_axis_angle(axis.normalize(), v[0].to_radians()));
        Ok(())
    }

    /// `LookAt eye look up`: post-multiply by the camera-from-world transform of [`look_at`].
    pub(super) fn look_at(&mut self, loc: Loc) -> Result<(), ParseError> {
        let v = self.expect_nums(9, "LookAt", &loc)?;
        let m = look_at(
            Vec3::new(v[0], v[1], v[2]),
            Vec3::new(v[3], v[4], v[5]),
            Vec3::new(v[6], v[7], v[8]),
        )
        .ok_or_else(|| {
            syntax(
                &loc,
                "LookAt: the up vector is parallel to the viewing direction (or eye == look)",
            )
        })?;
        self.apply_transform(m);
        Ok(())
    }

    /// `Transform m00 .. m33`: replace the current transform (column-major numbers).
    pub(super) fn transform(&mut self, loc: Loc) -> Result<(), ParseError> {
        let v = self.expect_nums(16, "Transform", &loc)?;
        self.set_transform(Mat4::from_cols_array(&v.try_into().unwrap_or([0.0; 16])));
        Ok(())
    }

    /// `ConcatTransform m00 .. m33`: post-multiply the current transform by a matrix.
    pub(super) fn concat_transform(&mut self, loc: Loc) -> Result<(), ParseError> {
        let v = self.expect_nums(16, "ConcatTransform", &loc)?;
        self.apply_transform(Mat4::from_cols_array(&v.try_into().unwrap_or([0.0; 16])));
        Ok(())
    }

    /// `Identity`: reset the current transform.
    pub(super) fn identity(&mut self) {
        self.set_transform(Mat4::IDENTITY);
    }

    /// `CoordinateSystem "name"`: remember the current transform under a name.
    pub(super) fn coordinate_system(&mut self, loc: Loc) -> Result<(), ParseError> {
        let (n, _) = self.expect_string("a coordinate system name", &loc)?;
        self.named_cs.insert(n, self.gs.ctm);
        Ok(())
    }

    /// `CoordSysTransform "name"`: make a named transform current (unknown: a warning).
    pub(super) fn coord_sys_transform(&mut self, loc: Loc) -> Result<(), ParseError> {
        let (n, nloc) = self.expect_string("a coordinate system name", &loc)?;
        match self.named_cs.get(&n) {
            Some(m) => {
                let m = *m;
                self.set_transform(m);
            }
            None => {
                self.diag.warn(
                    format!("coordsys:{n}"),
                    &nloc,
                    format!("unknown coordinate system \"{n}\"; transform unchanged"),
                );
            }
        }
        Ok(())
    }

    /// `ReverseOrientation`: flip the orientation of the shapes that follow.
    pub(super) fn reverse_orientation(&mut self) {
        self.gs.reverse_orientation = !self.gs.reverse_orientation;
    }

    /// `ActiveTransform StartTime|EndTime|All`: which transforms the directives change.
    pub(super) fn active_transform(&mut self, loc: Loc) -> Result<(), ParseError> {
        let which = match self.next()? {
            Some((Tok::Ident(s), _)) => s,
            Some((t, l)) => {
                return Err(syntax(
                    &l,
                    format!(
                        "ActiveTransform expects StartTime, EndTime or All, found {}",
                        t.describe()
                    ),
                ));
            }
            None => {
                return Err(syntax(
                    &loc,
                    "ActiveTransform expects StartTime, EndTime or All",
                ));
            }
        };
        let (s, e) = match which.as_str() {
            "StartTime" => (true, false),
            "EndTime" => (false, true),
            "All" => (true, true),
            _ => {
                return Err(syntax(
                    &loc,
                    format!("ActiveTransform expects StartTime, EndTime or All, found '{which}'"),
                ));
            }
        };
        if !s {
            self.diag.warn("motion-blur", &loc, "motion blur is not supported: the end-time transform is ignored and shapes are rendered at shutter open");
        }
        self.gs.active_start = s;
        self.gs.active_end = e;
        Ok(())
    }

    /// `TransformTimes start end`: read and ignored (no motion blur).
    pub(super) fn transform_times(&mut self, loc: Loc) -> Result<(), ParseError> {
        self.expect_nums(2, "TransformTimes", &loc)?;
        Ok(())
    }

    /// `Option ...`: every option is ignored, with a warning each.
    pub(super) fn option(&mut self) -> Result<(), ParseError> {
        let ps = self.params()?;
        for p in &ps.params {
            self.diag.warn(
                format!("option:{}", p.name),
                &p.loc,
                format!("Option \"{}\" is ignored", p.name),
            );
        }
        Ok(())
    }

    /// `ColorSpace "name"`: only sRGB is supported (others: a warning).
    pub(super) fn color_space(&mut self, loc: Loc) -> Result<(), ParseError> {
        let (n, nloc) = self.expect_string("a colour space name", &loc)?;
        if n != "srgb" {
            self.diag.warn(
                "colorspace",
                &nloc,
                format!(
                    "ColorSpace \"{n}\" is not supported; colours are interpreted as linear sRGB"
                ),
            );
        }
        Ok(())
    }

    /// `Camera "type" ...`: the camera, placed by the current transform (before WorldBegin).
    pub(super) fn camera(&mut self, loc: Loc) -> Result<(), ParseError> {
        self.require_world("Camera", &loc, false)?;
        let (ty, _) = self.expect_string("a camera type", &loc)?;
        let e = self.entity(ty, loc.clone(), "camera")?;
        let camera_from_world = self.gs.ctm;
        let world_from_camera = camera_from_world.inverse();
        if !world_from_camera.is_finite() {
            return Err(syntax(&loc, "the camera transform is singular"));
        }
        self.named_cs.insert("camera".into(), world_from_camera);
        self.desc.camera = Some(CameraDesc {
            entity: e,
            world_from_camera,
        });
        Ok(())
    }

    /// `Film "type" ...` (before WorldBegin).
    pub(super) fn film(&mut self, loc: Loc) -> Result<(), ParseError> {
        self.desc.film = Some(self.render_setting("Film", loc)?);
        Ok(())
    }

    /// `Sampler "type" ...` (before WorldBegin).
    pub(super) fn sampler(&mut self, loc: Loc) -> Result<(), ParseError> {
        self.desc.sampler = Some(self.render_setting("Sampler", loc)?);
        Ok(())
    }

    /// `Integrator "type" ...` (before WorldBegin).
    pub(super) fn integrator(&mut self, loc: Loc) -> Result<(), ParseError> {
        self.desc.integrator = Some(self.render_setting("Integrator", loc)?);
        Ok(())
    }

    /// `PixelFilter "type" ...` (before WorldBegin).
    pub(super) fn pixel_filter(&mut self, loc: Loc) -> Result<(), ParseError> {
        self.desc.filter = Some(self.render_setting("PixelFilter", loc)?);
        Ok(())
    }

    /// `Accelerator "type" ...`: read and ignored (rayfarm always builds its own BVH).
    pub(super) fn accelerator(&mut self, loc: Loc) -> Result<(), ParseError> {
        self.render_setting("Accelerator", loc)?;
        Ok(())
    }

    /// The `"type" params` of a rendering-setting directive `name`, before WorldBegin.
    fn render_setting(&mut self, name: &str, loc: Loc) -> Result<Entity, ParseError> {
        self.require_world(name, &loc, false)?;
        let (ty, _) = self.expect_string(&format!("a {name} type"), &loc)?;
        self.entity(ty, loc, "")
    }

    /// `MakeNamedMedium "name" ...`: ignored with a warning (no participating media).
    pub(super) fn make_named_medium(&mut self, loc: Loc) -> Result<(), ParseError> {
        let (n, _) = self.expect_string("a medium name", &loc)?;
        self.params()?;
        self.diag.warn("media", &loc, format!("participating media are not supported: medium \"{n}\" is ignored (surfaces render as if in vacuum)"));
        Ok(())
    }

    /// `MediumInterface "inside" ["outside"]`: ignored with a warning.
    pub(super) fn medium_interface(&mut self, loc: Loc) -> Result<(), ParseError> {
        self.expect_string("a medium name", &loc)?;
        if let Some((Tok::Str(_), _)) = self.peek()? {
            self.next()?;
        }
        self.diag.warn(
            "media",
            &loc,
            "participating media are not supported: MediumInterface is ignored",
        );
        Ok(())
    }

    /// `WorldBegin`: enter the world block, with the identity transform as "world".
    pub(super) fn world_begin(&mut self, loc: Loc) -> Result<(), ParseError> {
        self.require_world("WorldBegin", &loc, false)?;
        self.in_world = true;
        self.gs.ctm = Mat4::IDENTITY;
        self.named_cs.insert("world".into(), Mat4::IDENTITY);
        Ok(())
    }

    /// `WorldEnd` (pbrt-v3): ignored with a warning.
    pub(super) fn world_end(&mut self, loc: Loc) {
        self.diag
            .warn("worldend", &loc, "WorldEnd is a pbrt-v3 directive; ignored");
    }

    /// `AttributeBegin`: save the graphics state and attribute defaults.
    pub(super) fn attribute_begin(&mut self, loc: Loc) {
        self.push_state(loc, "AttributeBegin");
    }

    /// `AttributeEnd`: restore what the matching `AttributeBegin` saved.
    pub(super) fn attribute_end(&mut self, loc: Loc) -> Result<(), ParseError> {
        self.pop_state(&loc, "AttributeEnd", "AttributeBegin")
    }

    /// `TransformBegin`: save the graphics state (its `TransformEnd` restores only the
    /// transform).
    pub(super) fn transform_begin(&mut self, loc: Loc) {
        self.push_state(loc, "TransformBegin");
    }

    /// `TransformEnd`: restore the transform the matching `TransformBegin` saved.
    pub(super) fn transform_end(&mut self, loc: Loc) -> Result<(), ParseError> {
        self.pop_state(&loc, "TransformEnd", "TransformBegin")
    }

    /// `Attribute "target" ...`: default parameters for shapes, lights, materials, etc.
    pub(super) fn attribute(&mut self, loc: Loc) -> Result<(), ParseError> {
        let (target, tloc) = self.expect_string("an attribute target", &loc)?;
        if !["shape", "light", "material", "medium", "texture"].contains(&target.as_str()) {
            return Err(syntax(
                &tloc,
                format!("unknown Attribute target \"{target}\""),
            ));
        }
        let ps = self.params()?;
        let entry = self.attr_defaults.entry(target).or_default();
        for p in ps.params {
            entry.push(p);
        }
        Ok(())
    }

    /// `Include "file"` / `Import "file"`: continue reading in another file (relative to
    /// the scene's directory, else to the including file's).
    pub(super) fn include(&mut self, loc: Loc) -> Result<(), ParseError> {
        let (file, floc) = self.expect_string("a file name", &loc)?;
        let path = self.desc.resolve(&file);
        let path = if !path.exists() {
            // Fall back to the including file's directory.
            let here = self.stack.last().map(|t| t.file().clone());
            here.and_then(|h| h.parent().map(|d| d.join(&file)))
                .filter(|p| p.exists())
                .unwrap_or(path)
        } else {
            path
        };
        if self.stack.len() > 64 {
            return Err(syntax(
                &floc,
                "Include nesting deeper than 64 (recursive include?)",
            ));
        }
        let data = read_maybe_gz(&path).map_err(|e| ParseError::Io {
            loc: floc.clone(),
            path: path.clone(),
            source: e,
        })?;
        self.stack
            .push(Tokenizer::new(Arc::from(path.as_path()), data));
        Ok(())
    }

    /// `Shape "type" ...`: a shape with the current transform, material and area light
    /// (added to the object being defined, if any).
    pub(super) fn shape(&mut self, loc: Loc) -> Result<(), ParseError> {
        self.require_world("Shape", &loc, true)?;
        let (ty, _) = self.expect_string("a shape type", &loc)?;
        let e = self.entity(ty, loc.clone(), "shape")?;
        let mut area_light = self.gs.area_light;
        if self.current_object.is_some() && area_light.is_some() {
            self.diag.warn("instanced-area-light", &loc, "area lights are not supported inside ObjectBegin (as in pbrt-v4); the shape is not emissive");
            area_light = None;
        }
        let s = ShapeDesc {
            entity: e,
            world_from_object: self.gs.ctm,
            reverse_orientation: self.gs.reverse_orientation,
            material: self.gs.material.clone(),
            area_light,
        };
        match &mut self.current_object {
            Some(o) => o.shapes.push(s),
            None => self.desc.shapes.push(s),
        }
        Ok(())
    }

    /// `ObjectBegin "name"`: start defining an object (and save the graphics state).
    pub(super) fn object_begin(&mut self, loc: Loc) -> Result<(), ParseError> {
        self.require_world("ObjectBegin", &loc, true)?;
        let (n, _) = self.expect_string("an object name", &loc)?;
        if self.current_object.is_some() {
            return Err(syntax(&loc, "ObjectBegin inside another ObjectBegin"));
        }
        self.push_state(loc.clone(), "ObjectBegin");
        self.current_object = Some(ObjectDesc {
            name: n,
            shapes: Vec::new(),
            loc,
        });
        Ok(())
    }

    /// `ObjectEnd`: finish the object being defined (and restore the graphics state).
    pub(super) fn object_end(&mut self, loc: Loc) -> Result<(), ParseError> {
        let Some(obj) = self.current_object.take() else {
            return Err(syntax(&loc, "ObjectEnd without ObjectBegin"));
        };
        if self.desc.objects.iter().any(|o| o.name == obj.name) {
            self.diag.warn(
                format!("object-redefined:{}", obj.name),
                &obj.loc,
                format!(
                    "object \"{}\" redefined; the last definition is used",
                    obj.name
                ),
            );
        }
        self.desc.objects.push(obj);
        self.pop_state(&loc, "ObjectEnd", "ObjectBegin")
    }

    /// `ObjectInstance "name"`: an instance of an object with the current transform.
    pub(super) fn object_instance(&mut self, loc: Loc) -> Result<(), ParseError> {
        self.require_world("ObjectInstance", &loc, true)?;
        let (n, _) = self.expect_string("an object name", &loc)?;
        if self.current_object.is_some() {
            return Err(syntax(
                &loc,
                "ObjectInstance inside ObjectBegin (nested instancing is not supported)",
            ));
        }
        self.desc.instances.push(InstanceDesc {
            object: n,
            world_from_instance: self.gs.ctm,
            loc,
        });
        Ok(())
    }

    /// `LightSource "type" ...`: a light with the current transform.
    pub(super) fn light_source(&mut self, loc: Loc) -> Result<(), ParseError> {
        self.require_world("LightSource", &loc, true)?;
        let (ty, _) = self.expect_string("a light type", &loc)?;
        let e = self.entity(ty, loc, "light")?;
        self.desc.lights.push(LightDesc {
            entity: e,
            world_from_light: self.gs.ctm,
        });
        Ok(())
    }

    /// `AreaLightSource "type" ...`: the area light of the shapes that follow.
    pub(super) fn area_light_source(&mut self, loc: Loc) -> Result<(), ParseError> {
        self.require_world("AreaLightSource", &loc, true)?;
        let (ty, _) = self.expect_string("an area light type", &loc)?;
        let e = self.entity(ty, loc, "light")?;
        self.desc.area_lights.push(e);
        self.gs.area_light = Some(self.desc.area_lights.len() - 1);
        Ok(())
    }

    /// `Material "type" ...`: the material of the shapes that follow.
    pub(super) fn material(&mut self, loc: Loc) -> Result<(), ParseError> {
        self.require_world("Material", &loc, true)?;
        let (ty, _) = self.expect_string("a material type", &loc)?;
        let e = self.entity(ty, loc, "material")?;
        self.desc.materials.push(e);
        self.gs.material = MaterialRef::Index(self.desc.materials.len() - 1);
        Ok(())
    }

    /// `MakeNamedMaterial "name" ...`: define (or redefine) a named material.
    pub(super) fn make_named_material(&mut self, loc: Loc) -> Result<(), ParseError> {
        self.require_world("MakeNamedMaterial", &loc, true)?;
        let (n, _) = self.expect_string("a material name", &loc)?;
        let e = self.entity(String::new(), loc.clone(), "material")?;
        if self.desc.named_materials.iter().any(|(m, _)| *m == n) {
            self.diag.warn(
                format!("material-redefined:{n}"),
                &loc,
                format!("named material \"{n}\" redefined; the last definition is used"),
            );
        }
        self.desc.named_materials.push((n, e));
        Ok(())
    }

    /// `NamedMaterial "name"`: make a named material current (resolved when building).
    pub(super) fn named_material(&mut self, loc: Loc) -> Result<(), ParseError> {
        self.require_world("NamedMaterial", &loc, true)?;
        let (n, nloc) = self.expect_string("a material name", &loc)?;
        self.gs.material = MaterialRef::Named(n, nloc);
        Ok(())
    }

    /// `Texture "name" "float"|"spectrum" "class" ...`: a named texture with the current
    /// transform.
    pub(super) fn texture(&mut self, loc: Loc) -> Result<(), ParseError> {
        self.require_world("Texture", &loc, true)?;
        let (n, _) = self.expect_string("a texture name", &loc)?;
        let (kind_s, kloc) =
            self.expect_string("a texture type (\"float\" or \"spectrum\")", &loc)?;
        let kind = match kind_s.as_str() {
            "float" => TextureKind::Float,
            "spectrum" | "color" => TextureKind::Spectrum,
            _ => {
                return Err(syntax(
                    &kloc,
                    format!("texture type must be \"float\" or \"spectrum\", found \"{kind_s}\""),
                ));
            }
        };
        let (class, _) = self.expect_string("a texture class", &loc)?;
        let e = self.entity(class, loc, "texture")?;
        self.desc.textures.push(TextureDesc {
            name: n,
            kind,
            entity: e,
            world_from_texture: self.gs.ctm,
        });
        Ok(())
    }
}
