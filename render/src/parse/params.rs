//! Typed parameter lists (`"float radius" [ 2 ]`) attached to pbrt-v4 directives, with
//! usage tracking so that parameters the renderer ignores are reported, not dropped.

use super::loc::{Loc, ParseError, syntax};
use glam::{Vec2, Vec3};
use std::cell::Cell;

/// The declared type of a parameter.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ParamType {
    /// `integer`
    Integer,
    /// `float`
    Float,
    /// `point2`
    Point2,
    /// `vector2`
    Vector2,
    /// `point3` (also `point`)
    Point3,
    /// `vector3` (also `vector`)
    Vector3,
    /// `normal3` (also `normal`)
    Normal3,
    /// `rgb` (also `color`)
    Rgb,
    /// `blackbody`
    Blackbody,
    /// `spectrum` (inline pairs, a file name, or a named spectrum)
    Spectrum,
    /// `bool`
    Bool,
    /// `string`
    String,
    /// `texture` (a texture name)
    Texture,
}

impl ParamType {
    fn parse(s: &str) -> Option<ParamType> {
        Some(match s {
            "integer" => ParamType::Integer,
            "float" => ParamType::Float,
            "point2" => ParamType::Point2,
            "vector2" => ParamType::Vector2,
            "point3" | "point" => ParamType::Point3,
            "vector3" | "vector" => ParamType::Vector3,
            "normal3" | "normal" => ParamType::Normal3,
            "rgb" | "color" => ParamType::Rgb,
            "blackbody" => ParamType::Blackbody,
            "spectrum" => ParamType::Spectrum,
            "bool" => ParamType::Bool,
            "string" => ParamType::String,
            "texture" => ParamType::Texture,
            _ => return None,
        })
    }

    /// The name used in scene files.
    pub fn name(self) -> &'static str {
        match self {
            ParamType::Integer => "integer",
            ParamType::Float => "float",
            ParamType::Point2 => "point2",
            ParamType::Vector2 => "vector2",
            ParamType::Point3 => "point3",
            ParamType::Vector3 => "vector3",
            ParamType::Normal3 => "normal3",
            ParamType::Rgb => "rgb",
            ParamType::Blackbody => "blackbody",
            ParamType::Spectrum => "spectrum",
            ParamType::Bool => "bool",
            ParamType::String => "string",
            ParamType::Texture => "texture",
        }
    }

    fn is_numeric(self) -> bool {
        !matches!(
            self,
            ParamType::Bool | ParamType::String | ParamType::Texture | ParamType::Spectrum
        )
    }
}

/// The values of one parameter.
#[derive(Clone, Debug, PartialEq)]
pub enum Values {
    /// Numbers (integers are stored exactly as f64).
    Nums(Vec<f64>),
    /// Strings (also texture names, spectrum file names and named spectra).
    Strs(Vec<String>),
    /// Booleans.
    Bools(Vec<bool>),
}

/// One parameter of a directive.
#[derive(Clone, Debug)]
pub struct Param {
    /// Declared type.
    pub ty: ParamType,
    /// Parameter name (`radius`).
    pub name: String,
    /// Its values.
    pub values: Values,
    /// Where it was written.
    pub loc: Loc,
    used: Cell<bool>,
}

