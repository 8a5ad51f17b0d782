//! `rayfarm bench`: throughput figures of the render core, printed (never asserted):
//! single-thread ray queries on bmw-m6's geometry for two ray sets, and path-tracing
//! speed on cornell-box and bmw-m6, treelet load speed, and the distributed renderer
//! (see `bench_dist`).

pub mod distributed;
#[cfg(feature = "processes")]
pub mod processes;
#[cfg(feature = "suite")]
pub mod suite;

use anyhow::{Context, Result, bail};
use clap::Args;
use glam::{Vec2, Vec3};
use rayfarm_render::accel::{Ray, TriBvh};
use rayfarm_render::builder::{Overrides, load_scene};
use rayfarm_render::diag::Diagnostics;
use rayfarm_render::math::hash::{hash_to_unit, mix64};
use rayfarm_render::math::warp::{uniform_sphere, uniform_triangle};
use rayfarm_render::render::{Progress, render};
use rayfarm_telemetry::cpu::process_cpu_seconds;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Arguments of `rayfarm bench`.
#[derive(Args, Debug)]
pub struct BenchArgs {
    /// Folder of the shared pbrt-v4 test scenes.
    #[arg(long, default_value = "../shared/scenes", env = "RAYFARM_SCENES")]
    pub scenes: PathBuf,
    /// Rays per ray set.
    #[arg(long, default_value_t = 1_000_000)]
    pub rays: usize,
    /// Repetitions of each ray measurement (the best is reported).
    #[arg(long, default_value_t = 3)]
    pub repeat: usize,
    /// Threads for the path-tracing figures.
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Treelet size for the distributed benchmark.
    #[arg(long, default_value = "4MiB", value_parser = crate::size::parse_size)]
    pub treelet_bytes_dist: u64,
    /// Samples per pixel of the distributed and multi-process benchmarks (64: the
    /// render phase is well over 10× the treelet loads, as in a production render).
    #[arg(long, default_value_t = 64)]
    pub dist_spp: u32,
    /// Workers for the distributed benchmark.
    #[arg(long, default_value_t = 8)]
    pub workers: u32,
    /// Worker process counts for the multi-process benchmark.
    #[arg(long, default_value = "2,4,8", value_delimiter = ',')]
    pub processes: Vec<u32>,
    /// Redis shards for the multi-process benchmark.
    #[arg(long, default_value_t = 2)]
    pub redis_shards: u32,
    /// Which benchmarks: rays, render, scenes, load, dist, processes, all, or suite (the
    /// scaling matrix of docs/benchmarks.md, not part of all).
    #[arg(long, default_value = "all")]
    pub only: String,
    /// Rays: also write bmw-m6's triangles and both ray sets to this folder, as
    /// `bench/anchors/embree_rays.c` reads them (the Embree side of the comparison).
    #[arg(long)]
    pub export_rays: Option<PathBuf>,
    /// Scenes: samples per pixel of each scene's render (at its own resolution).
    #[arg(long, default_value_t = 16)]
    pub scenes_spp: u32,
    /// Suite: generated scene sizes in GB.
    #[arg(long, default_value = "0.5,1,2,4,8", value_delimiter = ',')]
    pub sizes: Vec<f64>,
    /// Suite: worker counts.
    #[arg(long, default_value = "2,4,8,16", value_delimiter = ',')]
    pub suite_workers: Vec<u32>,
    /// Suite: the treelet budget of every scene (default: a tenth of its size, at least
    /// 4 MiB).
    #[arg(long, value_parser = crate::size::parse_size)]
    pub suite_treelet_bytes: Option<u64>,
    /// Suite: only generate and prepare each size and record `prepare`'s peak memory
    /// (the prepare-memory curve), deleting each prepared scene once measured, so that
    /// the sizes it reaches are bounded by the disk (one scene's source, spill and
    /// blobs at a time) and not by this machine's memory.
    #[arg(long)]
    pub suite_prepare_only: bool,
    /// Suite: runtimes, embedded and/or processes.
    #[arg(long, default_value = "embedded,processes", value_delimiter = ',')]
    pub modes: Vec<String>,
    /// Suite: image size of every render.
    #[arg(long, default_value = "320x180", value_parser = crate::generate::parse_wxh)]
    pub suite_resolution: (u32, u32),
    /// Suite: samples per pixel.
    #[arg(long, default_value_t = 8)]
    pub suite_spp: u32,
    /// Suite: where the result JSON and its plots go.
    #[arg(long, default_value = "bench/results")]
    pub results: PathBuf,
    /// Suite: where generated and prepared scenes are kept between runs (default: a
    /// folder in the temporary directory).
    #[arg(long)]
    pub cache: Option<PathBuf>,
    /// Suite: only redraw the plots of this result file.
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Suite: add this run's results to an earlier result file (and redraw its plots)
    /// instead of writing a new one; scenes it already has keep their baseline.
    #[arg(long)]
    pub append: Option<PathBuf>,
    /// Treelet size for the load benchmark.
    #[arg(long, default_value = "256MiB", value_parser = crate::size::parse_size)]
    pub treelet_bytes: u64,
    /// Scene sizes for the load benchmark, in treelets.
    #[arg(long, default_value = "1,4,16", value_delimiter = ',')]
    pub scales: Vec<u32>,
}

