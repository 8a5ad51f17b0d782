//! Ascii data decoding. The data is treated as a whitespace-separated token stream (records
//! need not be one per line), with line tracking for error messages.

use glam::{Vec2, Vec3};

use super::header::{Element, Header, Layout, PropKind, ScalarType};
use super::{FaceSink, PlyError, PlyMesh};

struct Tokens<'a> {
    d: &'a [u8],
    p: usize,
    /// 1-based file line of the current position.
    line: usize,
    file: &'a str,
}

#[inline]
fn is_space(b: u8) -> bool {
    matches!(b, b' ' | b'\t' | b'\r' | b'\n' | 0x0b | 0x0c)
}

impl<'a> Tokens<'a> {
    #[inline]
    fn next(&mut self) -> Option<&'a [u8]> {
        while let Some(&b) = self.d.get(self.p) {
            if !is_space(b) {
                break;
            }
            if b == b'\n' {
                self.line += 1;
            }
            self.p += 1;
        }
        let start = self.p;
        while self.p < self.d.len() && !is_space(self.d[self.p]) {
            self.p += 1;
        }
        (self.p > start).then(|| &self.d[start..self.p])
    }

    fn err(&self, msg: String) -> PlyError {
        PlyError::Ascii {
            file: self.file.to_string(),
            line: self.line,
            msg,
        }
    }

    /// Next token of record `index` of `el`, or an end-of-data error.
    #[inline]
    fn need(&mut self, el: &Element, index: usize) -> Result<&'a [u8], PlyError> {
        match self.next() {
            Some(t) => Ok(t),
            None => Err(self.err(format!(
                "unexpected end of data in {} {index} of {}",
                el.name, el.count
            ))),
        }
    }

    fn bad_value(
        &self,
        el: &Element,
        index: usize,
        prop: usize,
        tok: &[u8],
        ty: ScalarType,
    ) -> PlyError {
        let p = &el.props[prop];
        self.err(format!(
            "{} {index}, property \"{}\": cannot parse \"{}\" as {}",
            el.name,
            p.name,
            String::from_utf8_lossy(tok),
            ty.name()
        ))
    }
}

/// Parses a decimal integer (optional sign, at most 18 digits, so it cannot overflow).
fn parse_int(t: &[u8]) -> Option<i64> {
    let (neg, digits) = match t.first()? {
        b'-' => (true, &t[1..]),
        b'+' => (false, &t[1..]),
        _ => (false, t),
    };
    if digits.is_empty() || digits.len() > 18 {
        return None;
    }
    let mut v = 0i64;
    for &c in digits {
        if !c.is_ascii_digit() {
            return None;
        }
        v = v * 10 + i64::from(c - b'0');
    }
    Some(if neg { -v } else { v })
}

/// Parses an integer token and checks it fits `ty`.
fn parse_int_as(t: &[u8], ty: ScalarType) -> Option<i64> {
    let v = parse_int(t)?;
    let (lo, hi) = ty.int_range();
    (lo..=hi).contains(&v).then_some(v)
}

fn parse_value(t: &[u8], ty: ScalarType) -> Option<f32> {
    match ty {
        ScalarType::F32 => std::str::from_utf8(t).ok()?.parse::<f32>().ok(),
        ScalarType::F64 => Some(std::str::from_utf8(t).ok()?.parse::<f64>().ok()? as f32),
        _ => parse_int_as(t, ty).map(|v| v as f32),
    }
}

/// Decodes all elements of an ascii file; `data` starts right after the header.
pub(super) fn decode(
    data: &[u8],
    h: &Header,
    layout: &Layout,
    file: &str,
) -> Result<PlyMesh, PlyError> {
    let mut t = Tokens {
        d: data,
        p: 0,
        line: h.end_line + 1,
        file,
    };
    let has_fi = layout.face.as_ref().is_some_and(|f| f.face_index.is_some());
    let mut sink = FaceSink::new(layout.vertex_count, has_fi, file);
    let mut pos = Vec::new();
    let mut nrm = layout.vertex.normal.map(|_| Vec::new());
    let mut uvs = layout.vertex.uv.map(|_| Vec::new());
    let mut buf: Vec<u32> = Vec::new();
    for (ei, el) in h.elements.iter().enumerate() {
        let is_face = layout.face.as_ref().is_some_and(|f| f.elem == ei);
        if ei == layout.vertex.elem {
            vertices(&mut t, el, layout, &mut pos, &mut nrm, &mut uvs)?;
        } else if is_face {
            faces(&mut t, el, layout, &mut sink, &mut buf)?;
        } else if !el.props.is_empty() {
            // (An element without properties has no data, whatever its count.)
            for i in 0..el.count {
                for pi in 0..el.props.len() {
                    if let PropKind::List { count, .. } = el.props[pi].kind {
                        let n = list_count(&mut t, el, i, pi, count)?;
                        for _ in 0..n {
                            t.need(el, i)?;
                        }
                    } else {
                        t.need(el, i)?;
                    }
                }
            }
        }
    }
    Ok(sink.finish(pos, nrm, uvs))
}

