//! The records that move between services, and their compact, versioned wire form.
//!
//! Each field goes to its column of the payload ([`super::wire`]). Integers are LEB128
//! varints (ids are small and, sorted, delta-friendly), floats are raw little-endian
//! f32 (rays are continued bit-exactly), directions are octahedral codes when the path
//! tracer spawned them on its grid (always, but for shadow rays), and fields that a
//! record's flags say are implied (a fresh camera path's throughput, an infinite
//! `tmax`, an empty hit) are not written at all.

use crate::integrator::PathState;
use crate::world::PrimHit;
use glam::{UVec2, Vec2, Vec3};

use super::wire::Col;
pub use super::wire::{CodecError, Reader, Writer};

/// A non-negative distance rounded down to its top 16 bits (bfloat16).
fn t16(t: f32) -> u16 {
    if t.is_nan() || t <= 0.0 {
        return 0;
    }
    (t.to_bits() >> 16) as u16
}

/// The order of entries on the wire: instance, node (the analytic-only `NO_NODE`
/// first) and rounded distance.
fn entry_key(e: &Entry) -> (u32, u32, u16) {
    (e.inst, e.node.wrapping_add(1), t16(e.t))
}

/// The distance a [`t16`] stands for: never above the original.
fn f16_down(b: u16) -> f32 {
    f32::from_bits((b as u32) << 16)
}

/// A node still to visit: instance, node of the instance's BVH (`u32::MAX`: only its
/// analytic shapes), the distance at which the ray enters it, and the treelet that owns
/// the node.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Entry {
    /// Instance.
    pub inst: u32,
    /// Node, or `u32::MAX`.
    pub node: u32,
    /// Entry distance.
    pub t: f32,
    /// The treelet owning the node, looked up once where the entry is made (or
    /// received: the wire does not carry it, [`UNKNOWN_TREELET`] until the receiving
    /// worker fills it in from its scene index), not at every step of the traversal.
    pub treelet: u32,
}

/// [`Entry::treelet`] of an entry just decoded.
pub const UNKNOWN_TREELET: u32 = u32::MAX;

/// The closest hit found so far, and the treelet that holds its geometry.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HitRef {
    /// Distance.
    pub t: f32,
    /// Instance.
    pub inst: u32,
    /// Primitive.
    pub prim: PrimHit,
    /// Treelet holding the primitive's geometry (where the hit is shaded).
    pub treelet: u32,
}

/// A ray in flight: a path's next segment (closest hit) or a shadow ray (any hit), with
/// everything needed to continue it wherever it goes.
#[derive(Clone, Debug, PartialEq)]
pub struct RayMsg {
    /// Shadow ray (any hit) rather than a path segment.
    pub shadow: bool,
    /// The path's camera ray: origin and direction are those of
    /// [`crate::integrator::camera_path`] for its pixel and sample, so the wire carries
    /// neither (they decode as NaN; the receiving worker makes them again).
    pub camera: bool,
    /// Origin.
    pub o: Vec3,
    /// Direction (shadow rays: to the light point, not normalised).
    pub d: Vec3,
    /// End of the ray (exclusive).
    pub tmax: f32,
    /// The path (for shadow rays: pixel, sample and weight are what matter).
    pub path: PathState,
    /// Shadow rays: the contribution if unoccluded.
    pub l: Vec3,
    /// The top level has been visited (entries hold what is left).
    pub started: bool,
    /// Traversal is finished; the hit is to be shaded at its treelet.
    pub done: bool,
    /// Best hit so far.
    pub hit: Option<HitRef>,
    /// Nodes still to visit.
    pub entries: Vec<Entry>,
}

impl RayMsg {
    /// Put the entries in the order the wire writes them (instance, node, distance), so
    /// that encoding needs no sorted copy. Traversal does not depend on their order
    /// beyond what a received ray has anyway: a decoded ray's entries are in this order.
    pub fn sort_entries(&mut self) {
        self.entries.sort_unstable_by_key(entry_key);
    }
}

/// A finished path hit to be shaded by the Shade service (its material's textures are
/// not in the hit's treelet): the world-space surface and the path.
#[derive(Clone, Debug, PartialEq)]
pub struct HitMsg {
    /// The surface.
    pub geom: crate::geometry::SurfaceGeom,
    /// Material.
    pub material: u32,
    /// Light of the surface, if emissive.
    pub light: Option<u32>,
    /// Incoming ray.
    pub o: Vec3,
    /// Incoming direction.
    pub d: Vec3,
    /// The path.
    pub path: PathState,
}

