//! The suite's plots, drawn from its result file with plotters into PNGs: time
//! breakdown per run, efficiency against the single process, per-worker load time
//! against scene size, bytes per ray transfer, and paths/s over a render (as R2E2's
//! figure 9).

use super::{RunRecord, SuiteResult};
use anyhow::{Context, Result, anyhow};
use plotters::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::Once;

const SIZE: (u32, u32) = (1000, 620);

/// One line of a chart: its legend, its points, its style.
type Line = (String, Vec<(f64, f64)>, ShapeStyle);
/// One part of a stacked bar: its name, colour, and span of a run.
type Stack = (&'static str, RGBColor, fn(&RunRecord) -> (f64, f64));
const FONT: &str = "sans-serif";

/// Fonts tried for the labels (plotters draws text with a TrueType font it is given).
const FONT_FILES: [&str; 4] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
];

fn register_font() -> Result<()> {
    static ONCE: Once = Once::new();
    let mut out = Ok(());
    ONCE.call_once(|| {
        let env = std::env::var("RAYFARM_PLOT_FONT").ok();
        let path = env
            .iter()
            .map(String::as_str)
            .chain(FONT_FILES)
            .find(|p| Path::new(p).exists());
        out = match path {
            None => Err(anyhow!(
                "no font for the plot labels: install fonts-dejavu-core or set \
                 RAYFARM_PLOT_FONT to a .ttf file (tried {})",
                FONT_FILES.join(", ")
            )),
            Some(p) => std::fs::read(p)
                .with_context(|| format!("reading {p}"))
                .and_then(|b| {
                    let bytes: &'static [u8] = Box::leak(b.into_boxed_slice());
                    plotters::style::register_font(FONT, FontStyle::Normal, bytes)
                        .map_err(|_| anyhow!("{p} is not a usable TrueType font"))
                }),
        };
    });
    out
}

/// Draw into a PNG at `path` with `f`.
fn png(
    path: &Path,
    f: impl FnOnce(&DrawingArea<BitMapBackend, plotters::coord::Shift>) -> Result<()>,
) -> Result<()> {
    let mut buf = vec![0u8; (SIZE.0 * SIZE.1 * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, SIZE).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
        f(&root)?;
        root.present().map_err(|e| anyhow!("{e}"))?;
    }
    image::RgbImage::from_raw(SIZE.0, SIZE.1, buf)
        .ok_or_else(|| anyhow!("plot buffer size"))?
        .save(path)
        .with_context(|| format!("writing {}", path.display()))
}

fn e<E: std::fmt::Display>(x: E) -> anyhow::Error {
    anyhow!("drawing: {x}")
}

fn series_of<'a>(r: &'a SuiteResult, mode: &str, gb: f64) -> Vec<&'a RunRecord> {
    let mut v: Vec<&RunRecord> = r
        .runs
        .iter()
        .filter(|x| x.mode == mode && x.scene_gb == gb)
        .collect();
    v.sort_by_key(|x| x.workers);
    v
}

fn modes(r: &SuiteResult) -> Vec<String> {
    let mut m: Vec<String> = r.runs.iter().map(|x| x.mode.clone()).collect();
    m.sort();
    m.dedup();
    m
}

fn sizes(r: &SuiteResult) -> Vec<f64> {
    r.scenes.iter().map(|s| s.target_gb).collect()
}

fn worker_counts(r: &SuiteResult) -> Vec<u32> {
    let mut w: Vec<u32> = r.runs.iter().map(|x| x.workers).collect();
    w.sort();
    w.dedup();
    w
}

fn style(i: usize, mode: &str) -> ShapeStyle {
    let c = Palette99::pick(i).to_rgba();
    if mode == "embedded" {
        c.stroke_width(2)
    } else {
        c.stroke_width(3)
    }
}

