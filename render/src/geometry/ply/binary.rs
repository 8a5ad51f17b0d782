//! Binary (little- and big-endian) data decoding. Byte order is a const generic and every
//! per-value read is monomorphised on its scalar type; the type dispatch happens once per
//! property (vertices) or once per face (general face path), never per value.

use glam::{Vec2, Vec3};

use super::header::{Element, FaceLayout, Header, Layout, PropKind, ScalarType, VertexLayout};
use super::{FaceSink, PlyError, PlyMesh};

/// A fixed-size scalar readable from raw bytes in either byte order.
trait Scalar: Copy {
    const SIZE: usize;
    /// Reads from the first `SIZE` bytes of `b` (the caller guarantees the length).
    fn read<const BE: bool>(b: &[u8]) -> Self;
    fn to_f32(self) -> f32;
    fn to_i64(self) -> i64;
}

macro_rules! impl_scalar {
    ($($t:ty),*) => {$(
        impl Scalar for $t {
            const SIZE: usize = size_of::<$t>();
            #[inline(always)]
            fn read<const BE: bool>(b: &[u8]) -> Self {
                let mut a = [0u8; size_of::<$t>()];
                a.copy_from_slice(&b[..size_of::<$t>()]);
                if BE { <$t>::from_be_bytes(a) } else { <$t>::from_le_bytes(a) }
            }
            #[inline(always)]
            fn to_f32(self) -> f32 { self as f32 }
            #[inline(always)]
            fn to_i64(self) -> i64 { self as i64 }
        }
    )*};
}
impl_scalar!(i8, u8, i16, u16, i32, u32, f32, f64);

/// Calls `$f::<T, BE>($args)` with `T` the Rust type of the PLY scalar type `$ty`.
macro_rules! with_type {
    ($ty:expr, $f:ident, $be:ident, $($args:expr),*) => {
        match $ty {
            ScalarType::I8 => $f::<i8, $be>($($args),*),
            ScalarType::U8 => $f::<u8, $be>($($args),*),
            ScalarType::I16 => $f::<i16, $be>($($args),*),
            ScalarType::U16 => $f::<u16, $be>($($args),*),
            ScalarType::I32 => $f::<i32, $be>($($args),*),
            ScalarType::U32 => $f::<u32, $be>($($args),*),
            ScalarType::F32 => $f::<f32, $be>($($args),*),
            ScalarType::F64 => $f::<f64, $be>($($args),*),
        }
    };
}

fn int_of<T: Scalar, const BE: bool>(b: &[u8]) -> i64 {
    T::read::<BE>(b).to_i64()
}

/// Reads one integer-valued scalar at `p`, or `None` if the data ends first.
#[inline]
fn read_int<const BE: bool>(data: &[u8], p: usize, ty: ScalarType) -> Option<i64> {
    let b = data.get(p..p.checked_add(ty.size())?)?;
    Some(with_type!(ty, int_of, BE, b))
}

fn truncated(file: &str, el: &Element, index: usize, needed: usize) -> PlyError {
    PlyError::Truncated {
        file: file.to_string(),
        element: el.name.clone(),
        index,
        count: el.count,
        needed,
    }
}

/// Bytes missing when `want` bytes are needed at `p` in `data`.
fn missing(data: &[u8], p: usize, want: usize) -> usize {
    p.saturating_add(want).saturating_sub(data.len())
}

/// Decodes all elements of a binary file; `data` starts right after the header.
pub(super) fn decode<const BE: bool>(
    data: &[u8],
    h: &Header,
    layout: &Layout,
    file: &str,
) -> Result<PlyMesh, PlyError> {
    let has_fi = layout.face.as_ref().is_some_and(|f| f.face_index.is_some());
    let mut sink = FaceSink::new(layout.vertex_count, has_fi, file);
    let mut verts = (Vec::new(), None, None);
    let mut p = 0usize;
    for (ei, el) in h.elements.iter().enumerate() {
        p = match &layout.face {
            Some(fl) if fl.elem == ei => faces::<BE>(data, p, el, fl, &mut sink)?,
            _ if ei == layout.vertex.elem => {
                let (v, np) = vertices::<BE>(data, p, el, &layout.vertex, file)?;
                verts = v;
                np
            }
            _ => skip_element::<BE>(data, p, el, file)?,
        };
    }
    Ok(sink.finish(verts.0, verts.1, verts.2))
}

