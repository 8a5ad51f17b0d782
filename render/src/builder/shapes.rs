//! `Shape` directives: meshes (inline, PLY, Loop-subdivided, bilinear), quadrics, alpha
//! masks and area lights, sorted into bottom-level BVHs and instances.

use super::materials::Materials;
use super::params::{Role, Textures, color_param, float_tex_opt};
use super::{Ctx, SceneError, invalid};
use crate::geometry::bilinear::BilinearPatch;
use crate::geometry::loop_subdiv::loop_subdivide;
use crate::geometry::mesh::TriangleMesh;
use crate::geometry::ply::read_ply;
use crate::geometry::quadric::Quadric;
use crate::geometry::{normal_matrix, swaps_handedness};
use crate::imageio::{ColorEncoding, Image};
use crate::light::{AreaGeom, Light, LightKind};
use crate::parse::{Entity, Loc, ObjectDesc, SceneDesc, ShapeDesc};
use crate::spectrum::luminance;
use crate::texture::FloatTex;
use crate::world::{BlasDesc, MeshPrim, PrimAttrs, ShapePrim};
use glam::{Mat4, Vec2, Vec3};
use std::collections::HashMap;
use std::f32::consts::PI;
use std::sync::Arc;

/// The geometry of the scene, ready for [`crate::world::World::build`].
pub(crate) struct Geo {
    pub blases: Vec<BlasDesc>,
    pub instances: Vec<(u32, Mat4)>,
    pub area_lights: Vec<Light>,
}

/// Raw mesh data in object space, before it is placed.
struct RawMesh {
    p: Vec<Vec3>,
    n: Option<Vec<Vec3>>,
    uv: Option<Vec<Vec2>>,
    tris: Vec<u32>,
    quads: Vec<u32>,
    face_indices: Option<Vec<i32>>,
}

/// A diffuse area light's parameters (before they are attached to primitives).
struct Emission {
    l: Vec3,
    two_sided: bool,
    image: Option<Arc<Image>>,
    power: Option<f32>,
}

fn emission(ctx: &mut Ctx, e: &Entity) -> Result<Option<Emission>, SceneError> {
    if e.ty != "diffuse" {
        ctx.diag.warn(
            format!("arealight:{}", e.ty),
            &e.loc,
            format!(
                "area light type \"{}\" is not supported; the shape does not emit",
                e.ty
            ),
        );
        return Ok(None);
    }
    let ps = &e.params;
    let scale = ps.float("scale", 1.0)?;
    let l = color_param(ctx, ps, "L", Role::Illuminant)?;
    let image = match ps.string("filename")? {
        Some((f, loc)) => {
            if l.is_some() {
                return Err(invalid(loc, "area light has both \"L\" and \"filename\""));
            }
            let (f, loc) = (f.to_string(), loc.clone());
            Some(ctx.image(&f, ColorEncoding::Srgb, &loc)?)
        }
        None => None,
    };
    let power = ps.float("power", -1.0)?;
    let em = Emission {
        l: l.unwrap_or(Vec3::ONE) * scale,
        two_sided: ps.boolean("twosided", false)?,
        image,
        power: if power > 0.0 { Some(power) } else { None },
    };
    let _ = ps.get_any("alpha");
    ctx.check_unused("AreaLightSource", e);
    Ok(Some(em))
}

impl Emission {
    /// Radiance after the `power` normalisation for a shape of world area `area`.
    fn radiance(&self, area: f32) -> Vec3 {
        match self.power {
            None => self.l,
            Some(phi) => {
                let mut k = luminance(self.l);
                if let Some(img) = &self.image {
                    let mut s = 0.0f64;
                    for y in 0..img.height {
                        for x in 0..img.width {
                            s += luminance(img.rgb(x, y).max(Vec3::ZERO)) as f64;
                        }
                    }
                    k *= (s / (img.width as f64 * img.height as f64).max(1.0)) as f32;
                }
                let denom = k * PI * if self.two_sided { 2.0 } else { 1.0 } * area;
                if denom > 0.0 {
                    self.l * (phi / denom)
                } else {
                    self.l
                }
            }
        }
    }