/// A deterministic stream of uniform numbers.
struct Stream(u64);

impl Stream {
    fn next(&mut self) -> f32 {
        self.0 += 1;
        hash_to_unit(mix64(self.0))
    }
    fn v2(&mut self) -> Vec2 {
        Vec2::new(self.next(), self.next())
    }
}

/// Ray set (a): origins uniform in the scene bounds, directions uniform on the sphere.
fn rays_uniform(n: usize, lo: Vec3, hi: Vec3) -> Vec<Ray> {
    let mut s = Stream(1);
    (0..n)
        .map(|_| {
            let o = lo + (hi - lo) * Vec3::new(s.next(), s.next(), s.next());
            Ray {
                origin: o,
                dir: uniform_sphere(s.v2()),
                tmin: 0.0,
                tmax: f32::INFINITY,
            }
        })
        .collect()
}

/// Ray set (b): a uniformly chosen triangle, a uniform point on it, a direction uniform
/// in the hemisphere of its geometric normal — what path tracing does.
fn rays_from_surfaces(n: usize, tris: &[[Vec3; 3]], scale: f32) -> Vec<Ray> {
    let mut s = Stream(2);
    let mut out = Vec::with_capacity(n);
    while out.len() < n {
        let t = &tris[((s.next() as f64 * tris.len() as f64) as usize).min(tris.len() - 1)];
        let nrm = (t[1] - t[0]).cross(t[2] - t[0]).normalize_or_zero();
        if nrm == Vec3::ZERO {
            continue;
        }
        let b = uniform_triangle(s.v2());
        let p = t[0] * b[0] + t[1] * b[1] + t[2] * b[2];
        let mut d = uniform_sphere(s.v2());
        if d.dot(nrm) < 0.0 {
            d = -d;
        }
        out.push(Ray {
            origin: p + nrm * (1e-4 * scale),
            dir: d,
            tmin: 0.0,
            tmax: f32::INFINITY,
        });
    }
    out
}

fn time_best<F: FnMut() -> usize>(repeat: usize, mut f: F) -> (f64, usize) {
    let mut best = f64::INFINITY;
    let mut hits = 0;
    for _ in 0..repeat.max(1) {
        let t = Instant::now();
        hits = f();
        best = best.min(t.elapsed().as_secs_f64());
    }
    (best, hits)
}