/// Per-property byte offsets and the record size, if the element has no list properties.
fn fixed_layout(el: &Element) -> Option<(Vec<usize>, usize)> {
    let mut offsets = Vec::with_capacity(el.props.len());
    let mut stride = 0usize;
    for p in &el.props {
        offsets.push(stride);
        match p.kind {
            PropKind::Scalar(t) => stride += t.size(),
            PropKind::List { .. } => return None,
        }
    }
    Some((offsets, stride))
}

type Vertices = (Vec<Vec3>, Option<Vec<Vec3>>, Option<Vec<Vec2>>);

fn vertices<const BE: bool>(
    data: &[u8],
    p: usize,
    el: &Element,
    vl: &VertexLayout,
    file: &str,
) -> Result<(Vertices, usize), PlyError> {
    let Some((offsets, stride)) = fixed_layout(el) else {
        // Layout::new rejects list properties in the vertex element.
        return Err(PlyError::Header {
            file: file.to_string(),
            line: el.line,
            msg: "list property in the vertex element".into(),
        });
    };
    // stride >= 3: x, y and z exist.
    let avail = data.len().saturating_sub(p);
    let full = avail / stride;
    if full < el.count {
        return Err(truncated(file, el, full, stride - (avail - full * stride)));
    }
    let n = el.count;
    let vd = &data[p..p + n * stride];
    let ty = |i: usize| match el.props[i].kind {
        PropKind::Scalar(t) => t,
        PropKind::List { item, .. } => item,
    };
    let f32_at = |i: usize, off: usize| ty(i) == ScalarType::F32 && offsets[i] == off;
    let packed3 = |ids: [usize; 3], off: usize| (0..3).all(|c| f32_at(ids[c], off + 4 * c));
    let packed2 = |ids: [usize; 2], off: usize| (0..2).all(|c| f32_at(ids[c], off + 4 * c));
    let verts = if !BE && packed3(vl.pos, 0) {
        match (vl.normal, vl.uv, stride) {
            (None, None, 12) => Some(packed::<12, false, false>(vd)),
            (Some(nm), None, 24) if packed3(nm, 12) => Some(packed::<24, true, false>(vd)),
            (None, Some(uv), 20) if packed2(uv, 12) => Some(packed::<20, false, true>(vd)),
            (Some(nm), Some(uv), 32) if packed3(nm, 12) && packed2(uv, 24) => {
                Some(packed::<32, true, true>(vd))
            }
            _ => None,
        }
    } else {
        None
    };
    let verts = verts.unwrap_or_else(|| {
        let field = |i: usize| (offsets[i], ty(i));
        let mut pos = vec![Vec3::ZERO; n];
        fill::<BE>(
            vd,
            stride,
            &vl.pos.map(field),
            bytemuck::cast_slice_mut(&mut pos),
        );
        let nrm = vl.normal.map(|ids| {
            let mut v = vec![Vec3::ZERO; n];
            fill::<BE>(
                vd,
                stride,
                &ids.map(field),
                bytemuck::cast_slice_mut(&mut v),
            );
            v
        });
        let uv = vl.uv.map(|ids| {
            let mut v = vec![Vec2::ZERO; n];
            fill::<BE>(
                vd,
                stride,
                &ids.map(field),
                bytemuck::cast_slice_mut(&mut v),
            );
            v
        });
        (pos, nrm, uv)
    });
    Ok((verts, p + n * stride))
}

/// Fast path for the packed little-endian all-`float` layouts `x y z [nx ny nz] [u v]`
/// with no other properties: records are fixed-size arrays, so every read has a constant
/// offset and needs no bounds check.
fn packed<const S: usize, const N: bool, const UV: bool>(vd: &[u8]) -> Vertices {
    let (recs, _) = vd.as_chunks::<S>();
    #[inline(always)]
    fn f<const S: usize>(r: &[u8; S], o: usize) -> f32 {
        f32::from_le_bytes([r[o], r[o + 1], r[o + 2], r[o + 3]])
    }
    let pos = recs
        .iter()
        .map(|r| Vec3::new(f(r, 0), f(r, 4), f(r, 8)))
        .collect();
    let nrm = N.then(|| {
        recs.iter()
            .map(|r| Vec3::new(f(r, 12), f(r, 16), f(r, 20)))
            .collect()
    });
    let uo = if N { 24 } else { 12 };
    let uv = UV.then(|| {
        recs.iter()
            .map(|r| Vec2::new(f(r, uo), f(r, uo + 4)))
            .collect()
    });
    (pos, nrm, uv)
}

