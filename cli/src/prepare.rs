//! `rayfarm prepare` and `rayfarm inspect`: cut a scene into treelet blobs in a local
//! directory or S3, and show what a prepared scene holds.

use crate::generate::parse_count;
use crate::size::{parse_size, show_size};
use anyhow::{Context, Result};
use clap::Args;
use rayfarm_render::builder::{BuildOptions, Overrides, load_scene_streamed};
use rayfarm_render::diag::Diagnostics;
use rayfarm_render::prepared::{
    BlobBytes, BlobIoError, MANIFEST, Manifest, PrepareOptions, SpillWriter, parse_manifest,
    prepare_world,
};
use rayfarm_render::world::split::MAX_BLAS_TRIANGLES;
use rayfarm_store::{BlobStore, StoreError, open_store};
use rayfarm_telemetry::cpu::peak_rss_bytes;
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `rayfarm prepare`.
#[derive(Args, Debug)]
pub struct PrepareArgs {
    /// The pbrt-v4 scene file, or `s3://bucket/dir/scene.pbrt` (everything under
    /// `s3://bucket/dir/` is fetched first: the PLYs and textures beside it).
    pub scene: PathBuf,
    /// Where to store the prepared scene: a directory or s3://bucket/prefix.
    #[arg(long)]
    pub out: String,
    /// Byte budget of one treelet (units: KiB, MiB, GiB, kB, MB, GB).
    #[arg(long, default_value = "1GiB", value_parser = parse_size)]
    pub treelet_bytes: u64,
    /// Triangles of one BLAS at most: a mesh (or the flat world) with more is split
    /// spatially into several before its BVH is built, so that building stays within
    /// memory (a BVH build takes a few hundred bytes a triangle while it runs).
    #[arg(long, default_value_t = MAX_BLAS_TRIANGLES as u64, value_parser = parse_count)]
    pub max_blas_triangles: u64,
    /// Do not print the treelet table.
    #[arg(long)]
    pub quiet: bool,
    /// Print where the time and the memory went: each stage's seconds and the peak
    /// resident memory (VmHWM) after loading the scene and at the end.
    #[arg(long)]
    pub stats: bool,
    /// Write the same figures as JSON to this file (what the scaling suite reads).
    #[arg(long)]
    pub stats_json: Option<PathBuf>,
    /// Where the built BLASes are spilled while the scene is cut (an unlinked temporary
    /// file of about the prepared scene's size); default: the output directory when it
    /// is local, else the system's temporary directory.
    #[arg(long, env = "RAYFARM_SPILL_DIR")]
    pub spill_dir: Option<PathBuf>,
}

/// Where `rayfarm prepare`'s time and memory went (`--stats-json`).
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct PrepareStats {
    /// Seconds parsing the scene file.
    pub parse_seconds: f64,
    /// Seconds loading meshes and images and building the BVHs.
    pub build_seconds: f64,
    /// Seconds cutting, packing and writing the blobs and the manifest.
    pub cut_seconds: f64,
    /// Peak resident memory (VmHWM) once the scene was loaded and built.
    pub loaded_peak_rss_bytes: u64,
    /// Peak resident memory (VmHWM) of the whole run.
    pub peak_rss_bytes: u64,
    /// Peak resident memory of cutting and writing alone (VmHWM reset once the scene was
    /// built; `None` where it cannot be reset): the stage whose tables grow with the
    /// scene, where loading and building peak with its largest objects.
    #[serde(default)]
    pub cut_peak_rss_bytes: Option<u64>,
    /// Bytes of the blobs written (the prepared scene's size).
    pub blob_bytes: u64,
    /// Treelets written.
    pub treelets: usize,
    /// Triangles of the scene (instanced geometry counted once).
    pub triangles: u64,
    /// Bytes of the spill file the built BLASes were read back from.
    #[serde(default)]
    pub spill_bytes: u64,
}

/// Arguments of `rayfarm inspect`.
#[derive(Args, Debug)]
pub struct InspectArgs {
    /// A prepared scene: its directory or s3://bucket/prefix, or its manifest.json.
    pub prepared: String,
}