/// A line chart of `lines` (label, points, style) with axis descriptions.
fn lines(
    path: &Path,
    title: &str,
    (xd, yd): (&str, &str),
    lines: &[Line],
    y_from_zero: bool,
) -> Result<()> {
    let pts = lines.iter().flat_map(|l| l.1.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in pts {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if x0 > x1 {
        (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
    }
    if y_from_zero {
        y0 = 0.0;
    }
    let pad = |a: f64, b: f64| ((b - a).abs() * 0.08).max(1e-6);
    let (xp, yp) = (pad(x0, x1), pad(y0, y1));
    png(path, |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(title, (FONT, 26))
            .margin(16)
            .x_label_area_size(56)
            .y_label_area_size(80)
            .build_cartesian_2d(
                (x0 - xp)..(x1 + xp),
                (y0 - if y_from_zero { 0.0 } else { yp })..(y1 + yp),
            )
            .map_err(e)?;
        chart
            .configure_mesh()
            .x_desc(xd)
            .y_desc(yd)
            .axis_desc_style((FONT, 20))
            .label_style((FONT, 16))
            .draw()
            .map_err(e)?;
        for (label, p, st) in lines {
            let st = *st;
            chart
                .draw_series(LineSeries::new(p.iter().copied(), st))
                .map_err(e)?
                .label(label.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], st));
            chart
                .draw_series(p.iter().map(|&q| Circle::new(q, 4, st.filled())))
                .map_err(e)?;
        }
        chart
            .configure_series_labels()
            .label_font((FONT, 15))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(e)?;
        Ok(())
    })
}

fn time_breakdown(r: &SuiteResult, path: &Path) -> Result<()> {
    let mut runs: Vec<&RunRecord> = r.runs.iter().collect();
    runs.sort_by(|a, b| {
        a.scene_gb
            .total_cmp(&b.scene_gb)
            .then(a.mode.cmp(&b.mode))
            .then(a.workers.cmp(&b.workers))
    });
    let ymax = runs
        .iter()
        .map(|x| x.load_seconds + x.profile_seconds + x.trace_seconds)
        .fold(1e-3, f64::max)
        * 1.1;
    let n = runs.len().max(1);
    let labels: Vec<String> = runs
        .iter()
        .map(|x| format!("{}G {}{}", x.scene_gb, &x.mode[..1], x.workers))
        .collect();
    png(path, |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(
                "Time per run: load, profiling, tracing (e = embedded, p = processes; number = workers)",
                (FONT, 20),
            )
            .margin(16)
            .x_label_area_size(60)
            .y_label_area_size(80)
            .build_cartesian_2d(-0.6f64..(n as f64 - 0.4), 0f64..ymax)
            .map_err(e)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(n)
            .x_label_formatter(&|v| {
                let i = v.round();
                if (v - i).abs() < 0.01 && i >= 0.0 {
                    labels.get(i as usize).cloned().unwrap_or_default()
                } else {
                    String::new()
                }
            })
            .x_desc("scene size, mode, workers")
            .y_desc("wall seconds")
            .axis_desc_style((FONT, 20))
            .label_style((FONT, 11))
            .draw()
            .map_err(e)?;
        let parts: [Stack; 3] = [
            ("load", RGBColor(70, 110, 200), |x| (0.0, x.load_seconds)),
            ("profile", RGBColor(240, 170, 40), |x| {
                (x.load_seconds, x.load_seconds + x.profile_seconds)
            }),
            ("trace", RGBColor(60, 170, 90), |x| {
                let b = x.load_seconds + x.profile_seconds;
                (b, b + x.trace_seconds)
            }),
        ];
        for (name, color, span) in parts {
            chart
                .draw_series(runs.iter().enumerate().map(|(i, x)| {
                    let (a, b) = span(x);
                    Rectangle::new([(i as f64 - 0.35, a), (i as f64 + 0.35, b)], color.filled())
                }))
                .map_err(e)?
                .label(name)
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 6), (x + 16, y + 6)], color.filled())
                });
        }
        chart
            .configure_series_labels()
            .label_font((FONT, 15))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperLeft)
            .draw()
            .map_err(e)?;
        Ok(())
    })
}