/// Decodes the components `fields` (offset, type) of every record into the interleaved
/// `out` (`fields.len()` floats per record), one monomorphised pass per component.
fn fill<const BE: bool>(vd: &[u8], stride: usize, fields: &[(usize, ScalarType)], out: &mut [f32]) {
    let width = fields.len();
    for (comp, &(off, ty)) in fields.iter().enumerate() {
        with_type!(ty, component, BE, vd, stride, off, out, width, comp);
    }
}

fn component<T: Scalar, const BE: bool>(
    vd: &[u8],
    stride: usize,
    off: usize,
    out: &mut [f32],
    width: usize,
    comp: usize,
) {
    for (rec, o) in vd.chunks_exact(stride).zip(out.chunks_exact_mut(width)) {
        o[comp] = T::read::<BE>(&rec[off..off + T::SIZE]).to_f32();
    }
}

fn faces<const BE: bool>(
    data: &[u8],
    p: usize,
    el: &Element,
    fl: &FaceLayout,
    sink: &mut FaceSink,
) -> Result<usize, PlyError> {
    // Bound the reservation by what the remaining bytes could hold (garbage counts).
    let min_rec: usize = el
        .props
        .iter()
        .map(|p| match p.kind {
            PropKind::Scalar(t) => t.size(),
            PropKind::List { count, .. } => count.size(),
        })
        .sum();
    sink.reserve(el.count.min(data.len().saturating_sub(p) / min_rec.max(1)));

    let (ct, it) = match el.props[fl.indices].kind {
        PropKind::List { count, item } => (count, item),
        PropKind::Scalar(t) => (t, t), // rejected by Layout::new
    };
    let scalar_i32 = |i: usize| {
        matches!(
            el.props[i].kind,
            PropKind::Scalar(ScalarType::I32 | ScalarType::U32)
        )
    };
    let fast = fl.indices == 0
        && ct.size() == 1
        && matches!(it, ScalarType::I32 | ScalarType::U32)
        && match (el.props.len(), fl.face_index) {
            (1, None) => true,
            (2, Some(1)) => scalar_i32(1),
            _ => false,
        };
    if !fast {
        return faces_general::<BE>(data, p, el, fl, sink);
    }
    let signed = (
        ct == ScalarType::I8,
        it == ScalarType::I32,
        el.props.get(1).map(|p| p.kind) == Some(PropKind::Scalar(ScalarType::I32)),
    );
    if fl.face_index.is_some() {
        faces_fast::<BE, true>(data, p, el, signed, sink)
    } else {
        faces_fast::<BE, false>(data, p, el, signed, sink)
    }
}

/// Tight loop for faces made of a 1-byte count and 4-byte indices, optionally followed by
/// a 4-byte `face_indices`. `signed` = (count is char, indices are int, face index is int).
fn faces_fast<const BE: bool, const FI: bool>(
    data: &[u8],
    mut p: usize,
    el: &Element,
    signed: (bool, bool, bool),
    sink: &mut FaceSink,
) -> Result<usize, PlyError> {
    let (count_signed, idx_signed, fi_signed) = signed;
    // Layout::new guarantees nv <= u32::MAX; an `int` index can never exceed i32::MAX, so
    // negative values (large as u32) fail this single comparison too.
    let limit = if idx_signed {
        sink.nv.min(1 << 31) as u32
    } else {
        sink.nv as u32
    };
    let wide = |v: u32| {
        if idx_signed {
            v as i32 as i64
        } else {
            v as i64
        }
    };
    let tail = if FI { 4 } else { 0 };
    let mut buf: Vec<u32> = Vec::with_capacity(16);
    for f in 0..el.count {
        let Some(&c) = data.get(p) else {
            return Err(truncated(sink.file, el, f, 1));
        };
        if count_signed && c >= 128 {
            return Err(sink.bad_face(f, format!("has {} vertices", c as i8)));
        }
        let n = c as usize;
        let len = 1 + 4 * n + tail;
        let Some(r) = data.get(p..p + len) else {
            return Err(truncated(sink.file, el, f, missing(data, p, len)));
        };
        if n == 3 {
            let (a, b, c) = (
                u32::read::<BE>(&r[1..5]),
                u32::read::<BE>(&r[5..9]),
                u32::read::<BE>(&r[9..13]),
            );
            if a >= limit || b >= limit || c >= limit {
                let bad = [a, b, c].into_iter().find(|&v| v >= limit).unwrap_or(a);
                return Err(sink.index_error(f, wide(bad)));
            }
            sink.tri.extend_from_slice(&[a, b, c]);
        } else {
            buf.clear();
            for k in 0..n {
                let v = u32::read::<BE>(&r[1 + 4 * k..]);
                if v >= limit {
                    return Err(sink.index_error(f, wide(v)));
                }
                buf.push(v);
            }
            sink.push_face(f, &buf)?;
        }
        if FI {
            let v = u32::read::<BE>(&r[len - 4..]);
            let v = if fi_signed { v as i32 as i64 } else { v as i64 };
            sink.push_face_index(f, v)?;
        }
        p += len;
    }
    Ok(p)
}