/// Run `rayfarm prepare`.
pub fn run_prepare(a: PrepareArgs) -> Result<()> {
    let t0 = Instant::now();
    let mut diag = Diagnostics::default();
    let build = BuildOptions {
        max_blas_triangles: usize::try_from(a.max_blas_triangles).unwrap_or(usize::MAX),
    };
    let store = open_store(&a.out).with_context(|| format!("opening {}", a.out))?;
    let spill_dir = match &a.spill_dir {
        Some(d) => d.clone(),
        None if !a.out.starts_with("s3://") => PathBuf::from(&a.out),
        None => std::env::temp_dir(),
    };
    // Each BLAS goes to the spill file as soon as it is built, so that the scene's
    // geometry is never all in memory; the cut reads it back through a mapping.
    std::fs::create_dir_all(&spill_dir)
        .with_context(|| format!("making the directory {}", spill_dir.display()))?;
    let source = a.scene.display().to_string();
    // A scene in S3 is fetched beside the spill file (its directory goes with `fetched`).
    let fetched = match source.strip_prefix("s3://") {
        Some(_) => Some(fetch_scene(&source, &spill_dir)?),
        None => None,
    };
    let scene_path = match &fetched {
        Some((dir, file)) => dir.path().join(file),
        None => a.scene.clone(),
    };
    let mut spill = SpillWriter::new(&spill_dir)?;
    let loaded = load_scene_streamed(
        &scene_path,
        &Overrides::default(),
        &build,
        &mut diag,
        &mut |id, blas| spill.spill(id, blas).map_err(Into::into),
    );
    for w in diag.warnings() {
        eprintln!("warning: {w}");
    }
    let (scene, placed, info) = loaded.map_err(anyhow::Error::from)?;
    let world = spill.finish(placed)?;
    let loaded_peak = peak_rss_bytes();
    let cut_peak_known = rayfarm_telemetry::cpu::reset_peak_rss();
    let t_cut = Instant::now();
    let mut written = 0u64;
    let manifest = prepare_world(
        &scene,
        &world,
        &source,
        &PrepareOptions {
            treelet_bytes: a.treelet_bytes,
        },
        &mut |name, data| {
            written += data.len() as u64;
            store.put(name, data).map_err(Into::into)
        },
    )?;
    let json = serde_json::to_vec_pretty(&manifest)?;
    store
        .put(MANIFEST, &json)
        .with_context(|| format!("writing {MANIFEST} to {}", store.location()))?;
    let stats = PrepareStats {
        parse_seconds: info.parse_seconds,
        build_seconds: info.build_seconds,
        cut_seconds: t_cut.elapsed().as_secs_f64(),
        loaded_peak_rss_bytes: loaded_peak,
        peak_rss_bytes: peak_rss_bytes().max(loaded_peak),
        cut_peak_rss_bytes: cut_peak_known.then(peak_rss_bytes),
        blob_bytes: written,
        treelets: manifest.treelets.len(),
        triangles: info.triangles as u64,
        spill_bytes: world.bytes(),
    };
    if a.stats {
        println!(
            "stats: parse {:.2}s, load and build {:.2}s (peak memory {}), cut and write {:.2}s{}; \
             peak memory (VmHWM) {} for {} of blobs ({:.2}x)",
            stats.parse_seconds,
            stats.build_seconds,
            show_size(stats.loaded_peak_rss_bytes),
            stats.cut_seconds,
            stats.cut_peak_rss_bytes.map_or(String::new(), |b| format!(
                " (peak memory {})",
                show_size(b)
            )),
            show_size(stats.peak_rss_bytes),
            show_size(written),
            stats.peak_rss_bytes as f64 / written.max(1) as f64
        );
    }
    if let Some(path) = &a.stats_json {
        std::fs::write(path, serde_json::to_vec_pretty(&stats)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    if !a.quiet {
        print_table(&manifest);
        println!(
            "{} triangles -> {} treelets and {} texture partitions ({} in all) in {} in {:.2}s",
            info.triangles,
            manifest.treelets.len(),
            manifest.texture_partitions.len(),
            show_size(written),
            store.location(),
            t0.elapsed().as_secs_f64()
        );
    }
    Ok(())
}

/// Fetch everything under the directory of the scene file at `url` (`s3://bucket/dir/
/// scene.pbrt`) into a new temporary directory in `into`: the directory and the scene
/// file's name in it.
fn fetch_scene(url: &str, into: &std::path::Path) -> Result<(tempfile::TempDir, String)> {
    let (dir, file) = url
        .rsplit_once('/')
        .filter(|(d, f)| !f.is_empty() && d.len() > "s3://".len())
        .with_context(|| format!("{url}: expected s3://bucket/[dir/]scene.pbrt"))?;
    let store = open_store(dir).with_context(|| format!("opening {dir}"))?;
    let listed = store
        .list()
        .with_context(|| format!("listing {}", store.location()))?;
    if !listed.iter().any(|l| l.name == file) {
        anyhow::bail!("{url}: no such scene file in {}", store.location());
    }
    let local = tempfile::Builder::new()
        .prefix("rayfarm-scene-")
        .tempdir_in(into)
        .with_context(|| format!("making a directory in {}", into.display()))?;
    let mut bytes = 0u64;
    for l in &listed {
        let rel = std::path::Path::new(&l.name);
        if !rel
            .components()
            .all(|c| matches!(c, std::path::Component::Normal(_)))
        {
            anyhow::bail!(
                "{}: the object name '{}' is not a relative path",
                store.location(),
                l.name
            );
        }
        let path = local.path().join(rel);
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent)
                .with_context(|| format!("making {}", parent.display()))?;
        }
        let data = store
            .get(&l.name)
            .with_context(|| format!("fetching {} from {}", l.name, store.location()))?;
        std::fs::write(&path, data.as_slice())
            .with_context(|| format!("writing {}", path.display()))?;
        bytes += l.size;
    }
    tracing::info!(
        scene = url,
        files = listed.len(),
        bytes,
        "fetched the scene"
    );
    Ok((local, file.to_string()))
}