impl Param {
    /// Build a parameter from its declaration string (`"float radius"`) and values,
    /// checking that the values fit the type.
    pub fn new(decl: &str, values: Values, loc: Loc) -> Result<Param, ParseError> {
        let mut parts = decl.split_whitespace();
        let (ty_s, name) = match (parts.next(), parts.next(), parts.next()) {
            (Some(t), Some(n), None) => (t, n),
            _ => {
                return Err(syntax(
                    &loc,
                    format!("parameter declaration \"{decl}\" must be \"<type> <name>\""),
                ));
            }
        };
        let ty = ParamType::parse(ty_s).ok_or_else(|| {
            syntax(
                &loc,
                format!("unknown parameter type '{ty_s}' in \"{decl}\""),
            )
        })?;
        let values = match (ty, values) {
            (ParamType::Bool, Values::Strs(s)) => {
                let mut b = Vec::with_capacity(s.len());
                for v in s {
                    b.push(match v.as_str() {
                        "true" => true,
                        "false" => false,
                        _ => {
                            return Err(syntax(
                                &loc,
                                format!("bool parameter '{name}' has value \"{v}\"; expected true or false"),
                            ));
                        }
                    });
                }
                Values::Bools(b)
            }
            (ParamType::Bool, v @ Values::Bools(_)) => v,
            (ty, v @ Values::Nums(_)) if ty.is_numeric() || ty == ParamType::Spectrum => v,
            (ParamType::String | ParamType::Texture | ParamType::Spectrum, v @ Values::Strs(_)) => {
                v
            }
            (ty, v) => {
                let got = match v {
                    Values::Nums(_) => "numbers",
                    Values::Strs(_) => "strings",
                    Values::Bools(_) => "booleans",
                };
                return Err(syntax(
                    &loc,
                    format!(
                        "parameter \"{decl}\" is declared '{}' but given {got}",
                        ty.name()
                    ),
                ));
            }
        };
        let per = match ty {
            ParamType::Point2 | ParamType::Vector2 => 2,
            ParamType::Point3 | ParamType::Vector3 | ParamType::Normal3 | ParamType::Rgb => 3,
            _ => 1,
        };
        if let Values::Nums(n) = &values {
            if !n.len().is_multiple_of(per) || n.is_empty() {
                return Err(syntax(
                    &loc,
                    format!(
                        "parameter \"{decl}\" has {} values; a {} needs a multiple of {per}",
                        n.len(),
                        ty.name()
                    ),
                ));
            }
            if ty == ParamType::Integer && n.iter().any(|v| v.fract() != 0.0) {
                return Err(syntax(
                    &loc,
                    format!("integer parameter '{name}' has a non-integer value"),
                ));
            }
        }
        Ok(Param {
            ty,
            name: name.to_string(),
            values,
            loc,
            used: Cell::new(false),
        })
    }

    /// Mark the parameter as consumed by the renderer.
    pub fn mark_used(&self) {
        self.used.set(true);
    }

    /// Whether anything read this parameter.
    pub fn was_used(&self) -> bool {
        self.used.get()
    }

    /// The numbers of a numeric parameter.
    pub fn nums(&self) -> &[f64] {
        match &self.values {
            Values::Nums(n) => n,
            _ => &[],
        }
    }

    /// The strings of a string-valued parameter.
    pub fn strs(&self) -> &[String] {
        match &self.values {
            Values::Strs(s) => s,
            _ => &[],
        }
    }
}

/// Errors raised when a parameter does not have the type or shape the renderer needs.
#[derive(Debug, thiserror::Error)]
#[error("{loc}: {msg}")]
pub struct ParamError {
    /// Where the parameter was written.
    pub loc: Loc,
    /// What is wrong with it.
    pub msg: String,
}

/// The parameters of one directive.
#[derive(Clone, Debug, Default)]
pub struct ParamSet {
    /// The parameters, in file order.
    pub params: Vec<Param>,
}

macro_rules! one_getter {
    ($fn:ident, $ty:ty, $($pt:expr),+ ; $conv:expr) => {
        /// Look up a single value of this type; `default` if the parameter is absent.
        pub fn $fn(&self, name: &str, default: $ty) -> Result<$ty, ParamError> {
            match self.find(name, &[$($pt),+])? {
                None => Ok(default),
                Some(p) => {
                    let f: fn(&Param) -> Option<$ty> = $conv;
                    f(p).ok_or_else(|| ParamError {
                        loc: p.loc.clone(),
                        msg: format!("parameter '{}' must have exactly one value", p.name),
                    })
                }
            }
        }
    };
}