fn timeline(r: &SuiteResult, path: &Path) -> Result<()> {
    // The largest scene's multi-process runs (the embedded ones keep no timeline).
    let gb = r
        .runs
        .iter()
        .filter(|x| !x.timeline.is_empty())
        .map(|x| x.scene_gb)
        .fold(f64::MIN, f64::max);
    let mut out = Vec::new();
    for (i, x) in r
        .runs
        .iter()
        .filter(|x| x.scene_gb == gb && !x.timeline.is_empty())
        .enumerate()
    {
        // paths/s over windows of at least half a second, within the render phase.
        let render: Vec<&(f64, String, u64)> =
            x.timeline.iter().filter(|t| t.1 == "rendering").collect();
        let mut pts = Vec::new();
        let mut last: Option<&(f64, String, u64)> = None;
        for t in render {
            match last {
                None => last = Some(t),
                Some(l) if t.0 - l.0 >= 0.5 => {
                    pts.push((t.0, t.2.saturating_sub(l.2) as f64 / (t.0 - l.0)));
                    last = Some(t);
                }
                _ => {}
            }
        }
        out.push((format!("{} workers", x.workers), pts, style(i, "processes")));
    }
    lines(
        path,
        &format!("Paths per second during the render phase ({gb} GB scene, worker processes)"),
        ("seconds since the job started", "paths per second"),
        &out,
        true,
    )
}

/// (scene GB, per-worker load seconds, workers) of the runs of `mode` whose workers hold
/// about the bytes a worker held in the smallest scene's run with the fewest workers.
pub fn weak_scaling(r: &SuiteResult, mode: &str) -> Vec<(f64, f64, u32)> {
    let of_mode: Vec<&RunRecord> = r.runs.iter().filter(|x| x.mode == mode).collect();
    let Some(first) = of_mode.iter().min_by(|a, b| {
        a.scene_bytes
            .cmp(&b.scene_bytes)
            .then(a.workers.cmp(&b.workers))
    }) else {
        return Vec::new();
    };
    let target = first.worker_bytes_mean.max(1.0);
    let mut pts = Vec::new();
    for gb in sizes(r) {
        let best = of_mode
            .iter()
            .filter(|x| x.scene_gb == gb && x.worker_bytes_mean > 0.0)
            .min_by(|a, b| {
                let d = |x: &RunRecord| (x.worker_bytes_mean / target).ln().abs();
                d(a).total_cmp(&d(b))
            });
        if let Some(x) = best
            && (x.worker_bytes_mean / target).ln().abs() < 0.35
        {
            pts.push((
                x.scene_bytes as f64 / 1e9,
                x.worker_load_seconds_mean,
                x.workers,
            ));
        }
    }
    pts.sort_by(|a, b| a.0.total_cmp(&b.0));
    pts
}