fn bench_rays(a: &BenchArgs) -> Result<()> {
    let path = a.scenes.join("bmw-m6/scene.pbrt");
    if !path.exists() {
        bail!(
            "{} not found (pass --scenes or set RAYFARM_SCENES)",
            path.display()
        );
    }
    let t = Instant::now();
    let mut diag = Diagnostics::default();
    let (scene, info) =
        load_scene(&path, &Overrides::default(), &mut diag).map_err(anyhow::Error::from)?;
    println!(
        "bmw-m6: {} triangles, loaded in {:.2}s (parse {:.2}s, build {:.2}s)",
        info.triangles,
        t.elapsed().as_secs_f64(),
        info.parse_seconds,
        info.build_seconds
    );
    // Every triangle of bmw-m6 is in the world's opaque BLAS; bench that BVH directly.
    let blas = scene
        .world
        .blases
        .first()
        .context("scene has no geometry")?;
    let mut tris = Vec::with_capacity(info.triangles);
    for m in &blas.meshes {
        for i in 0..m.mesh.len() as u32 {
            tris.push(m.mesh.corners(i));
        }
    }
    let t = Instant::now();
    let bvh = TriBvh::build(&tris);
    println!(
        "BVH build {:.2}s, {} nodes, {:.1} MB, SIMD traversal: {}",
        t.elapsed().as_secs_f64(),
        bvh.node_count(),
        bvh.memory_bytes() as f64 / 1e6,
        bvh.uses_simd()
    );
    let (lo, hi) = bvh.bounds();
    let scale = (hi - lo).length();
    let sets = [
        ("(a) uniform in bounds", rays_uniform(a.rays, lo, hi)),
        (
            "(b) from surfaces",
            rays_from_surfaces(a.rays, &tris, scale),
        ),
    ];
    if let Some(dir) = &a.export_rays {
        export_rays(dir, &tris, &sets)?;
    }
    println!(
        "single thread, {} rays per set, best of {}:",
        a.rays, a.repeat
    );
    for (name, rays) in &sets {
        let (tc, hits) = time_best(a.repeat, || {
            rays.iter().filter(|r| bvh.intersect(r).is_some()).count()
        });
        let (to, occ) = time_best(a.repeat, || rays.iter().filter(|r| bvh.occluded(r)).count());
        println!(
            "  {name:<24} closest-hit {:6.2} Mrays/s ({:4.1}% hit)   any-hit {:6.2} Mrays/s ({:4.1}% occluded)",
            rays.len() as f64 / tc / 1e6,
            100.0 * hits as f64 / rays.len() as f64,
            rays.len() as f64 / to / 1e6,
            100.0 * occ as f64 / rays.len() as f64
        );
    }
    Ok(())
}

/// Write the triangles and both ray sets as little-endian `f32` records:
/// `triangles.f32` (three corners a triangle), `rays-a.f32` and `rays-b.f32` (origin and
/// direction a ray; every ray spans `0..∞`).
fn export_rays(dir: &Path, tris: &[[Vec3; 3]], sets: &[(&str, Vec<Ray>); 2]) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let write = |name: &str, floats: &mut dyn Iterator<Item = f32>| -> Result<()> {
        let path = dir.join(name);
        let bytes: Vec<u8> = floats.flat_map(f32::to_le_bytes).collect();
        std::fs::write(&path, bytes).with_context(|| format!("writing {}", path.display()))
    };
    write(
        "triangles.f32",
        &mut tris.iter().flatten().flat_map(|v| v.to_array()),
    )?;
    for ((_, rays), name) in sets.iter().zip(["rays-a.f32", "rays-b.f32"]) {
        write(
            name,
            &mut rays
                .iter()
                .flat_map(|r| r.origin.to_array().into_iter().chain(r.dir.to_array())),
        )?;
    }
    println!(
        "exported {} triangles and 2 × {} rays to {} (bench/anchors/embree_rays.c reads them)",
        tris.len(),
        sets[0].1.len(),
        dir.display()
    );
    Ok(())
}

