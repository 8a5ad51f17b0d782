//! Building the scene one BLAS at a time, for `prepare` of scenes larger than memory:
//! an object's meshes are read, split if huge, built and handed to a sink (which spills
//! it to a file) before the next object's meshes are read, so that the scene's BLASes
//! are never all in memory at once. The BLASes are numbered, split and placed exactly as
//! [`super::build_scene_with`] does, so a prepared scene is the same either way.

use super::{
    BuildOptions, Ctx, Geometry, Materials, Overrides, SceneError, SceneInfo, Textures,
    build_with_geometry, shapes,
};
use crate::diag::Diagnostics;
use crate::geometry::Bounds;
use crate::parse::{SceneDesc, parse_file};
use crate::scene::Scene;
use crate::world::split::{expand_instances, split_one};
use crate::world::{Blas, BlasDesc, Instance, World};
use rayon::prelude::*;
use std::path::Path;

/// Where a streamed build hands each BLAS as soon as it is built: `(number, BLAS)`.
pub type BlasSink<'a> =
    dyn FnMut(u32, Blas) -> Result<(), Box<dyn std::error::Error + Send + Sync>> + 'a;

/// The geometry of a streamed build, the BLASes themselves having gone to the sink.
#[derive(Debug)]
pub struct StreamedWorld {
    /// BLASes handed to the sink (numbered `0..blases`).
    pub blases: usize,
    /// The instances placing them (instances of empty BLASes dropped, as in a [`World`]).
    pub instances: Vec<Instance>,
    /// Bounds of the whole world.
    pub bounds: Bounds,
}

/// Load the scene in `path`, handing each BLAS to `sink` as it is built. The scene
/// returned has an empty world (its lights, camera, film and materials are whole): its
/// geometry is what `sink` received, placed by the [`StreamedWorld`].
pub fn load_scene_streamed(
    path: &Path,
    ov: &Overrides,
    build: &BuildOptions,
    diag: &mut Diagnostics,
    sink: &mut BlasSink,
) -> Result<(Scene, StreamedWorld, SceneInfo), SceneError> {
    let t0 = std::time::Instant::now();
    let desc = parse_file(path, diag)?;
    let parse_seconds = t0.elapsed().as_secs_f64();
    let t1 = std::time::Instant::now();
    let (scene, world, mut info) = build_scene_streamed(&desc, ov, build, diag, sink)?;
    info.parse_seconds = parse_seconds;
    info.build_seconds = t1.elapsed().as_secs_f64();
    Ok((scene, world, info))
}

/// [`load_scene_streamed`] of a parsed description.
pub fn build_scene_streamed(
    desc: &SceneDesc,
    ov: &Overrides,
    build: &BuildOptions,
    diag: &mut Diagnostics,
    sink: &mut BlasSink,
) -> Result<(Scene, StreamedWorld, SceneInfo), SceneError> {
    let mut streamed = None;
    let (scene, info) = build_with_geometry(desc, ov, diag, &mut |ctx, tex, mats| {
        let (geo, world) = stream_geometry(ctx, tex, mats, build.max_blas_triangles, sink)?;
        streamed = Some(world);
        Ok(geo)
    })?;
    let world = streamed.unwrap_or(StreamedWorld {
        blases: 0,
        instances: Vec::new(),
        bounds: Bounds::EMPTY,
    });
    Ok((scene, world, info))
}