/// Draw every plot of `r` into `dir`; returns the files written.
pub fn draw_all(r: &SuiteResult, dir: &Path) -> Result<Vec<PathBuf>> {
    register_font()?;
    let mut files = Vec::new();
    if r.runs.is_empty() {
        // A prepare-only suite (`--suite-prepare-only`): its curve is all there is.
        let f = dir.join("prepare_memory.png");
        prepare_memory(r, &f)?;
        return Ok(vec![f]);
    }
    let f = dir.join("time_breakdown.png");
    time_breakdown(r, &f)?;
    files.push(f);

    let mut eff = Vec::new();
    let mut bpr = Vec::new();
    for (mi, mode) in modes(r).iter().enumerate() {
        for (si, gb) in sizes(r).into_iter().enumerate() {
            let s = series_of(r, mode, gb);
            let st = style(mi * 8 + si, mode);
            let e_pts: Vec<(f64, f64)> = s
                .iter()
                .filter_map(|x| x.efficiency.map(|v| (x.workers as f64, 100.0 * v)))
                .collect();
            if !e_pts.is_empty() {
                eff.push((format!("{mode}, {gb} GB"), e_pts, st));
            }
            let b_pts = s
                .iter()
                .map(|x| (x.workers as f64, x.bytes_per_ray_transfer))
                .collect();
            bpr.push((format!("{mode}, {gb} GB"), b_pts, st));
        }
    }
    let f = dir.join("efficiency.png");
    lines(
        &f,
        "Efficiency: rays per CPU-second of bag work against the single process",
        ("workers", "efficiency (%)"),
        &eff,
        true,
    )?;
    files.push(f);
    let f = dir.join("bytes_per_ray.png");
    lines(
        &f,
        "Compressed bytes per ray transfer",
        ("workers", "bytes per ray transfer"),
        &bpr,
        true,
    )?;
    files.push(f);

    let mut load = Vec::new();
    for (mi, mode) in modes(r).iter().enumerate() {
        for (wi, n) in worker_counts(r).into_iter().enumerate() {
            let mut pts: Vec<(f64, f64)> = r
                .runs
                .iter()
                .filter(|x| &x.mode == mode && x.workers == n)
                .map(|x| (x.scene_bytes as f64 / 1e9, x.worker_load_seconds_mean))
                .collect();
            pts.sort_by(|a, b| a.0.total_cmp(&b.0));
            load.push((
                format!("{mode}, {n} workers"),
                pts,
                style(mi * 8 + wi, mode),
            ));
        }
    }
    // Weak scaling, R2E2's setting: workers grow with the scene so each holds about as
    // much as a worker of the smallest scene's smallest run.
    // On a machine with fewer cores than workers, the workers share the cores while
    // they load: `× cores / workers` gives the time with a core per worker.
    for (mi, mode) in modes(r).iter().enumerate() {
        let pts = weak_scaling(r, mode);
        if pts.len() > 1 {
            let c = if mi == 0 {
                BLACK
            } else {
                RGBColor(110, 110, 110)
            };
            let wall = pts.iter().map(|p| (p.0, p.1)).collect();
            load.push((
                format!("{mode}, same bytes per worker"),
                wall,
                c.stroke_width(5),
            ));
            let per_core = pts
                .iter()
                .map(|p| {
                    (
                        p.0,
                        p.1 * r.cores as f64 / f64::from(p.2.max(r.cores as u32)),
                    )
                })
                .collect();
            let c2 = if mi == 0 {
                RGBColor(200, 0, 0)
            } else {
                RGBColor(200, 120, 120)
            };
            load.push((
                format!("{mode}, same bytes per worker, a core each"),
                per_core,
                c2.stroke_width(5),
            ));
        }
    }
    let f = dir.join("load_time.png");
    lines(
        &f,
        "Per-worker load time against scene size (render phase, mean over workers)",
        ("scene size in memory (GB)", "seconds per worker"),
        &load,
        true,
    )?;
    files.push(f);
    let f = dir.join("paths_per_second.png");
    timeline(r, &f)?;
    files.push(f);
    let f = dir.join("prepare_memory.png");
    prepare_memory(r, &f)?;
    files.push(f);
    Ok(files)
}

/// Peak resident memory of `rayfarm prepare` against the scene's size, with the scene's
/// size itself and the machine's memory as guides: what decides the largest scene a
/// machine can prepare.
fn prepare_memory(r: &SuiteResult, path: &Path) -> Result<()> {
    // (scene GB, peak GB) of the scenes that have the figure, by size.
    let curve = |peak: fn(&super::SceneRecord) -> Option<u64>| {
        let mut pts: Vec<(f64, f64)> = r
            .scenes
            .iter()
            .filter_map(|s| peak(s).map(|p| (s.bytes as f64 / 1e9, p as f64 / 1e9)))
            .collect();
        pts.sort_by(|a, b| a.0.total_cmp(&b.0));
        pts
    };
    let pts = curve(|s| s.prepare_peak_rss_bytes);
    let cut = curve(|s| s.prepare_cut_peak_rss_bytes);
    let x1 = pts.last().map_or(1.0, |p| p.0);
    let mut curves: Vec<Line> = vec![(
        "peak resident memory of prepare".into(),
        pts,
        style(0, "processes"),
    )];
    if !cut.is_empty() {
        curves.push((
            "its peak while cutting and writing".into(),
            cut,
            style(1, "embedded"),
        ));
    }
    curves.push((
        "the scene's size".into(),
        vec![(0.0, 0.0), (x1, x1)],
        RGBColor(110, 110, 110).stroke_width(2),
    ));
    curves.push((
        "this machine's memory".into(),
        vec![
            (0.0, r.memory_bytes as f64 / 1e9),
            (x1, r.memory_bytes as f64 / 1e9),
        ],
        RGBColor(200, 0, 0).stroke_width(2),
    ));
    lines(
        path,
        "Peak memory of rayfarm prepare against scene size",
        ("scene size in memory (GB)", "peak resident memory (GB)"),
        &curves,
        true,
    )
}
