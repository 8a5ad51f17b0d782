//! `rayfarm prepare` and `rayfarm inspect`: cut a scene into treelet blobs in a local
//! directory or S3, and show what a prepared scene holds.

use crate::size::{parse_size, show_size};
use anyhow::{Context, Result};
use clap::Args;
use rayfarm_render::builder::{Overrides, load_scene};
use rayfarm_render::diag::Diagnostics;
use rayfarm_render::prepared::{MANIFEST, Manifest, PrepareOptions, parse_manifest, prepare};
use rayfarm_store::{BlobStore, open_store};
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `rayfarm prepare`.
#[derive(Args, Debug)]
pub struct PrepareArgs {
    /// The pbrt-v4 scene file.
    pub scene: PathBuf,
    /// Where to store the prepared scene: a directory or s3://bucket/prefix.
    #[arg(long)]
    pub out: String,
    /// Byte budget of one treelet (units: KiB, MiB, GiB, kB, MB, GB).
    #[arg(long, default_value = "1GiB", value_parser = parse_size)]
    pub treelet_bytes: u64,
    /// Do not print the treelet table.
    #[arg(long)]
    pub quiet: bool,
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
    let loaded = load_scene(&a.scene, &Overrides::default(), &mut diag);
    for w in diag.warnings() {
        eprintln!("warning: {w}");
    }
    let (scene, info) = loaded.map_err(anyhow::Error::from)?;
    let store = open_store(&a.out).with_context(|| format!("opening {}", a.out))?;
    let mut written = 0u64;
    let manifest = prepare(
        &scene,
        &a.scene.display().to_string(),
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