impl ParamSet {
    /// Add a parameter; a repeated name replaces the earlier one (as in pbrt-v4).
    pub fn push(&mut self, p: Param) {
        self.params.retain(|q| q.name != p.name);
        self.params.push(p);
    }

    /// Find a parameter by name, checking that its type is one of `types`.
    pub fn find(&self, name: &str, types: &[ParamType]) -> Result<Option<&Param>, ParamError> {
        match self.params.iter().find(|p| p.name == name) {
            None => Ok(None),
            Some(p) if types.contains(&p.ty) => {
                p.mark_used();
                Ok(Some(p))
            }
            Some(p) => {
                p.mark_used();
                let want: Vec<_> = types.iter().map(|t| t.name()).collect();
                Err(ParamError {
                    loc: p.loc.clone(),
                    msg: format!(
                        "parameter '{}' is declared '{}', expected {}",
                        name,
                        p.ty.name(),
                        want.join(" or ")
                    ),
                })
            }
        }
    }

    /// The parameter of that name, whatever its type (marks it used).
    pub fn get_any(&self, name: &str) -> Option<&Param> {
        let p = self.params.iter().find(|p| p.name == name)?;
        p.mark_used();
        Some(p)
    }

    /// Whether a parameter of that name exists (does not mark it used).
    pub fn has(&self, name: &str) -> bool {
        self.params.iter().any(|p| p.name == name)
    }

    one_getter!(float, f32, ParamType::Float ; |p| one(p.nums()).map(|v| v as f32));
    one_getter!(int, i64, ParamType::Integer ; |p| one(p.nums()).map(|v| v as i64));
    one_getter!(boolean, bool, ParamType::Bool ; |p| match &p.values {
        Values::Bools(b) if b.len() == 1 => Some(b[0]),
        _ => None,
    });
    one_getter!(point3, Vec3, ParamType::Point3 ; |p| vec3s(p.nums()).filter(|v| v.len() == 1).map(|v| v[0]));
    one_getter!(vector3, Vec3, ParamType::Vector3, ParamType::Normal3 ; |p| vec3s(p.nums()).filter(|v| v.len() == 1).map(|v| v[0]));

    /// Look up a single string.
    pub fn string(&self, name: &str) -> Result<Option<(&str, &Loc)>, ParamError> {
        match self.find(name, &[ParamType::String])? {
            None => Ok(None),
            Some(p) => match p.strs() {
                [s] => Ok(Some((s.as_str(), &p.loc))),
                _ => Err(ParamError {
                    loc: p.loc.clone(),
                    msg: format!("parameter '{}' must have exactly one value", p.name),
                }),
            },
        }
    }

    /// Look up a string, with a default.
    pub fn string_or(&self, name: &str, default: &str) -> Result<String, ParamError> {
        Ok(self
            .string(name)?
            .map(|(s, _)| s.to_string())
            .unwrap_or_else(|| default.to_string()))
    }

    /// All the values of a float parameter.
    pub fn floats(&self, name: &str) -> Result<Option<(Vec<f32>, &Loc)>, ParamError> {
        Ok(self
            .find(name, &[ParamType::Float])?
            .map(|p| (p.nums().iter().map(|&v| v as f32).collect(), &p.loc)))
    }

    /// All the values of an integer parameter.
    pub fn ints(&self, name: &str) -> Result<Option<(Vec<i64>, &Loc)>, ParamError> {
        Ok(self
            .find(name, &[ParamType::Integer])?
            .map(|p| (p.nums().iter().map(|&v| v as i64).collect(), &p.loc)))
    }

    /// All the values of a string parameter.
    pub fn strings(&self, name: &str) -> Result<Option<(&[String], &Loc)>, ParamError> {
        Ok(self
            .find(name, &[ParamType::String])?
            .map(|p| (p.strs(), &p.loc)))
    }

    /// All the values of a point3 parameter.
    pub fn point3s(&self, name: &str) -> Result<Option<(Vec<Vec3>, &Loc)>, ParamError> {
        Ok(self
            .find(name, &[ParamType::Point3])?
            .map(|p| (vec3s(p.nums()).unwrap_or_default(), &p.loc)))
    }