    fn light(&self, shape: AreaGeom, l: Vec3) -> Light {
        Light {
            kind: LightKind::Area {
                shape,
                l,
                two_sided: self.two_sided,
                image: self.image.clone(),
            },
        }
    }
}

fn check_indices(
    idx: &[i64],
    per: usize,
    nv: usize,
    what: &str,
    loc: &Loc,
) -> Result<Vec<u32>, SceneError> {
    if !idx.len().is_multiple_of(per) {
        return Err(invalid(
            loc,
            format!("{what}: {} indices is not a multiple of {per}", idx.len()),
        ));
    }
    let mut out = Vec::with_capacity(idx.len());
    for (k, &i) in idx.iter().enumerate() {
        if i < 0 || i as usize >= nv {
            return Err(invalid(
                loc,
                format!("{what}: index {i} (at position {k}) is out of range for {nv} vertices"),
            ));
        }
        out.push(i as u32);
    }
    Ok(out)
}

fn inline_mesh(ctx: &mut Ctx, e: &Entity, per: usize) -> Result<Option<RawMesh>, SceneError> {
    let ps = &e.params;
    let Some((p, ploc)) = ps.point3s("P")? else {
        return Err(invalid(&e.loc, format!("{} needs \"point3 P\"", e.ty)));
    };
    let ploc = ploc.clone();
    let idx = match ps.ints("indices")? {
        Some((i, loc)) => check_indices(&i, per, p.len(), &e.ty, loc)?,
        None if p.len() == per => (0..per as u32).collect(),
        None => {
            return Err(invalid(
                &e.loc,
                format!("{} needs \"integer indices\"", e.ty),
            ));
        }
    };
    let n = match ps.normals("N")? {
        Some((n, loc)) if n.len() != p.len() => {
            return Err(invalid(
                loc,
                format!("{}: {} normals for {} vertices", e.ty, n.len(), p.len()),
            ));
        }
        Some((n, _)) => Some(n),
        None => None,
    };
    let uv = match ps.point2s("uv")? {
        Some((uv, loc)) if uv.len() != p.len() => {
            return Err(invalid(
                loc,
                format!("{}: {} uvs for {} vertices", e.ty, uv.len(), p.len()),
            ));
        }
        Some((uv, _)) => Some(uv),
        None => None,
    };
    let nprims = idx.len() / per;
    let face_indices = match ps.ints("faceIndices")? {
        Some((f, loc)) if f.len() != nprims => {
            return Err(invalid(
                loc,
                format!("{}: {} faceIndices for {nprims} faces", e.ty, f.len()),
            ));
        }
        Some((f, _)) => Some(f.iter().map(|&v| v as i32).collect()),
        None => None,
    };
    if ps.has("S") {
        let _ = ps.get_any("S");
        ctx.diag.warn(
            "mesh-S",
            &e.loc,
            "per-vertex tangents \"S\" are ignored (tangents are derived from uv)",
        );
    }
    if p.iter().any(|v| !v.is_finite()) {
        return Err(invalid(
            &ploc,
            format!("{}: a vertex position is not finite", e.ty),
        ));
    }
    let (tris, quads) = if per == 3 {
        (idx, Vec::new())
    } else {
        (Vec::new(), idx)
    };
    Ok(Some(RawMesh {
        p,
        n,
        uv,
        tris,
        quads,
        face_indices,
    }))
}