/// A path ray that left the scene in direction `d`, for the environment lookup.
#[derive(Clone, Debug, PartialEq)]
pub struct MissMsg {
    /// Direction.
    pub d: Vec3,
    /// The path.
    pub path: PathState,
}

/// A contribution to a pixel (already multiplied by the sample's filter weight).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SampleMsg {
    /// Pixel index `y * width + x` (full resolution).
    pub pixel: u32,
    /// Weighted radiance.
    pub rgb: Vec3,
}

/// The filter weights of the samples of a tile of pixels (sent once per sample: the
/// film divides by them, so a path counts once however many contributions it makes).
#[derive(Clone, Debug, PartialEq)]
pub struct WeightTile {
    /// First pixel.
    pub x0: u32,
    /// First row.
    pub y0: u32,
    /// Width.
    pub w: u32,
    /// Height.
    pub h: u32,
    /// Samples taken of every pixel of the tile.
    pub samples: u32,
    /// Σ weight per pixel, row-major.
    pub weights: Vec<f64>,
}

/// Camera work: samples `s0..s1` of every pixel of a tile.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraTask {
    /// First pixel.
    pub x0: u32,
    /// First row.
    pub y0: u32,
    /// Width.
    pub w: u32,
    /// Height.
    pub h: u32,
    /// First sample.
    pub s0: u32,
    /// One past the last sample.
    pub s1: u32,
}

/// Ray records no longer needed, kept for the next ray: a worker makes and retires
/// millions of rays a second, and without this each hop cost a `malloc` and a `free`
/// of the record and of its entries (a tenth of a worker's CPU on the terrain).
#[derive(Default)]
pub struct Spares {
    // Boxes, not records: a `Record::Ray` holds a box, so a spare is reused whole.
    #[allow(clippy::vec_box)]
    rays: Vec<Box<RayMsg>>,
}

impl Spares {
    /// Most records kept: a bag's worth, so that a burst does not pin memory.
    const MAX: usize = 1 << 14;

    /// A record to overwrite (its entries empty, their capacity kept).
    pub fn ray(&mut self) -> Box<RayMsg> {
        self.rays.pop().unwrap_or_else(|| {
            Box::new(RayMsg {
                shadow: false,
                camera: false,
                o: Vec3::ZERO,
                d: Vec3::ZERO,
                tmax: 0.0,
                path: PathState::default(),
                l: Vec3::ZERO,
                started: false,
                done: false,
                hit: None,
                entries: Vec::new(),
            })
        })
    }

    /// Retire a record.
    pub fn keep(&mut self, mut r: Box<RayMsg>) {
        if self.rays.len() < Self::MAX {
            r.entries.clear();
            self.rays.push(r);
        }
    }
}

/// Any record.
#[derive(Clone, Debug, PartialEq)]
pub enum Record {
    /// A ray to trace.
    Ray(Box<RayMsg>),
    /// A hit to shade.
    Hit(Box<HitMsg>),
    /// A miss to look up.
    Miss(Box<MissMsg>),
    /// A film contribution.
    Sample(SampleMsg),
    /// Film weights.
    Weights(WeightTile),
    /// Camera work.
    Camera(CameraTask),
}

const T_RAY: u8 = 1;
const T_HIT: u8 = 2;
const T_MISS: u8 = 3;
const T_SAMPLE: u8 = 4;
const T_WEIGHTS: u8 = 5;
const T_CAMERA: u8 = 6;

const F_SHADOW: u8 = 1;
const F_STARTED: u8 = 2;
const F_HIT: u8 = 4;
const F_DONE: u8 = 8;
const F_FRESH: u8 = 16;
const F_TMAX: u8 = 32;
const F_DIR_CODED: u8 = 64;
const F_CAMERA: u8 = 128;

/// Whether a path state is a camera path's initial state (nothing else to write).
fn fresh(p: &PathState, o: Vec3) -> bool {
    p.beta == Vec3::ONE
        && p.depth == 0
        && p.skips == 0
        && p.eta_scale == 1.0
        && !p.any_non_specular
        && p.prev_p == o
        && p.prev_pdf == 0.0
        && p.prev_specular
}