/// Every shared scene (each folder of `--scenes` with a `scene.pbrt`) at its own
/// resolution and `--scenes-spp`: samples per second and rays per CPU-second, the
/// single process's speed across scenes rather than on two.
fn bench_scenes(a: &BenchArgs) -> Result<()> {
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(&a.scenes)
        .with_context(|| format!("reading {} (pass --scenes)", a.scenes.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|d| d.join("scene.pbrt").is_file())
        .collect();
    dirs.sort();
    if dirs.is_empty() {
        bail!("no folder of {} holds a scene.pbrt", a.scenes.display());
    }
    println!(
        "{} spp, {} threads, each scene at its own resolution:",
        a.scenes_spp, a.threads
    );
    println!(
        "  {:<24} {:>10} {:>12} {:>14} {:>10}",
        "scene", "size", "Msamples/s", "Mrays/CPU-s", "seconds"
    );
    for dir in dirs {
        let name = dir
            .file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into());
        let ov = Overrides {
            spp: Some(a.scenes_spp),
            ..Default::default()
        };
        let mut diag = Diagnostics::default();
        let (scene, _) = load_scene(&dir.join("scene.pbrt"), &ov, &mut diag)
            .map_err(anyhow::Error::from)
            .with_context(|| format!("loading {}", dir.display()))?;
        let cpu0 = process_cpu_seconds();
        let (img, st) = render(&scene, a.threads, &Progress::default())?;
        let cpu = process_cpu_seconds() - cpu0;
        let rays = (st.rays.closest + st.rays.shadow) as f64;
        println!(
            "  {name:<24} {:>10} {:>12.3} {:>14.3} {:>10.2}",
            format!("{}x{}", img.width, img.height),
            st.samples as f64 / st.seconds / 1e6,
            rays / cpu.max(1e-9) / 1e6,
            st.seconds
        );
    }
    Ok(())
}

fn bench_render(a: &BenchArgs) -> Result<()> {
    for (name, spp) in [("cornell-box", 64u32), ("bmw-m6", 16)] {
        let path = a.scenes.join(name).join("scene.pbrt");
        if !path.exists() {
            bail!(
                "{} not found (pass --scenes or set RAYFARM_SCENES)",
                path.display()
            );
        }
        let mut diag = Diagnostics::default();
        let ov = Overrides {
            spp: Some(spp),
            ..Default::default()
        };
        let (scene, _) = load_scene(&path, &ov, &mut diag).map_err(anyhow::Error::from)?;
        let (img, st) = render(&scene, a.threads, &Progress::default())?;
        let rays = st.rays.closest + st.rays.shadow;
        println!(
            "{name}: {}x{} at {spp} spp on {} threads: {:.2} Msamples/s, {:.2} Mrays/s ({:.2}s)",
            img.width,
            img.height,
            a.threads,
            st.samples as f64 / st.seconds / 1e6,
            rays as f64 / st.seconds / 1e6,
            st.seconds
        );
    }
    Ok(())
}