fn ply_mesh(ctx: &mut Ctx, e: &Entity) -> Result<Option<RawMesh>, SceneError> {
    let ps = &e.params;
    let Some((file, floc)) = ps.string("filename")? else {
        return Err(invalid(&e.loc, "plymesh needs \"string filename\""));
    };
    let floc = floc.clone();
    let path = ctx.desc.resolve(file);
    let m = read_ply(&path).map_err(|source| SceneError::Ply {
        loc: floc.clone(),
        source,
    })?;
    if m.polygons_triangulated > 0 {
        ctx.diag.warn(
            "ply-polygons",
            &floc,
            format!(
                "{}: {} faces with more than 4 vertices were triangulated as fans",
                path.display(),
                m.polygons_triangulated
            ),
        );
    }
    if ps.has("displacement") {
        let _ = ps.get_any("displacement");
        let _ = ps.get_any("edgelength");
        ctx.diag.warn("ply-displacement", &e.loc, "plymesh displacement (tessellation) is not supported; the mesh is rendered undisplaced");
    }
    // Per-face indices no longer line up with triangles when quads are present.
    let face_indices = if m.quad_indices.is_empty() {
        m.face_indices
    } else {
        None
    };
    Ok(Some(RawMesh {
        p: m.positions,
        n: m.normals,
        uv: m.uvs,
        tris: m.tri_indices,
        quads: m.quad_indices,
        face_indices,
    }))
}

fn subdiv_mesh(e: &Entity) -> Result<Option<RawMesh>, SceneError> {
    let ps = &e.params;
    let levels = ps.int("levels", 3)?.clamp(0, 12) as u32;
    let Some((p, _)) = ps.point3s("P")? else {
        return Err(invalid(&e.loc, "loopsubdiv needs \"point3 P\""));
    };
    let Some((i, iloc)) = ps.ints("indices")? else {
        return Err(invalid(&e.loc, "loopsubdiv needs \"integer indices\""));
    };
    let idx = check_indices(&i, 3, p.len(), "loopsubdiv", iloc)?;
    let m = loop_subdivide(levels, &p, &idx).map_err(|source| SceneError::Subdiv {
        loc: e.loc.clone(),
        source,
    })?;
    Ok(Some(RawMesh {
        p: m.positions,
        // pbrt interpolates the unnormalised limit normals, then normalises.
        n: Some(m.pbrt_normals),
        uv: None,
        tris: m.indices,
        quads: Vec::new(),
        face_indices: None,
    }))
}

/// Where a shape's primitives go.
struct Target<'a> {
    blas: &'a mut BlasDesc,
}

/// The BLASes a shape may go to: the world's opaque and alpha-tested ones, or an object's.
enum Dest<'a> {
    World(&'a mut [BlasDesc]),
    Object(&'a mut BlasDesc),
}

impl Dest<'_> {
    fn pick(&mut self, alpha: bool) -> Target<'_> {
        match self {
            Dest::World(b) => Target {
                blas: &mut b[alpha as usize],
            },
            Dest::Object(b) => Target { blas: b },
        }
    }
}

/// Place a raw mesh: triangles into a mesh, quads into patches (parallelograms become
/// two triangles, which is exact).
#[allow(clippy::too_many_arguments)]
fn place_mesh(
    raw: RawMesh,
    m: &Mat4,
    reverse: bool,
    attrs: &PrimAttrs,
    em: Option<&Emission>,
    t: &mut Target,
    lights: &mut Vec<Light>,
) {
    let nm = normal_matrix(m);
    let flip = reverse ^ swaps_handedness(m);
    let p: Vec<Vec3> = raw.p.iter().map(|&v| m.transform_point3(v)).collect();
    let n: Option<Vec<Vec3>> = raw.n.map(|n| {
        n.iter()
            .map(|&v| {
                let w = nm * v;
                if reverse { -w } else { w }
            })
            .collect()
    });
    let mut tris = raw.tris;
    let uv = raw.uv;
    let mut patches = Vec::new();
    for q in raw.quads.chunks_exact(4) {
        // pbrt's bilinear patch corner order for a quad (v0 v1 v2 v3) is v0, v1, v3, v2.
        let c = [q[0], q[1], q[3], q[2]].map(|i| i as usize);
        let patch = BilinearPatch {
            p: c.map(|i| p[i]),
            n: n.as_ref().map(|n| c.map(|i| n[i])),
            uv: uv.as_ref().map(|u| c.map(|i| u[i])),
            flip,
            face_index: 0,
        };
        if patch.is_affine() {
            tris.extend_from_slice(&[q[0], q[1], q[2], q[0], q[2], q[3]]);
        } else {
            patches.push(patch);
        }
    }
    if !tris.is_empty() {
        let mesh = TriangleMesh {
            positions: p.into(),
            normals: n.map(Into::into),
            uvs: uv.map(Into::into),
            indices: tris.into(),
            face_indices: raw.face_indices.map(Into::into),
            flip_normal: flip,
        };
        let mut attrs = attrs.clone();
        if let Some(em) = em {
            let area: f32 = (0..mesh.len() as u32).map(|i| mesh.area(i)).sum();
            let l = em.radiance(area);
            attrs.light = Some(lights.len() as u32);
            for tri in 0..mesh.len() as u32 {
                lights.push(em.light(AreaGeom::Triangle(mesh.tri(tri)), l));
            }
        }
        t.blas.meshes.push(MeshPrim::new(mesh, attrs));
    }
    if !patches.is_empty() {
        let area: f32 = patches.iter().map(|p| p.area()).sum();
        for patch in patches {
            let mut a = attrs.clone();
            if let Some(em) = em {
                a.light = Some(lights.len() as u32);
                lights.push(em.light(AreaGeom::Patch(Box::new(patch.clone())), em.radiance(area)));
            }
            t.blas.patches.push(ShapePrim {
                shape: patch,
                attrs: a,
            });
        }
    }
}