/// How much of a path state a record carries.
#[derive(Clone, Copy, PartialEq)]
enum PathForm {
    /// Pixel only (shadow rays: their radiance is already weighted).
    Pixel,
    /// A camera path's initial state: pixel, sample, dimension, weight.
    Fresh,
    /// Everything (implied fields flagged, not written).
    Full,
}

impl PathForm {
    /// The form a ray's path takes: shadow rays their pixel, fresh camera paths their
    /// identity, the rest everything.
    fn of(shadow: bool, full: bool) -> PathForm {
        if shadow {
            PathForm::Pixel
        } else if full {
            PathForm::Full
        } else {
            PathForm::Fresh
        }
    }
}

const P_NON_SPECULAR: u8 = 1;
const P_PREV_SPECULAR: u8 = 2;
const P_PREV_AT_ORIGIN: u8 = 4;
const P_ETA_ONE: u8 = 8;

fn put_path(w: &mut Writer, p: &PathState, width: u32, form: PathForm, o: Vec3) {
    w.pixel((p.pixel.y as u64) * width as u64 + p.pixel.x as u64);
    if form == PathForm::Pixel {
        return;
    }
    w.var(Col::Sample, p.sample as u64);
    w.var(Col::Sample, p.dim as u64);
    // The filter weight is implied by (pixel, sample): the receiver recomputes it.
    if form == PathForm::Full {
        w.v3(Col::Beta, p.beta);
        w.var(Col::Depth, p.depth as u64);
        w.var(Col::Depth, p.skips as u64);
        let mut f = 0u8;
        if p.any_non_specular {
            f |= P_NON_SPECULAR;
        }
        if p.prev_specular {
            f |= P_PREV_SPECULAR;
        }
        if p.prev_p == o {
            f |= P_PREV_AT_ORIGIN;
        }
        if p.eta_scale == 1.0 {
            f |= P_ETA_ONE;
        }
        w.u8(Col::Flags, f);
        if p.eta_scale != 1.0 {
            w.f32(Col::Scalar, p.eta_scale);
        }
        if p.prev_p != o {
            w.v3(Col::Pos, p.prev_p);
        }
        w.f32(Col::Scalar, p.prev_pdf);
    }
}

/// The path state a shadow ray carries: its pixel only (its radiance is pre-weighted).
pub fn shadow_path(pixel: UVec2, o: Vec3) -> PathState {
    PathState {
        pixel,
        sample: 0,
        dim: 0,
        weight: 1.0,
        beta: Vec3::ONE,
        depth: 0,
        skips: 0,
        eta_scale: 1.0,
        any_non_specular: false,
        prev_p: o,
        prev_pdf: 0.0,
        prev_specular: true,
    }
}

fn get_path(r: &mut Reader, width: u32, form: PathForm, o: Vec3) -> Result<PathState, CodecError> {
    let pix = r.pixel()?;
    let width = width.max(1) as u64;
    let pixel = UVec2::new(
        (pix % width) as u32,
        u32::try_from(pix / width).map_err(|_| CodecError("pixel out of range".into()))?,
    );
    let mut p = PathState {
        pixel,
        sample: 0,
        dim: 0,
        weight: 1.0,
        beta: Vec3::ONE,
        depth: 0,
        skips: 0,
        eta_scale: 1.0,
        any_non_specular: false,
        prev_p: o,
        prev_pdf: 0.0,
        prev_specular: true,
    };
    if form == PathForm::Pixel {
        return Ok(p);
    }
    p.sample = r.var32(Col::Sample)?;
    p.dim = r.var32(Col::Sample)?;
    p.weight = f32::NAN;
    if form == PathForm::Full {
        p.beta = r.v3(Col::Beta)?;
        p.depth = r.var32(Col::Depth)?;
        p.skips = r.var32(Col::Depth)?;
        let f = r.u8(Col::Flags)?;
        p.any_non_specular = f & P_NON_SPECULAR != 0;
        p.prev_specular = f & P_PREV_SPECULAR != 0;
        if f & P_ETA_ONE == 0 {
            p.eta_scale = r.f32(Col::Scalar)?;
        }
        if f & P_PREV_AT_ORIGIN == 0 {
            p.prev_p = r.v3(Col::Pos)?;
        }
        p.prev_pdf = r.f32(Col::Scalar)?;
    }
    Ok(p)
}