/// Load speed of one treelet blob (read from the page cache, validated, decoded into the
/// structures the tracer uses) for scenes of 1, 4 and 16 treelets: the time must not grow
/// with the scene.
fn bench_load(a: &BenchArgs) -> Result<()> {
    use rayfarm_render::prepared::blob::{AlignedBuf, BlobBytes};
    use rayfarm_render::prepared::{PrepareOptions, TreeletView, prepare};
    let dir = std::env::temp_dir().join(format!("rayfarm-bench-load-{}", std::process::id()));
    // About 95 bytes per triangle of a smooth subdivided mesh in a treelet; an icosahedron
    // refined 8 times has 1,310,720 triangles.
    let per_copy = 1_310_720u64 * 95;
    println!(
        "load: one treelet blob of about {} per scene size:",
        crate::size::show_size(a.treelet_bytes)
    );
    for &scale in &a.scales {
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir)?;
        let copies = ((a.treelet_bytes * scale as u64).div_ceil(per_copy)).max(1);
        let mut text = String::from(
            "LookAt 0 0 -10 0 0 0 0 1 0\nCamera \"perspective\"\nWorldBegin\nLightSource \"infinite\"\n",
        );
        for c in 0..copies {
            text += &format!(
                "AttributeBegin\nTranslate {} 0 0\nShape \"loopsubdiv\" \"integer levels\" 8 \"point3 P\" [ -0.526 0.851 0 0.526 0.851 0 -0.526 -0.851 0 0.526 -0.851 0 0 -0.526 0.851 0 0.526 0.851 0 -0.526 -0.851 0 0.526 -0.851 0.851 0 -0.526 0.851 0 0.526 -0.851 0 -0.526 -0.851 0 0.526 ] \"integer indices\" [ 0 11 5 0 5 1 0 1 7 0 7 10 0 10 11 1 5 9 5 11 4 11 10 2 10 7 6 7 1 8 3 9 4 3 4 2 3 2 6 3 6 8 3 8 9 4 9 5 2 4 11 6 2 10 8 6 7 9 8 1 ]\nAttributeEnd\n",
                c as f32 * 2.5
            );
        }
        let scene_path = dir.join("scene.pbrt");
        std::fs::write(&scene_path, text)?;
        let t = Instant::now();
        let mut diag = Diagnostics::default();
        let (scene, info) = load_scene(&scene_path, &Overrides::default(), &mut diag)
            .map_err(anyhow::Error::from)?;
        let build = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let m = prepare(
            &scene,
            "generated",
            &PrepareOptions {
                treelet_bytes: a.treelet_bytes,
            },
            &mut |name, data| std::fs::write(dir.join(name), data).map_err(Into::into),
        )?;
        let prep = t.elapsed().as_secs_f64();
        drop(scene);
        let big = m
            .treelets
            .iter()
            .max_by_key(|t| t.bytes)
            .context("no treelets")?;
        let path = dir.join(&big.blob);
        let _ = AlignedBuf::read_file(&path)?; // warm the page cache
        let sizes: Vec<(u32, u32)> = m.blases.iter().map(|b| (b.nodes, b.blocks)).collect();
        let (mut best_total, mut best_read) = (f64::INFINITY, f64::INFINITY);
        for _ in 0..a.repeat.max(1) {
            let t = Instant::now();
            let bytes = BlobBytes::map_file(&path)?;
            let read = t.elapsed().as_secs_f64();
            let view = TreeletView::open(bytes, &big.blob, &sizes, m.materials.len() as u32)?;
            std::hint::black_box(&view);
            best_total = best_total.min(t.elapsed().as_secs_f64());
            best_read = best_read.min(read);
        }
        println!(
            "  scene of {:>9} triangles, {:>2} treelets ({}): load one of {} in {:.3}s = {:.2} GB/s (map {:.1} GB/s); built in {:.1}s, prepared in {:.1}s",
            info.triangles,
            m.treelets.len(),
            crate::size::show_size(m.treelets.iter().map(|t| t.bytes).sum()),
            crate::size::show_size(big.bytes),
            best_total,
            big.bytes as f64 / best_total / 1e9,
            big.bytes as f64 / best_read / 1e9,
            build,
            prep
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

#[cfg(feature = "processes")]
fn bench_processes(a: &BenchArgs) -> Result<()> {
    processes::bench_processes(a)
}

#[cfg(not(feature = "processes"))]
fn bench_processes(_: &BenchArgs) -> Result<()> {
    bail!("the processes benchmark needs the `processes` feature (`--features full`)")
}

#[cfg(feature = "suite")]
fn bench_suite(a: &BenchArgs) -> Result<()> {
    suite::run(a)
}

#[cfg(not(feature = "suite"))]
fn bench_suite(_: &BenchArgs) -> Result<()> {
    bail!(
        "the benchmark suite needs the `suite` feature (`--features suite`, or `--features full`)"
    )
}

/// Run the benchmarks.
pub fn run(a: BenchArgs) -> Result<()> {
    match a.only.as_str() {
        "rays" => bench_rays(&a),
        "render" => bench_render(&a),
        "scenes" => bench_scenes(&a),
        "load" => bench_load(&a),
        "dist" => distributed::bench_dist(&a),
        "processes" => bench_processes(&a),
        "suite" => bench_suite(&a),
        "all" => {
            bench_rays(&a)?;
            bench_render(&a)?;
            bench_scenes(&a)?;
            bench_load(&a)?;
            distributed::bench_dist(&a)?;
            bench_processes(&a)
        }
        other => {
            bail!(
                "--only must be rays, render, scenes, load, dist, processes, all or suite, not '{other}'"
            )
        }
    }
}