/// Reads `n` indices of type `T` starting at `b` into `buf`, range-checking each.
fn index_list<T: Scalar, const BE: bool>(
    b: &[u8],
    face: usize,
    sink: &FaceSink,
    buf: &mut Vec<u32>,
) -> Result<(), PlyError> {
    buf.clear();
    for chunk in b.chunks_exact(T::SIZE) {
        buf.push(sink.check_index(face, T::read::<BE>(chunk).to_i64())?);
    }
    Ok(())
}

/// Any face layout: properties in any order, any integer types, extra properties.
fn faces_general<const BE: bool>(
    data: &[u8],
    mut p: usize,
    el: &Element,
    fl: &FaceLayout,
    sink: &mut FaceSink,
) -> Result<usize, PlyError> {
    let mut buf: Vec<u32> = Vec::with_capacity(16);
    for f in 0..el.count {
        for (pi, prop) in el.props.iter().enumerate() {
            match prop.kind {
                PropKind::Scalar(t) => {
                    if fl.face_index == Some(pi) {
                        let v = read_int::<BE>(data, p, t).ok_or_else(|| {
                            truncated(sink.file, el, f, missing(data, p, t.size()))
                        })?;
                        sink.push_face_index(f, v)?;
                    } else if p + t.size() > data.len() {
                        return Err(truncated(sink.file, el, f, missing(data, p, t.size())));
                    }
                    p += t.size();
                }
                PropKind::List { count, item } => {
                    let (n, bytes) = list_len::<BE>(data, &mut p, count, item, el, f, sink.file)?;
                    if pi == fl.indices {
                        if n < 3 {
                            return Err(
                                sink.bad_face(f, format!("has {n} vertices (need at least 3)"))
                            );
                        }
                        let b = &data[p..p + bytes];
                        with_type!(item, index_list, BE, b, f, sink, &mut buf)?;
                        sink.push_face(f, &buf)?;
                    }
                    p += bytes;
                }
            }
        }
    }
    Ok(p)
}

/// Reads a list count at `*p` (advancing past it) and checks that the list's items are
/// present; returns (item count, item bytes).
fn list_len<const BE: bool>(
    data: &[u8],
    p: &mut usize,
    count: ScalarType,
    item: ScalarType,
    el: &Element,
    index: usize,
    file: &str,
) -> Result<(usize, usize), PlyError> {
    let n = read_int::<BE>(data, *p, count)
        .ok_or_else(|| truncated(file, el, index, missing(data, *p, count.size())))?;
    *p += count.size();
    let Ok(n) = usize::try_from(n) else {
        return Err(PlyError::BadData {
            file: file.to_string(),
            element: el.name.clone(),
            index,
            msg: format!("negative list length {n}"),
        });
    };
    let bytes = n.saturating_mul(item.size());
    if bytes > data.len().saturating_sub(*p) {
        return Err(truncated(file, el, index, missing(data, *p, bytes)));
    }
    Ok((n, bytes))
}

/// Skips an element the mesh does not use.
fn skip_element<const BE: bool>(
    data: &[u8],
    mut p: usize,
    el: &Element,
    file: &str,
) -> Result<usize, PlyError> {
    if let Some((_, stride)) = fixed_layout(el) {
        if stride == 0 {
            return Ok(p);
        }
        let avail = data.len().saturating_sub(p);
        let full = avail / stride;
        if full < el.count {
            return Err(truncated(file, el, full, stride - (avail - full * stride)));
        }
        return Ok(p + el.count * stride);
    }
    for i in 0..el.count {
        for prop in &el.props {
            match prop.kind {
                PropKind::Scalar(t) => {
                    if p + t.size() > data.len() {
                        return Err(truncated(file, el, i, missing(data, p, t.size())));
                    }
                    p += t.size();
                }
                PropKind::List { count, item } => {
                    let (_, bytes) = list_len::<BE>(data, &mut p, count, item, el, i, file)?;
                    p += bytes;
                }
            }
        }
    }
    Ok(p)
}