fn put_geom(w: &mut Writer, g: &crate::geometry::SurfaceGeom) {
    for v in [
        g.p, g.n, g.dpdu, g.dpdv, g.ns, g.dpdus, g.dpdvs, g.dndus, g.dndvs,
    ] {
        w.v3(Col::Geom, v);
    }
    w.f32(Col::Geom, g.uv.x);
    w.f32(Col::Geom, g.uv.y);
    w.f32(Col::Geom, g.err_scale);
    w.var(Col::Ids, g.face_index as u32 as u64);
}

fn get_geom(r: &mut Reader) -> Result<crate::geometry::SurfaceGeom, CodecError> {
    let mut v = [Vec3::ZERO; 9];
    for x in v.iter_mut() {
        *x = r.v3(Col::Geom)?;
    }
    let uv = Vec2::new(r.f32(Col::Geom)?, r.f32(Col::Geom)?);
    let err_scale = r.f32(Col::Geom)?;
    let face_index = r.var32(Col::Ids)? as i32;
    Ok(crate::geometry::SurfaceGeom {
        p: v[0],
        n: v[1],
        dpdu: v[2],
        dpdv: v[3],
        ns: v[4],
        dpdus: v[5],
        dpdvs: v[6],
        dndus: v[7],
        dndvs: v[8],
        uv,
        err_scale,
        face_index,
    })
}

/// Write a direction: its octahedral code when it is exactly on the grid (every ray the
/// path tracer spawns is, see [`crate::direction`]), else three floats; the flag in
/// `f` says which.
fn put_dir(w: &mut Writer, d: Vec3) -> bool {
    match crate::direction::exact_code(d) {
        Some(c) => {
            w.u16(Col::Dir, c as u16);
            w.u16(Col::Dir, (c >> 16) as u16);
            true
        }
        None => {
            w.v3(Col::DirRaw, d);
            false
        }
    }
}

fn get_dir(r: &mut Reader, coded: bool) -> Result<Vec3, CodecError> {
    if coded {
        let lo = r.u16(Col::Dir)? as u32;
        let hi = r.u16(Col::Dir)? as u32;
        Ok(crate::direction::decode(lo | (hi << 16)))
    } else {
        r.v3(Col::DirRaw)
    }
}

/// Hit and miss records' flag: the direction travels as an octahedral code.
const H_DIR_CODED: u8 = 1;

