//! PLY header parsing and the mesh layout (which properties feed which mesh attribute)
//! derived from it. Everything here runs once per file, so clarity beats speed.

use super::PlyError;

/// Scalar types a PLY property can have.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum ScalarType {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl ScalarType {
    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "char" | "int8" => Self::I8,
            "uchar" | "uint8" => Self::U8,
            "short" | "int16" => Self::I16,
            "ushort" | "uint16" => Self::U16,
            "int" | "int32" => Self::I32,
            "uint" | "uint32" => Self::U32,
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            _ => return None,
        })
    }

    /// Size in bytes in the binary formats.
    pub(super) fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }

    /// Canonical PLY name, for messages.
    pub(super) fn name(self) -> &'static str {
        match self {
            Self::I8 => "char",
            Self::U8 => "uchar",
            Self::I16 => "short",
            Self::U16 => "ushort",
            Self::I32 => "int",
            Self::U32 => "uint",
            Self::F32 => "float",
            Self::F64 => "double",
        }
    }

    pub(super) fn is_int(self) -> bool {
        !matches!(self, Self::F32 | Self::F64)
    }

    /// Inclusive value range of an integer type (used by the ascii parser).
    pub(super) fn int_range(self) -> (i64, i64) {
        match self {
            Self::I8 => (i8::MIN.into(), i8::MAX.into()),
            Self::U8 => (0, u8::MAX.into()),
            Self::I16 => (i16::MIN.into(), i16::MAX.into()),
            Self::U16 => (0, u16::MAX.into()),
            Self::I32 => (i32::MIN.into(), i32::MAX.into()),
            Self::U32 => (0, u32::MAX.into()),
            Self::F32 | Self::F64 => (i64::MIN, i64::MAX),
        }
    }
}

/// Shape of one property: a single scalar or a counted list of scalars.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum PropKind {
    Scalar(ScalarType),
    List { count: ScalarType, item: ScalarType },
}

#[derive(Clone, Debug)]
pub(super) struct Property {
    pub name: String,
    pub kind: PropKind,
    /// Header line (1-based) that declared it.
    pub line: usize,
}

#[derive(Clone, Debug)]
pub(super) struct Element {
    pub name: String,
    pub count: usize,
    pub props: Vec<Property>,
    pub line: usize,
}