/// Read a prepared scene's manifest from a directory, an s3:// prefix or the manifest
/// itself; returns the store holding its blobs.
pub fn open_prepared(url: &str) -> Result<(Box<dyn BlobStore>, Manifest)> {
    let base = url
        .strip_suffix(MANIFEST)
        .map(|b| b.trim_end_matches('/'))
        .unwrap_or(url);
    let base = if base.is_empty() { "." } else { base };
    let store = open_store(base).with_context(|| format!("opening {base}"))?;
    let bytes = store
        .get(MANIFEST)
        .with_context(|| format!("reading the manifest of {url}"))?;
    let m = parse_manifest(&bytes, &format!("{}/{MANIFEST}", store.location()))?;
    Ok((store, m))
}

/// Fetch a blob of a prepared scene that a render keeps for its whole length: a local
/// file is mapped (its pages are the scene, shared with the page cache and never
/// copied), a remote one read into an aligned buffer.
pub fn fetch_kept(store: &dyn BlobStore, name: &str) -> Result<BlobBytes, BlobIoError> {
    if let Some(path) = store.local_path(name) {
        return BlobBytes::map_file(&path).map_err(|e| {
            if e.kind() == std::io::ErrorKind::NotFound {
                StoreError::NotFound {
                    name: name.to_string(),
                    location: store.location(),
                }
                .into()
            } else {
                format!("mapping {}: {e}", path.display()).into()
            }
        });
    }
    Ok(BlobBytes::Owned(Box::new(store.get(name)?)))
}

/// Whether a scene argument names a prepared scene rather than a pbrt-v4 file.
pub fn is_prepared(arg: &str) -> bool {
    arg.starts_with("s3://")
        || arg.ends_with(".json")
        || std::path::Path::new(arg).join(MANIFEST).exists()
}

/// Run `rayfarm inspect`.
pub fn run_inspect(a: InspectArgs) -> Result<()> {
    let (store, m) = open_prepared(&a.prepared)?;
    println!(
        "{} (from {}), treelet budget {}",
        store.location(),
        m.source,
        show_size(m.treelet_bytes)
    );
    print_table(&m);
    Ok(())
}

fn print_table(m: &Manifest) {
    println!(
        "{:>4}  {:>12}  {:>10}  {:>9}  {:>5}  instances copied",
        "id", "bytes", "triangles", "nodes", "parts"
    );
    for t in &m.treelets {
        println!(
            "{:>4}  {:>12}  {:>10}  {:>9}  {:>5}  {}",
            t.id,
            t.bytes,
            t.triangles,
            t.nodes,
            t.parts.len(),
            t.instances_copied.join(", ")
        );
    }
    let max = m.treelets.iter().map(|t| t.bytes).max().unwrap_or(0);
    let total: u64 = m.treelets.iter().map(|t| t.bytes).sum();
    println!(
        "treelets: {}, total {}, largest {} (budget {}); expected treelet crossings per ray: {:.3}",
        m.treelets.len(),
        show_size(total),
        show_size(max),
        show_size(m.treelet_bytes),
        m.expected_crossings_per_ray
    );
    for b in &m.blases {
        println!(
            "  BLAS '{}': {} triangles, {} nodes, root in treelet {}{}",
            b.name,
            b.triangles,
            b.nodes,
            b.root_treelet,
            if b.copied {
                ", copied whole into the root treelet"
            } else {
                ""
            }
        );
    }
    for p in &m.texture_partitions {
        println!(
            "  texture partition {}: {} ({} images)",
            p.id,
            show_size(p.bytes),
            p.images.len()
        );
    }
}