impl Record {
    /// Append the wire form. `width` is the film width (pixels travel as indices).
    pub fn encode(&self, w: &mut Writer, width: u32) {
        match self {
            Record::Ray(r) => {
                let full = !r.shadow && !fresh(&r.path, r.o);
                let mut f = 0u8;
                if r.shadow {
                    f |= F_SHADOW;
                }
                if r.started {
                    f |= F_STARTED;
                }
                if r.hit.is_some() {
                    f |= F_HIT;
                }
                if r.done {
                    f |= F_DONE;
                }
                if !r.shadow && !full {
                    f |= F_FRESH;
                }
                if r.tmax.is_finite() {
                    f |= F_TMAX;
                }
                w.u8(Col::Tag, T_RAY);
                // A camera ray's path is fresh: pixel and sample make it again.
                if r.camera && !full && !r.shadow {
                    f |= F_CAMERA;
                } else {
                    w.v3(Col::Pos, r.o);
                    if put_dir(w, r.d) {
                        f |= F_DIR_CODED;
                    }
                }
                w.u8(Col::Flags, f);
                if r.tmax.is_finite() {
                    w.f32(Col::Dist, r.tmax);
                }
                put_path(w, &r.path, width, PathForm::of(r.shadow, full), r.o);
                if r.shadow {
                    w.v3(Col::Rgb, r.l);
                }
                if let Some(h) = &r.hit {
                    w.f32(Col::Dist, h.t);
                    w.var(Col::Ids, h.inst as u64);
                    w.var(Col::Ids, h.treelet as u64);
                    match h.prim {
                        PrimHit::Tri { prim, .. } => {
                            // Barycentrics are recomputed where the hit is shaded.
                            w.u8(Col::Flags, 0);
                            w.var(Col::Prim, prim as u64);
                        }
                        PrimHit::Quadric { idx, p } => {
                            w.u8(Col::Flags, 1);
                            w.var(Col::Prim, idx as u64);
                            w.v3(Col::Pos, p);
                        }
                        PrimHit::Patch { idx, u, v } => {
                            w.u8(Col::Flags, 2);
                            w.var(Col::Prim, idx as u64);
                            w.f32(Col::Scalar, u);
                            w.f32(Col::Scalar, v);
                        }
                    }
                }
                // Entries sorted by (instance, node), delta-coded, with their distances
                // rounded down to 16 bits (they only order and prune the work).
                // Workers sort them in place before a ray leaves ([`RayMsg::sort_entries`]);
                // other callers pay for a sorted copy.
                let key = entry_key;
                let copy: Vec<Entry>;
                let es = if r.entries.is_sorted_by_key(key) {
                    &r.entries[..]
                } else {
                    let mut c = r.entries.clone();
                    c.sort_unstable_by_key(key);
                    copy = c;
                    &copy[..]
                };
                w.var(Col::Entry, es.len() as u64);
                let (mut pi, mut pn) = (0u32, 0u32);
                for (inst, node, t) in es.iter().map(key) {
                    // Node delta with, in its low bit, whether an instance delta follows.
                    if inst != pi {
                        pn = 0;
                        w.var(Col::Entry, (((node - pn) as u64) << 1) | 1);
                        w.var(Col::Entry, (inst - pi) as u64);
                    } else {
                        w.var(Col::Entry, ((node - pn) as u64) << 1);
                    }
                    w.u16(Col::EntryT, t);
                    (pi, pn) = (inst, node);
                }
            }
            Record::Hit(h) => {
                w.u8(Col::Tag, T_HIT);
                put_geom(w, &h.geom);
                w.var(Col::Ids, h.material as u64);
                w.var(Col::Ids, h.light.map(|l| l as u64 + 1).unwrap_or(0));
                w.v3(Col::Pos, h.o);
                let coded = put_dir(w, h.d);
                w.u8(Col::Flags, if coded { H_DIR_CODED } else { 0 });
                put_path(w, &h.path, width, PathForm::Full, h.o);
            }
            Record::Miss(m) => {
                w.u8(Col::Tag, T_MISS);
                let coded = put_dir(w, m.d);
                w.u8(Col::Flags, if coded { H_DIR_CODED } else { 0 });
                put_path(w, &m.path, width, PathForm::Full, Vec3::ZERO);
            }
            Record::Sample(s) => {
                w.u8(Col::Tag, T_SAMPLE);
                w.pixel(s.pixel as u64);
                w.v3(Col::Rgb, s.rgb);
            }
            Record::Weights(t) => {
                w.u8(Col::Tag, T_WEIGHTS);
                for v in [t.x0, t.y0, t.w, t.h, t.samples] {
                    w.var(Col::Ids, v as u64);
                }
                for &x in &t.weights {
                    w.f64(Col::Wide, x);
                }
            }
            Record::Camera(c) => {
                w.u8(Col::Tag, T_CAMERA);
                for v in [c.x0, c.y0, c.w, c.h, c.s0, c.s1] {
                    w.var(Col::Ids, v as u64);
                }
            }
        }
    }

    /// Read one record.
    pub fn decode(r: &mut Reader, width: u32) -> Result<Record, CodecError> {
        Record::decode_reusing(r, width, &mut Spares::default())
    }