impl Element {
    /// Index of the first property named `name`.
    pub(super) fn find(&self, name: &str) -> Option<usize> {
        self.props.iter().position(|p| p.name == name)
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Format {
    Ascii,
    BinaryLe,
    BinaryBe,
}

#[derive(Clone, Debug)]
pub(super) struct Header {
    pub format: Format,
    pub elements: Vec<Element>,
    /// Byte offset of the first data byte.
    pub data_start: usize,
    /// Line number of `end_header`.
    pub end_line: usize,
}

/// Parses the header at the start of `bytes`.
pub(super) fn parse_header(bytes: &[u8], file: &str) -> Result<Header, PlyError> {
    let herr = |line: usize, msg: String| PlyError::Header {
        file: file.to_string(),
        line,
        msg,
    };
    let mut pos = 0usize;
    let mut line_no = 0usize;
    let mut format = None;
    let mut elements: Vec<Element> = Vec::new();
    loop {
        if pos >= bytes.len() {
            if line_no == 0 {
                return Err(PlyError::NotPly {
                    file: file.to_string(),
                });
            }
            return Err(herr(line_no, "missing end_header".into()));
        }
        line_no += 1;
        let rest = &bytes[pos..];
        let (raw, next) = match rest.iter().position(|&b| b == b'\n') {
            Some(i) => (&rest[..i], pos + i + 1),
            None => (rest, bytes.len()),
        };
        pos = next;
        let Ok(text) = std::str::from_utf8(raw) else {
            if line_no == 1 {
                return Err(PlyError::NotPly {
                    file: file.to_string(),
                });
            }
            return Err(herr(line_no, "header line is not valid UTF-8".into()));
        };
        let mut toks = text.split_ascii_whitespace();
        let Some(keyword) = toks.next() else {
            if line_no == 1 {
                return Err(PlyError::NotPly {
                    file: file.to_string(),
                });
            }
            continue; // tolerate blank header lines
        };
        if line_no == 1 {
            if keyword != "ply" || toks.next().is_some() {
                return Err(PlyError::NotPly {
                    file: file.to_string(),
                });
            }
            continue;
        }
        let args: Vec<&str> = toks.collect();
        match keyword {
            "comment" | "obj_info" => {}
            "format" => {
                if format.is_some() {
                    return Err(herr(line_no, "duplicate format line".into()));
                }
                if args.len() != 2 {
                    return Err(herr(
                        line_no,
                        "expected \"format <ascii|binary_little_endian|binary_big_endian> <version>\"".into(),
                    ));
                }
                format = Some(match args[0] {
                    "ascii" => Format::Ascii,
                    "binary_little_endian" => Format::BinaryLe,
                    "binary_big_endian" => Format::BinaryBe,
                    other => return Err(herr(line_no, format!("unknown format \"{other}\""))),
                });
            }
            "element" => {
                if args.len() != 2 {
                    return Err(herr(line_no, "expected \"element <name> <count>\"".into()));
                }
                let Ok(count) = args[1].parse::<usize>() else {
                    return Err(herr(line_no, format!("bad element count \"{}\"", args[1])));
                };
                elements.push(Element {
                    name: args[0].to_string(),
                    count,
                    props: Vec::new(),
                    line: line_no,
                });
            }
            "property" => {
                let Some(el) = elements.last_mut() else {
                    return Err(herr(line_no, "property before any element".into()));
                };
                let ty = |s: &str| {
                    ScalarType::parse(s)
                        .ok_or_else(|| herr(line_no, format!("unknown property type \"{s}\"")))
                };
                let (kind, name) = if args.first() == Some(&"list") {
                    if args.len() != 4 {
                        return Err(herr(
                            line_no,
                            "expected \"property list <count type> <item type> <name>\"".into(),
                        ));
                    }
                    let count = ty(args[1])?;
                    if !count.is_int() {
                        return Err(herr(
                            line_no,
                            format!("list count type \"{}\" is not an integer type", args[1]),
                        ));
                    }
                    (
                        PropKind::List {
                            count,
                            item: ty(args[2])?,
                        },
                        args[3],
                    )
                } else {
                    if args.len() != 2 {
                        return Err(herr(line_no, "expected \"property <type> <name>\"".into()));
                    }
                    (PropKind::Scalar(ty(args[0])?), args[1])
                };
                el.props.push(Property {
                    name: name.to_string(),
                    kind,
                    line: line_no,
                });
            }
            "end_header" => {
                if !args.is_empty() {
                    return Err(herr(line_no, "unexpected text after end_header".into()));
                }
                let Some(format) = format else {
                    return Err(herr(line_no, "no format line before end_header".into()));
                };
                return Ok(Header {
                    format,
                    elements,
                    data_start: pos,
                    end_line: line_no,
                });
            }
            other => return Err(herr(line_no, format!("unknown header keyword \"{other}\""))),
        }
    }
}

/// Where the vertex attributes live inside the vertex element (property indices).
#[derive(Clone, Debug)]
pub(super) struct VertexLayout {
    pub elem: usize,
    pub pos: [usize; 3],
    pub normal: Option<[usize; 3]>,
    pub uv: Option<[usize; 2]>,
}

/// Where the face data lives inside the face element (property indices).
#[derive(Clone, Debug)]
pub(super) struct FaceLayout {
    pub elem: usize,
    pub indices: usize,
    pub face_index: Option<usize>,
}

/// The mesh-level interpretation of a header: which element/property feeds what.
#[derive(Clone, Debug)]
pub(super) struct Layout {
    pub vertex: VertexLayout,
    pub face: Option<FaceLayout>,
    pub vertex_count: usize,
}

/// Texture coordinate property name pairs, in order of preference.
const UV_NAMES: [[&str; 2]; 4] = [
    ["u", "v"],
    ["s", "t"],
    ["texture_u", "texture_v"],
    ["texture_s", "texture_t"],
];

impl Layout {
    /// Finds the vertex and face elements and validates what the mesh decoder relies on.
    pub(super) fn new(h: &Header, file: &str) -> Result<Self, PlyError> {
        let herr = |line: usize, msg: String| PlyError::Header {
            file: file.to_string(),
            line,
            msg,
        };
        let mut vertex = None;
        let mut face = None;
        for (ei, el) in h.elements.iter().enumerate() {
            let slot = match el.name.as_str() {
                "vertex" => &mut vertex,
                "face" => &mut face,
                _ => continue,
            };
            if slot.is_some() {
                return Err(herr(el.line, format!("duplicate \"{}\" element", el.name)));
            }
            *slot = Some(ei);
        }
        let Some(vi) = vertex else {
            return Err(herr(h.end_line, "no \"vertex\" element".into()));
        };
        let vel = &h.elements[vi];
        if let Some(p) = vel
            .props
            .iter()
            .find(|p| matches!(p.kind, PropKind::List { .. }))
        {
            return Err(herr(
                p.line,
                format!(
                    "list property \"{}\" in the vertex element is not supported",
                    p.name
                ),
            ));
        }
        if vel.count > u32::MAX as usize {
            return Err(herr(
                vel.line,
                format!("{} vertices do not fit 32-bit indices", vel.count),
            ));
        }
        let mut pos = [0usize; 3];
        for (slot, name) in pos.iter_mut().zip(["x", "y", "z"]) {
            *slot = vel.find(name).ok_or_else(|| {
                herr(
                    vel.line,
                    format!("vertex element has no \"{name}\" property"),
                )
            })?;
        }
        let normal = match (vel.find("nx"), vel.find("ny"), vel.find("nz")) {
            (Some(a), Some(b), Some(c)) => Some([a, b, c]),
            _ => None,
        };
        let uv = UV_NAMES
            .iter()
            .find_map(|[u, v]| Some([vel.find(u)?, vel.find(v)?]));

        let face = match face {
            None => None,
            Some(fi) => {
                let fel = &h.elements[fi];
                let indices = fel
                    .find("vertex_indices")
                    .or_else(|| fel.find("vertex_index"))
                    .ok_or_else(|| {
                        herr(
                            fel.line,
                            "face element has no \"vertex_indices\" list property".into(),
                        )
                    })?;
                let ip = &fel.props[indices];
                match ip.kind {
                    PropKind::List { item, .. } if item.is_int() => {}
                    PropKind::List { .. } => {
                        return Err(herr(
                            ip.line,
                            format!("\"{}\" must have an integer item type", ip.name),
                        ));
                    }
                    PropKind::Scalar(_) => {
                        return Err(herr(ip.line, format!("\"{}\" must be a list", ip.name)));
                    }
                }
                let face_index = fel.find("face_indices");
                if let Some(i) = face_index {
                    let p = &fel.props[i];
                    if !matches!(p.kind, PropKind::Scalar(t) if t.is_int()) {
                        return Err(herr(
                            p.line,
                            "\"face_indices\" must be a scalar integer property".into(),
                        ));
                    }
                }
                Some(FaceLayout {
                    elem: fi,
                    indices,
                    face_index,
                })
            }
        };
        Ok(Self {
            vertex: VertexLayout {
                elem: vi,
                pos,
                normal,
                uv,
            },
            face,
            vertex_count: vel.count,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header_err(text: &str) -> (usize, String) {
        match parse_header(text.as_bytes(), "t.ply").and_then(|h| Layout::new(&h, "t.ply")) {
            Err(PlyError::Header { line, msg, .. }) => (line, msg),
            other => panic!("expected header error, got {other:?}"),
        }
    }

    #[test]
    fn parses_types_lists_and_data_offset() {
        let text = "ply\r\nformat binary_big_endian 1.0\r\ncomment hi\r\nobj_info x\r\n\
            element vertex 2\r\nproperty double x\r\nproperty int16 y\r\nproperty uint8 z\r\n\
            element face 1\r\nproperty list uchar uint vertex_indices\r\nend_header\r\nXYZ";
        let h = parse_header(text.as_bytes(), "t.ply").unwrap();
        assert_eq!(h.format, Format::BinaryBe);
        assert_eq!(h.end_line, 11);
        assert_eq!(&text.as_bytes()[h.data_start..], b"XYZ");
        assert_eq!(h.elements.len(), 2);
        assert_eq!(h.elements[0].count, 2);
        let kinds: Vec<_> = h.elements[0].props.iter().map(|p| p.kind).collect();
        assert_eq!(
            kinds,
            [
                PropKind::Scalar(ScalarType::F64),
                PropKind::Scalar(ScalarType::I16),
                PropKind::Scalar(ScalarType::U8)
            ]
        );
        assert_eq!(
            h.elements[1].props[0].kind,
            PropKind::List {
                count: ScalarType::U8,
                item: ScalarType::U32
            }
        );
    }

    #[test]
    fn header_errors_name_the_line() {
        let base = "ply\nformat ascii 1.0\nelement vertex 1\n";
        assert_eq!(
            header_err(&format!("{base}property float16 x\nend_header\n")),
            (4, "unknown property type \"float16\"".into())
        );
        assert_eq!(
            header_err(&format!(
                "{base}property float x\nproperty float y\nend_header\n"
            )),
            (3, "vertex element has no \"z\" property".into())
        );
        assert_eq!(
            header_err(&format!(
                "{base}property float x\nproperty list uchar float y\nend_header\n"
            )),
            (
                5,
                "list property \"y\" in the vertex element is not supported".into()
            )
        );
        assert_eq!(
            header_err("ply\nformat ascii 1.0\nelement vertex -3\n").0,
            3
        );
        assert_eq!(
            header_err("ply\nformat ascii 1.0\nelement vertex 0\nbogus\n"),
            (4, "unknown header keyword \"bogus\"".into())
        );
        assert_eq!(
            header_err("ply\nformat ascii 1.0\nelement vertex 0\n").1,
            "missing end_header"
        );
        assert!(matches!(
            parse_header(b"plyx\nformat ascii 1.0\n", "t.ply"),
            Err(PlyError::NotPly { .. })
        ));
        assert!(matches!(
            parse_header(b"", "t.ply"),
            Err(PlyError::NotPly { .. })
        ));
    }

    #[test]
    fn finds_uv_alternatives_and_normals() {
        let text = "ply\nformat ascii 1.0\nelement vertex 0\nproperty float texture_t\n\
            property float z\nproperty float y\nproperty float x\nproperty float texture_s\n\
            property float nx\nproperty float ny\nend_header\n";
        let h = parse_header(text.as_bytes(), "t").unwrap();
        let l = Layout::new(&h, "t").unwrap();
        assert_eq!(l.vertex.pos, [3, 2, 1]);
        assert_eq!(l.vertex.uv, Some([4, 0]));
        assert!(l.vertex.normal.is_none(), "nz is missing");
        assert!(l.face.is_none());
    }
}