/// Build all shapes: non-instanced ones into BLAS 0 (opaque) and 1 (alpha-tested),
/// objects into a BLAS each.
pub(crate) fn build_shapes(
    ctx: &mut Ctx,
    tex: &Textures,
    mats: &Materials,
) -> Result<Geo, SceneError> {
    let mut lights = Vec::new();
    let mut blases = world_shapes(ctx, tex, mats, &mut lights)?;
    for o in &ctx.desc.objects {
        blases.push(object_shapes(ctx, tex, mats, o, &mut lights)?);
    }
    Ok(Geo {
        blases,
        instances: instances(ctx.desc)?,
        area_lights: lights,
    })
}

/// The shapes outside objects: BLAS 0 ("world", opaque) and 1 ("world-alpha",
/// alpha-tested), with the area lights they carry added to `lights`.
pub(crate) fn world_shapes(
    ctx: &mut Ctx,
    tex: &Textures,
    mats: &Materials,
    lights: &mut Vec<Light>,
) -> Result<Vec<BlasDesc>, SceneError> {
    let desc = ctx.desc;
    let mut blases = vec![
        BlasDesc {
            name: "world".into(),
            ..Default::default()
        },
        BlasDesc {
            name: "world-alpha".into(),
            ..Default::default()
        },
    ];
    let emissions: Vec<Option<Emission>> = desc
        .area_lights
        .iter()
        .map(|e| emission(ctx, e))
        .collect::<Result<_, _>>()?;
    for s in &desc.shapes {
        let em = s.area_light.and_then(|i| emissions[i].as_ref());
        shape(ctx, tex, mats, s, em, Dest::World(&mut blases[..2]), lights)?;
    }
    Ok(blases)
}

/// The BLAS of one object (`ObjectBegin` … `ObjectEnd`), its meshes read: BLAS
/// `2 + k` for the k-th object. Shapes in objects carry no area lights.
pub(crate) fn object_shapes(
    ctx: &mut Ctx,
    tex: &Textures,
    mats: &Materials,
    o: &ObjectDesc,
    lights: &mut Vec<Light>,
) -> Result<BlasDesc, SceneError> {
    let mut b = BlasDesc {
        name: o.name.clone(),
        ..Default::default()
    };
    for s in &o.shapes {
        // Alpha-tested and opaque shapes share the object's BLAS.
        shape(ctx, tex, mats, s, None, Dest::Object(&mut b), lights)?;
    }
    Ok(b)
}

