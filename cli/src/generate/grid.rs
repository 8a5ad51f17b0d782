//! Moana-XS…XL-like scenes (R2E2 §6): copies of a given scene on a grid, each copy its
//! own geometry (the world block is included once per copy, not instanced), so memory
//! grows with the copy count while the camera keeps the original view.
//!
//! The generated files sit next to the source scene, so every relative asset path of
//! its world block still resolves. Light sources are kept in the first copy only (a
//! repeated environment light would brighten the image); area lights, being shapes,
//! are copied with their geometry.

use super::{Generated, write_scene};
use anyhow::{Context, Result, bail};
use rayfarm_render::parse::tokenizer::{Tok, Tokenizer};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// What to generate.
#[derive(Clone, Debug)]
pub struct GridSpec {
    /// The source scene file.
    pub scene: PathBuf,
    /// Copies (≥ 1; the first is the original).
    pub copies: u32,
    /// Gap between copies as a fraction of the scene's size.
    pub gap: f64,
}

/// Byte offset of (1-based) `line`, `col` in `text`.
fn offset(text: &str, line: u32, col: u32) -> usize {
    let start: usize = text
        .split_inclusive('\n')
        .take(line.saturating_sub(1) as usize)
        .map(str::len)
        .sum();
    let rest = &text[start.min(text.len())..];
    start
        + rest
            .char_indices()
            .nth(col.saturating_sub(1) as usize)
            .map_or(rest.len(), |(i, _)| i)
}

/// Directive tokens of `text` (file `name`): (directive, byte offset).
fn directives(name: &Path, text: &str) -> Result<Vec<(String, usize)>> {
    let mut t = Tokenizer::new(Arc::from(name), text.as_bytes().to_vec());
    let mut out = Vec::new();
    while let Some((tok, loc)) = t.next_token()? {
        if let Tok::Ident(d) = tok {
            out.push((d, offset(text, loc.line, loc.col)));
        }
    }
    Ok(out)
}

/// Split a scene into what comes before `WorldBegin` and its world block.
fn split_world(name: &Path, text: &str) -> Result<(String, String)> {
    let ds = directives(name, text)?;
    let Some((_, at)) = ds.iter().find(|(d, _)| d == "WorldBegin") else {
        bail!("{}: no WorldBegin", name.display());
    };
    Ok((
        text[..*at].to_string(),
        text[*at + "WorldBegin".len()..].to_string(),
    ))
}

/// The world block without its `LightSource` directives.
fn without_lights(name: &Path, body: &str) -> Result<String> {
    let ds = directives(name, body)?;
    let mut out = String::with_capacity(body.len());
    let mut from = 0;
    for (k, (d, at)) in ds.iter().enumerate() {
        if d == "LightSource" {
            out.push_str(&body[from..*at]);
            from = ds.get(k + 1).map_or(body.len(), |n| n.1);
        }
    }
    out.push_str(&body[from..]);
    Ok(out)
}

/// Write the grid scene next to `spec.scene`; returns what was written.
pub fn generate(spec: &GridSpec) -> Result<Generated> {
    if spec.copies == 0 {
        bail!("--copies must be at least 1");
    }
    let src = &spec.scene;
    let text =
        std::fs::read_to_string(src).with_context(|| format!("reading {}", src.display()))?;
    let (header, body) = split_world(src, &text)?;
    let copy = without_lights(src, &body)?;
    // The source's size sets the spacing; its triangles the expected size.
    let mut diag = rayfarm_render::diag::Diagnostics::default();
    let (scene, info) = rayfarm_render::builder::load_scene(src, &Default::default(), &mut diag)
        .with_context(|| format!("loading {}", src.display()))?;
    let b = scene.world.bounds;
    let size = b.max - b.min;
    if !size.is_finite() {
        bail!(
            "{}: the scene has no finite geometry to copy",
            src.display()
        );
    }
    let (sx, sz) = (
        f64::from(size.x.max(1e-3)) * (1.0 + spec.gap),
        f64::from(size.z.max(1e-3)) * (1.0 + spec.gap),
    );
    let dir = src.parent().unwrap_or(Path::new("."));
    let stem = src
        .file_stem()
        .map_or("scene".into(), |s| s.to_string_lossy().into_owned());
    let n = spec.copies;
    let world_name = format!("{stem}-grid-world.pbrt");
    let copy_name = format!("{stem}-grid-copy.pbrt");
    write_scene(dir, &world_name, &body)?;
    write_scene(dir, &copy_name, &copy)?;
    let cols = (n as f64).sqrt().ceil() as u32;
    let mut w = format!(
        "# rayfarm generate grid: {n} copies of {}\n{header}WorldBegin\nInclude \"{world_name}\"\n",
        src.display()
    );
    for k in 1..n {
        let (i, j) = (k % cols, k / cols);
        let _ = writeln!(
            w,
            "AttributeBegin Translate {:.4} 0 {:.4} Include \"{copy_name}\" AttributeEnd",
            i as f64 * sx,
            j as f64 * sz
        );
    }
    let mut g = Generated::default();
    // Each copy holds the source's stored triangles (its instanced objects are redefined
    // identically, so they stay shared).
    g.add_mesh(
        info.triangles as u64 * n as u64,
        info.triangles as u64 * n as u64 / 2,
    );
    g.scene = write_scene(dir, &format!("{stem}-grid{n}.pbrt"), &w)?;
    g.files.push(dir.join(world_name));
    g.files.push(dir.join(copy_name));
    Ok(g)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lights_are_cut_out_of_the_copies_and_nothing_else() {
        let body = "\nLightSource \"infinite\" \"rgb L\" [1 1 1]\n\
                    AttributeBegin\n  AreaLightSource \"diffuse\" \"rgb L\" [4 4 4]\n  \
                    Shape \"sphere\"\nAttributeEnd\nLightSource \"distant\"\n";
        let c = without_lights(Path::new("x.pbrt"), body).unwrap();
        // Only the AreaLightSource's "LightSource" remains.
        assert_eq!(c.matches("LightSource").count(), 1, "{c}");
        assert!(
            c.contains("AreaLightSource \"diffuse\" \"rgb L\" [4 4 4]"),
            "{c}"
        );
        assert!(c.contains("Shape \"sphere\""), "{c}");
        let (h, w) = split_world(
            Path::new("x.pbrt"),
            "Film \"rgb\"\n# WorldBegin\nWorldBegin\nShape \"sphere\"",
        )
        .unwrap();
        assert_eq!(h, "Film \"rgb\"\n# WorldBegin\n");
        assert_eq!(w, "\nShape \"sphere\"");
    }
}
