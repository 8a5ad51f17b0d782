//! `rayfarm bench`: throughput figures of the render core, printed (never asserted):
//! single-thread ray queries on bmw-m6's geometry for two ray sets, and path-tracing
//! speed on cornell-box and bmw-m6.

use anyhow::{Context, Result, bail};
use clap::Args;
use glam::{Vec2, Vec3};
use rayfarm_render::accel::{Ray, TriBvh};
use rayfarm_render::build::{Overrides, load_scene};
use rayfarm_render::diag::Diagnostics;
use rayfarm_render::math::hash::{hash_to_unit, mix64};
use rayfarm_render::math::warp::{uniform_sphere, uniform_triangle};
use rayfarm_render::render::{Progress, render};
use std::path::PathBuf;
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
    /// Which benchmarks: rays, render or all.
    #[arg(long, default_value = "all")]
    pub only: String,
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

/// Run the benchmarks.
pub fn run(a: BenchArgs) -> Result<()> {
    match a.only.as_str() {
        "rays" => bench_rays(&a),
        "render" => bench_render(&a),
        "all" => {
            bench_rays(&a)?;
            bench_render(&a)
        }
        other => bail!("--only must be rays, render or all, not '{other}'"),
    }
}