/// Every instance as (BLAS, world from object): the world's two BLASes once each, then
/// each `ObjectInstance` (of the last object defined under its name).
pub(crate) fn instances(desc: &SceneDesc) -> Result<Vec<(u32, Mat4)>, SceneError> {
    let mut instances = vec![(0u32, Mat4::IDENTITY), (1u32, Mat4::IDENTITY)];
    let mut object_blas: HashMap<&str, u32> = HashMap::new();
    for (k, o) in desc.objects.iter().enumerate() {
        object_blas.insert(o.name.as_str(), 2 + k as u32);
    }
    for inst in &desc.instances {
        let Some(&id) = object_blas.get(inst.object.as_str()) else {
            return Err(invalid(
                &inst.loc,
                format!("ObjectInstance of unknown object \"{}\"", inst.object),
            ));
        };
        instances.push((id, inst.world_from_instance));
    }
    Ok(instances)
}

#[allow(clippy::too_many_arguments)]
fn shape(
    ctx: &mut Ctx,
    tex: &Textures,
    mats: &Materials,
    s: &ShapeDesc,
    em: Option<&Emission>,
    mut dest: Dest,
    lights: &mut Vec<Light>,
) -> Result<(), SceneError> {
    let e = &s.entity;
    let ps = &e.params;
    let material = mats.resolve(&s.material)?;
    let alpha = float_tex_opt(tex, ps, "alpha")?;
    let alpha = match alpha.as_deref() {
        Some(FloatTex::Constant(a)) if *a >= 1.0 => None,
        Some(FloatTex::Constant(a)) if *a <= 0.0 => {
            ctx.check_unused("Shape", e);
            return Ok(());
        }
        _ => alpha,
    };
    if mats.is_interface(material) {
        // No surface: without participating media an interface is invisible.
        for p in &ps.params {
            p.mark_used();
        }
        return Ok(());
    }
    let mut t = dest.pick(alpha.is_some());
    let attrs = PrimAttrs {
        material,
        light: None,
        alpha,
    };
    let m = &s.world_from_object;
    let raw = match e.ty.as_str() {
        "trianglemesh" => inline_mesh(ctx, e, 3)?,
        "bilinearmesh" => inline_mesh(ctx, e, 4)?.map(|mut r| {
            // Inline bilinear meshes list corners as p00 p10 p01 p11; store as quads
            // v0 v1 v2 v3 around the perimeter (v3 = p01), which place_mesh undoes.
            for q in r.quads.chunks_exact_mut(4) {
                q.swap(2, 3);
            }
            r
        }),
        "plymesh" => ply_mesh(ctx, e)?,
        "loopsubdiv" => subdiv_mesh(e)?,
        "sphere" | "disk" => {
            let q = if e.ty == "sphere" {
                let r = ps.float("radius", 1.0)?;
                if r <= 0.0 {
                    return Err(invalid(&e.loc, "sphere radius must be positive"));
                }
                Quadric::sphere(
                    r,
                    ps.float("zmin", -r)?,
                    ps.float("zmax", r)?,
                    ps.float("phimax", 360.0)?,
                    *m,
                    s.reverse_orientation,
                )
            } else {
                let r = ps.float("radius", 1.0)?;
                if r <= 0.0 {
                    return Err(invalid(&e.loc, "disk radius must be positive"));
                }
                Quadric::disk(
                    ps.float("height", 0.0)?,
                    r,
                    ps.float("innerradius", 0.0)?,
                    ps.float("phimax", 360.0)?,
                    *m,
                    s.reverse_orientation,
                )
            };
            let mut a = attrs.clone();
            if let Some(em) = em {
                a.light = Some(lights.len() as u32);
                lights.push(em.light(
                    AreaGeom::Quadric(Box::new(q.clone())),
                    em.radiance(q.area()),
                ));
            }
            t.blas.quadrics.push(ShapePrim { shape: q, attrs: a });
            None
        }
        other => {
            ctx.diag.warn(
                format!("shape:{other}"),
                &e.loc,
                format!("shape type \"{other}\" is not supported; the shape is skipped"),
            );
            for p in &ps.params {
                p.mark_used();
            }
            None
        }
    };
    if let Some(raw) = raw {
        place_mesh(raw, m, s.reverse_orientation, &attrs, em, &mut t, lights);
    }
    ctx.check_unused("Shape", e);
    Ok(())
}