    /// Read one record, overwriting a spare ray record rather than allocating one.
    pub fn decode_reusing(
        r: &mut Reader,
        width: u32,
        spares: &mut Spares,
    ) -> Result<Record, CodecError> {
        match r.u8(Col::Tag)? {
            T_RAY => {
                // Columns are read independently: the flags before the origin and
                // direction they describe.
                let f = r.u8(Col::Flags)?;
                let camera = f & F_CAMERA != 0;
                let (o, d) = if camera {
                    (Vec3::NAN, Vec3::NAN)
                } else {
                    let o = r.v3(Col::Pos)?;
                    (o, get_dir(r, f & F_DIR_CODED != 0)?)
                };
                let tmax = if f & F_TMAX != 0 {
                    r.f32(Col::Dist)?
                } else {
                    f32::INFINITY
                };
                let shadow = f & F_SHADOW != 0;
                let full = !shadow && f & F_FRESH == 0;
                let path = get_path(r, width, PathForm::of(shadow, full), o)?;
                let l = if shadow { r.v3(Col::Rgb)? } else { Vec3::ZERO };
                let hit = if f & F_HIT != 0 {
                    let t = r.f32(Col::Dist)?;
                    let inst = r.var32(Col::Ids)?;
                    let treelet = r.var32(Col::Ids)?;
                    let prim = match r.u8(Col::Flags)? {
                        0 => PrimHit::Tri {
                            prim: r.var32(Col::Prim)?,
                            b1: f32::NAN,
                            b2: f32::NAN,
                        },
                        1 => PrimHit::Quadric {
                            idx: r.var32(Col::Prim)?,
                            p: r.v3(Col::Pos)?,
                        },
                        2 => PrimHit::Patch {
                            idx: r.var32(Col::Prim)?,
                            u: r.f32(Col::Scalar)?,
                            v: r.f32(Col::Scalar)?,
                        },
                        k => return Err(CodecError(format!("unknown hit kind {k}"))),
                    };
                    Some(HitRef {
                        t,
                        inst,
                        prim,
                        treelet,
                    })
                } else {
                    None
                };
                let n = r.var(Col::Entry)?;
                if n > 1 << 20 {
                    return Err(CodecError(format!("{n} traversal entries")));
                }
                let mut msg = spares.ray();
                let mut entries = std::mem::take(&mut msg.entries);
                entries.reserve(n as usize);
                let (mut pi, mut pn) = (0u32, 0u32);
                for _ in 0..n {
                    let v = r.var(Col::Entry)?;
                    let di = if v & 1 != 0 { r.var32(Col::Entry)? } else { 0 };
                    let inst = pi
                        .checked_add(di)
                        .ok_or_else(|| CodecError("entry instance overflows".into()))?;
                    if di != 0 {
                        pn = 0;
                    }
                    let node = u32::try_from(v >> 1)
                        .ok()
                        .and_then(|dn| pn.checked_add(dn))
                        .ok_or_else(|| CodecError("entry node overflows".into()))?;
                    let t = r.u16(Col::EntryT)?;
                    entries.push(Entry {
                        inst,
                        node: node.wrapping_sub(1),
                        t: f16_down(t),
                        treelet: UNKNOWN_TREELET,
                    });
                    (pi, pn) = (inst, node);
                }
                *msg = RayMsg {
                    shadow,
                    camera,
                    o,
                    d,
                    tmax,
                    path,
                    l,
                    started: f & F_STARTED != 0,
                    done: f & F_DONE != 0,
                    hit,
                    entries,
                };
                Ok(Record::Ray(msg))
            }
            T_HIT => {
                let geom = get_geom(r)?;
                let material = r.var32(Col::Ids)?;
                let light = match r.var32(Col::Ids)? {
                    0 => None,
                    l => Some(l - 1),
                };
                let o = r.v3(Col::Pos)?;
                let hf = r.u8(Col::Flags)?;
                let d = get_dir(r, hf & H_DIR_CODED != 0)?;
                let path = get_path(r, width, PathForm::Full, o)?;
                Ok(Record::Hit(Box::new(HitMsg {
                    geom,
                    material,
                    light,
                    o,
                    d,
                    path,
                })))
            }
            T_MISS => {
                let hf = r.u8(Col::Flags)?;
                let d = get_dir(r, hf & H_DIR_CODED != 0)?;
                let path = get_path(r, width, PathForm::Full, Vec3::ZERO)?;
                Ok(Record::Miss(Box::new(MissMsg { d, path })))
            }
            T_SAMPLE => Ok(Record::Sample(SampleMsg {
                pixel: u32::try_from(r.pixel()?)
                    .map_err(|_| CodecError("sample pixel out of range".into()))?,
                rgb: r.v3(Col::Rgb)?,
            })),
            T_WEIGHTS => {
                let mut b = [0u32; 5];
                for v in b.iter_mut() {
                    *v = r.var32(Col::Ids)?;
                }
                let [x0, y0, w, h, samples] = b;
                let n = w as u64 * h as u64;
                if n > 1 << 24 {
                    return Err(CodecError(format!("weight tile of {w}x{h}")));
                }
                let mut weights = Vec::with_capacity(n as usize);
                for _ in 0..n {
                    weights.push(r.f64(Col::Wide)?);
                }
                Ok(Record::Weights(WeightTile {
                    x0,
                    y0,
                    w,
                    h,
                    samples,
                    weights,
                }))
            }
            T_CAMERA => {
                let mut b = [0u32; 6];
                for v in b.iter_mut() {
                    *v = r.var32(Col::Ids)?;
                }
                let [x0, y0, w, h, s0, s1] = b;
                Ok(Record::Camera(CameraTask {
                    x0,
                    y0,
                    w,
                    h,
                    s0,
                    s1,
                }))
            }
            t => Err(CodecError(format!("unknown record type {t}"))),
        }
    }
}

#[cfg(test)]
mod tests;