    /// All the values of a normal3 (or vector3) parameter.
    pub fn normals(&self, name: &str) -> Result<Option<(Vec<Vec3>, &Loc)>, ParamError> {
        Ok(self
            .find(name, &[ParamType::Normal3, ParamType::Vector3])?
            .map(|p| (vec3s(p.nums()).unwrap_or_default(), &p.loc)))
    }

    /// All the values of a point2 parameter (texture coordinates). pbrt-v3 files spell
    /// uv as a flat `float uv` list, which is accepted too.
    pub fn point2s(&self, name: &str) -> Result<Option<(Vec<Vec2>, &Loc)>, ParamError> {
        match self.find(
            name,
            &[ParamType::Point2, ParamType::Vector2, ParamType::Float],
        )? {
            None => Ok(None),
            Some(p) => {
                let n = p.nums();
                if !n.len().is_multiple_of(2) {
                    return Err(ParamError {
                        loc: p.loc.clone(),
                        msg: format!("parameter '{}' needs an even number of values", p.name),
                    });
                }
                let v = n
                    .chunks_exact(2)
                    .map(|c| Vec2::new(c[0] as f32, c[1] as f32))
                    .collect();
                Ok(Some((v, &p.loc)))
            }
        }
    }

    /// Parameters nobody read, for "unused parameter" warnings.
    pub fn unused(&self) -> impl Iterator<Item = &Param> {
        self.params.iter().filter(|p| !p.was_used())
    }
}

fn one(v: &[f64]) -> Option<f64> {
    if v.len() == 1 { Some(v[0]) } else { None }
}

fn vec3s(v: &[f64]) -> Option<Vec<Vec3>> {
    if !v.len().is_multiple_of(3) {
        return None;
    }
    Some(
        v.chunks_exact(3)
            .map(|c| Vec3::new(c[0] as f32, c[1] as f32, c[2] as f32))
            .collect(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn param(decl: &str, v: Values) -> Result<Param, ParseError> {
        Param::new(decl, v, Loc::none())
    }

    #[test]
    fn typed_lookup_and_usage() {
        let mut ps = ParamSet::default();
        ps.push(param("float radius", Values::Nums(vec![2.0])).unwrap());
        ps.push(param("point3 P", Values::Nums(vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0])).unwrap());
        ps.push(param("bool twosided", Values::Strs(vec!["true".into()])).unwrap());
        ps.push(param("string foo", Values::Strs(vec!["bar".into()])).unwrap());
        assert_eq!(ps.float("radius", 1.0).unwrap(), 2.0);
        assert_eq!(ps.float("missing", 7.0).unwrap(), 7.0);
        assert!(ps.boolean("twosided", false).unwrap());
        let (p, _) = ps.point3s("P").unwrap().unwrap();
        assert_eq!(p, vec![Vec3::new(0.0, 1.0, 2.0), Vec3::new(3.0, 4.0, 5.0)]);
        let unused: Vec<_> = ps.unused().map(|p| p.name.clone()).collect();
        assert_eq!(unused, vec!["foo".to_string()]);
        let e = ps.int("radius", 0).unwrap_err();
        assert!(
            e.msg.contains("declared 'float', expected integer"),
            "{}",
            e.msg
        );
    }

    #[test]
    fn bad_declarations() {
        assert!(param("floaty radius", Values::Nums(vec![1.0])).is_err());
        assert!(param("radius", Values::Nums(vec![1.0])).is_err());
        assert!(param("point3 P", Values::Nums(vec![1.0, 2.0])).is_err());
        assert!(param("integer n", Values::Nums(vec![1.5])).is_err());
        assert!(param("float x", Values::Strs(vec!["a".into()])).is_err());
        assert!(param("bool b", Values::Strs(vec!["yes".into()])).is_err());
    }
}