/// Reads the count token of list property `pi`.
fn list_count(
    t: &mut Tokens,
    el: &Element,
    i: usize,
    pi: usize,
    ty: ScalarType,
) -> Result<usize, PlyError> {
    let tok = t.need(el, i)?;
    parse_int_as(tok, ty)
        .and_then(|n| usize::try_from(n).ok())
        .ok_or_else(|| t.bad_value(el, i, pi, tok, ty))
}

fn vertices(
    t: &mut Tokens,
    el: &Element,
    layout: &Layout,
    pos: &mut Vec<Vec3>,
    nrm: &mut Option<Vec<Vec3>>,
    uvs: &mut Option<Vec<Vec2>>,
) -> Result<(), PlyError> {
    // Slot of each property in `vals`: 0..3 position, 3..6 normal, 6..8 uv, none = skip.
    let mut slot: Vec<Option<usize>> = vec![None; el.props.len()];
    let vl = &layout.vertex;
    for (c, &i) in vl.pos.iter().enumerate() {
        slot[i] = Some(c);
    }
    for (c, &i) in vl.normal.iter().flatten().enumerate() {
        slot[i] = Some(3 + c);
    }
    for (c, &i) in vl.uv.iter().flatten().enumerate() {
        slot[i] = Some(6 + c);
    }
    let types: Vec<ScalarType> = el
        .props
        .iter()
        .map(|p| match p.kind {
            PropKind::Scalar(s) => s,
            PropKind::List { item, .. } => item, // rejected by Layout::new
        })
        .collect();
    // Each value takes at least 2 bytes (digit and separator): bounds garbage counts.
    let cap = el.count.min(t.d.len() / (2 * el.props.len().max(1)) + 1);
    pos.reserve(cap);
    if let Some(v) = nrm {
        v.reserve(cap);
    }
    if let Some(v) = uvs {
        v.reserve(cap);
    }
    let mut vals = [0f32; 8];
    for i in 0..el.count {
        for (pi, s) in slot.iter().enumerate() {
            let tok = t.need(el, i)?;
            if let Some(s) = *s {
                vals[s] = parse_value(tok, types[pi])
                    .ok_or_else(|| t.bad_value(el, i, pi, tok, types[pi]))?;
            }
        }
        pos.push(Vec3::new(vals[0], vals[1], vals[2]));
        if let Some(v) = nrm {
            v.push(Vec3::new(vals[3], vals[4], vals[5]));
        }
        if let Some(v) = uvs {
            v.push(Vec2::new(vals[6], vals[7]));
        }
    }
    Ok(())
}

fn faces(
    t: &mut Tokens,
    el: &Element,
    layout: &Layout,
    sink: &mut FaceSink,
    buf: &mut Vec<u32>,
) -> Result<(), PlyError> {
    let Some(fl) = &layout.face else {
        return Ok(());
    };
    sink.reserve(el.count.min(t.d.len() / 8 + 1));
    for f in 0..el.count {
        for (pi, prop) in el.props.iter().enumerate() {
            match prop.kind {
                PropKind::List { count, item } => {
                    let n = list_count(t, el, f, pi, count)?;
                    if pi != fl.indices {
                        for _ in 0..n {
                            t.need(el, f)?;
                        }
                        continue;
                    }
                    buf.clear();
                    for _ in 0..n {
                        let tok = t.need(el, f)?;
                        let v = parse_int_as(tok, item)
                            .ok_or_else(|| t.bad_value(el, f, pi, tok, item))?;
                        buf.push(sink.check_index(f, v)?);
                    }
                    sink.push_face(f, buf)?;
                }
                PropKind::Scalar(ty) => {
                    let tok = t.need(el, f)?;
                    if fl.face_index == Some(pi) {
                        let v =
                            parse_int_as(tok, ty).ok_or_else(|| t.bad_value(el, f, pi, tok, ty))?;
                        sink.push_face_index(f, v)?;
                    }
                }
            }
        }
    }
    Ok(())
}
