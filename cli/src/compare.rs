//! `rayfarm compare A B`: whether two images are the same render, within the bound the
//! distributed renderers guarantee (|a − b| ≤ tol·max(|a|, |b|) + tol/10 per value).

use anyhow::{Result, bail};
use clap::Args;
use rayfarm_render::imageio::{ColorEncoding, read_image};
use rayfarm_render::progressive::relative_rms_error;
use std::path::PathBuf;

/// Arguments of `rayfarm compare`.
#[derive(Args)]
pub struct CompareArgs {
    /// The first image (EXR, PNG, …).
    pub a: PathBuf,
    /// The second image.
    pub b: PathBuf,
    /// Relative tolerance per value.
    #[arg(long, default_value_t = 1e-5)]
    pub tolerance: f64,
    /// Instead of checking that they match, print the relative RMS error of A against B
    /// as the reference (luminance, ε = 0.01): the figure `render --noise` bounds.
    #[arg(long)]
    pub error: bool,
}

/// Run `rayfarm compare`: fails naming the first value out of bounds.
pub fn run(a: CompareArgs) -> Result<()> {
    let ia = read_image(&a.a, ColorEncoding::Linear)?;
    let ib = read_image(&a.b, ColorEncoding::Linear)?;
    if (ia.width, ia.height) != (ib.width, ib.height) {
        bail!(
            "{} is {}x{} but {} is {}x{}",
            a.a.display(),
            ia.width,
            ia.height,
            a.b.display(),
            ib.width,
            ib.height
        );
    }
    let ch = (ia.pixels.len() / (ia.width as usize * ia.height as usize).max(1)).max(1);
    if a.error {
        if ch < 3 {
            bail!(
                "--error needs RGB images; {} has {ch} channels",
                a.a.display()
            );
        }
        let rgb = |v: &[f32]| -> Vec<f32> {
            v.chunks_exact(ch)
                .flat_map(|p| [p[0], p[1], p[2]])
                .collect()
        };
        let e = relative_rms_error(&rgb(&ia.pixels), &rgb(&ib.pixels));
        println!(
            "relative RMS error of {} against {}: {e:.5} ({}x{})",
            a.a.display(),
            a.b.display(),
            ia.width,
            ia.height
        );
        return Ok(());
    }
    let mut worst = 0f64;
    for (i, (x, y)) in ia.pixels.iter().zip(&ib.pixels).enumerate() {
        let (x, y) = (*x as f64, *y as f64);
        let d = (x - y).abs();
        let m = x.abs().max(y.abs());
        if d > a.tolerance * m + a.tolerance / 10.0 || x.is_nan() != y.is_nan() {
            let p = i / ch;
            bail!(
                "pixel ({}, {}) channel {}: {x} vs {y} (difference {d:.3e} above the tolerance)",
                p % ia.width as usize,
                p / ia.width as usize,
                i % ch
            );
        }
        worst = worst.max(d / m.max(1e-12));
    }
    println!(
        "{} and {} match: {}x{}, largest relative difference {worst:.3e}",
        a.a.display(),
        a.b.display(),
        ia.width,
        ia.height
    );
    Ok(())
}