/// Build every BLAS in order, one object at a time, into `sink`.
fn stream_geometry(
    ctx: &mut Ctx,
    tex: &Textures,
    mats: &Materials,
    max: usize,
    sink: &mut BlasSink,
) -> Result<(Geometry, StreamedWorld), SceneError> {
    let desc = ctx.desc;
    let max = max.max(1);
    let mut lights = Vec::new();
    let mut world_descs = shapes::world_shapes(ctx, tex, mats, &mut lights)?.into_iter();
    let instances = shapes::instances(desc)?;
    let n = 2 + desc.objects.len();
    let mut b = Builder {
        sink,
        large: (max / 4).max(1),
        bounds: Vec::new(),
        triangles: 0,
        analytic: 0,
        batch: Vec::new(),
        batch_triangles: 0,
    };
    // As `split_large` numbers them: a split BLAS's first piece keeps its number, the
    // others follow the last BLAS.
    let mut pieces_of: Vec<Vec<u32>> = Vec::with_capacity(n);
    let mut extra = 0u32;
    for id in 0..n {
        let d = match world_descs.next() {
            Some(d) => d,
            None => shapes::object_shapes(ctx, tex, mats, &desc.objects[id - 2], &mut lights)?,
        };
        if d.triangles() <= max {
            pieces_of.push(vec![id as u32]);
            b.add(id as u32, d)?;
            continue;
        }
        let mut ids = Vec::new();
        for (k, piece) in split_one(d, max).into_iter().enumerate() {
            let pid = if k == 0 {
                id as u32
            } else {
                extra += 1;
                n as u32 + extra - 1
            };
            ids.push(pid);
            b.add(pid, piece)?;
        }
        pieces_of.push(ids);
    }
    b.flush()?;
    let mut bounds = Bounds::EMPTY;
    let placed: Vec<Instance> = expand_instances(instances, &pieces_of)
        .into_iter()
        .filter(|(blas, _)| !b.bounds[*blas as usize].is_empty())
        .map(|(blas, m)| Instance::new(blas, m, &b.bounds[blas as usize]))
        .collect();
    for i in &placed {
        bounds = bounds.union(i.bounds());
    }
    let geo = Geometry {
        world: World::from_blases(Vec::new(), Vec::new()),
        bounds,
        area_lights: lights,
        triangles: b.triangles,
        analytic_shapes: b.analytic,
        instances: placed.len(),
    };
    let world = StreamedWorld {
        blases: b.bounds.len(),
        instances: placed,
        bounds,
    };
    Ok((geo, world))
}

/// Builds BLASes in batches (small ones in parallel, large ones alone) and hands them on
/// in order of their numbers within a batch.
struct Builder<'s, 'a> {
    sink: &'s mut BlasSink<'a>,
    /// BLASes of more triangles are built alone (their build's working set is large).
    large: usize,
    /// Bounds of each BLAS handed on, by number.
    bounds: Vec<Bounds>,
    triangles: usize,
    analytic: usize,
    batch: Vec<(u32, BlasDesc)>,
    batch_triangles: usize,
}

impl Builder<'_, '_> {
    /// Build BLAS `id` from `d`, now or with the next batch.
    fn add(&mut self, id: u32, d: BlasDesc) -> Result<(), SceneError> {
        let t = d.triangles();
        if t > self.large {
            self.flush()?;
            self.batch.push((id, d));
            return self.flush();
        }
        self.batch.push((id, d));
        self.batch_triangles += t;
        // One BLAS per thread: a batch's BLASes are all held until it is handed on.
        if self.batch_triangles >= self.large || self.batch.len() >= rayon::current_num_threads() {
            self.flush()?;
        }
        Ok(())
    }

    /// Build the batch and hand its BLASes on.
    fn flush(&mut self) -> Result<(), SceneError> {
        let batch = std::mem::take(&mut self.batch);
        self.batch_triangles = 0;
        let built: Vec<(u32, Blas)> = batch
            .into_par_iter()
            .map(|(id, d)| (id, Blas::build(d)))
            .collect();
        for (id, blas) in built {
            let i = id as usize;
            if self.bounds.len() <= i {
                self.bounds.resize(i + 1, Bounds::EMPTY);
            }
            self.bounds[i] = blas.bounds;
            self.triangles += blas.triangles();
            self.analytic += blas.quadrics.len() + blas.patches.len();
            let name = blas.name.clone();
            (self.sink)(id, blas).map_err(|source| SceneError::Sink { name, source })?;
        }
        crate::heap::return_freed();
        Ok(())
    }
}
