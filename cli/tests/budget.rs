//! A render that is watched (`--preview`) or stopped on a budget (`--noise`,
//! `--time-limit`) in the single process and distributed (`--workers`, and `--processes`
//! through the orchestrator's chunks): the preview is a
//! real PNG while the render runs, previewing changes nothing, and a stopped render is
//! the render of the samples it reached (exactly, in one process), its error within the
//! target.

mod common;

use common::{json, ok, tmpdir};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

fn scene() -> String {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../examples/cornell-glass/scene.pbrt")
        .display()
        .to_string()
}

fn same_bytes(a: &Path, b: &Path) -> bool {
    std::fs::read(a).unwrap() == std::fs::read(b).unwrap()
}

/// Render the scene at 32x32 with a fixed `spp` into `out`.
fn render_fixed(d: &Path, spp: u64, out: &str) {
    let (s, spp) = (scene(), spp.to_string());
    ok(
        &[
            "render",
            &s,
            "--resolution",
            "32x32",
            "--spp",
            &spp,
            "-o",
            out,
            "--quiet",
        ],
        d,
    );
}

/// `rayfarm compare A REF --error`'s figure.
fn measured_error(d: &Path, a: &str, reference: &str) -> f64 {
    let out = ok(&["compare", a, reference, "--error"], d);
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    let figure = text
        .split(": ")
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .unwrap_or_else(|| panic!("no error figure in '{text}'"));
    figure.parse().unwrap()
}

/// Render the scene at 32x32 with `--noise 0.1` (and `extra` arguments) and check that
/// it stopped on the target, that `same` holds between it and the one-process render of
/// the samples it reached, and that its error against a render of 16 times those samples
/// is within the target and of its order.
fn noise_stopped(name: &str, extra: &[&str], same: fn(&Path, &str, &str)) {
    let d = tmpdir(name);
    let s = scene();
    let target = 0.1;
    let mut args = vec![
        "render",
        &s,
        "--resolution",
        "32x32",
        "--spp",
        "100000",
        "--noise",
        "0.1",
        "-o",
        "noise.exr",
        "--stats",
        "noise.json",
        "--quiet",
    ];
    args.extend(extra);
    ok(&args, &d);
    let st = json(&d.join("noise.json"));
    assert_eq!(st["stopped"], "noise", "{st}");
    let spp = st["spp_reached"].as_u64().unwrap();
    assert!(spp > 1 && spp < 100000, "{st}");
    let estimated = st["estimated_error"].as_f64().unwrap();
    assert!(estimated <= target, "{st}");
    assert_eq!(st["paths"].as_u64(), Some(32 * 32 * spp), "{st}");
    render_fixed(&d, spp, "fixed.exr");
    same(&d, "noise.exr", "fixed.exr");
    render_fixed(&d, 16 * spp, "long.exr");
    let measured = measured_error(&d, "noise.exr", "long.exr");
    eprintln!(
        "{extra:?} noise target {target}: estimated {estimated:.4}, measured {measured:.4} at {spp} spp"
    );
    assert!(
        measured <= target,
        "measured {measured} above the target {target}"
    );
    // Not trivially so: the error is of the target's order (the 16x render has a
    // quarter of it).
    assert!(measured > target / 3.0, "measured {measured}");
}

/// The two images are the same bytes.
fn identical(d: &Path, a: &str, b: &str) {
    assert!(same_bytes(&d.join(a), &d.join(b)), "{a} and {b} differ");
}

#[test]
fn a_noise_stopped_render_is_within_its_target_against_a_16x_longer_render() {
    // Exactly the render of the samples it reached.
    noise_stopped("noise", &[], identical);
}

#[test]
fn a_preview_is_a_png_of_the_film_while_it_renders_and_changes_nothing() {
    let d = tmpdir("preview");
    let s = scene();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_rayfarm"))
        .args([
            "render",
            &s,
            "--resolution",
            "48x40",
            "--spp",
            "1024",
            "--preview",
            "watch/preview.png",
            "--preview-interval",
            "0.05",
            "-o",
            "previewed.exr",
            "--quiet",
        ])
        .current_dir(&*d)
        .spawn()
        .unwrap();
    let preview = d.join("watch/preview.png");
    // Read a preview while the render is still running.
    let start = Instant::now();
    let mid = loop {
        if let Some(status) = child.try_wait().unwrap() {
            panic!("the render ended ({status}) before a preview was read");
        }
        if let Ok(bytes) = std::fs::read(&preview) {
            // Still running once read: a mid-render preview.
            if child.try_wait().unwrap().is_none() {
                break bytes;
            }
        }
        assert!(
            start.elapsed() < Duration::from_secs(300),
            "no preview appeared"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    let img = image::load_from_memory_with_format(&mid, image::ImageFormat::Png)
        .expect("a mid-render preview is a whole PNG");
    assert_eq!((img.width(), img.height()), (48, 40));
    assert!(child.wait().unwrap().success());
    // The final preview is the final image's PNG.
    assert!(same_bytes(&preview, &d.join("previewed.png")));
    ok(
        &[
            "render",
            &s,
            "--resolution",
            "48x40",
            "--spp",
            "1024",
            "-o",
            "plain.exr",
            "--quiet",
        ],
        &d,
    );
    assert!(same_bytes(&d.join("previewed.exr"), &d.join("plain.exr")));
}

/// A 32x32 render of a million samples a pixel in mode `extra` under a time limit of
/// `limit`: stopped on time short of its samples, every pixel the samples reached, its
/// image `same` as the one-process render of them. Returns its directory.
fn time_limited(
    name: &str,
    limit: &str,
    extra: &[&str],
    same: fn(&Path, &str, &str),
) -> common::TmpDir {
    let d = tmpdir(name);
    let s = scene();
    let mut args = vec![
        "render",
        &s,
        "--resolution",
        "32x32",
        "--spp",
        "1000000",
        "--time-limit",
        limit,
        "--preview-interval",
        "0.2",
        "-o",
        "limited.exr",
        "--stats",
        "limited.json",
        "--quiet",
    ];
    args.extend(extra);
    ok(&args, &d);
    let st = json(&d.join("limited.json"));
    assert_eq!(st["stopped"], "time-limit", "{st}");
    let spp = st["spp_reached"].as_u64().unwrap();
    assert!((1..1000000).contains(&spp), "{st}");
    // The single process counts samples, the distributed modes paths (one a sample).
    let counted = st.get("samples").unwrap_or(&st["paths"]).as_u64();
    assert_eq!(counted, Some(32 * 32 * spp), "{st}");
    render_fixed(&d, spp, "fixed.exr");
    same(&d, "limited.exr", "fixed.exr");
    d
}

#[test]
fn a_time_limited_render_is_the_render_of_the_samples_it_reached() {
    time_limited("time-limit", "2s", &[], identical);
}

/// `rayfarm compare A B` (values within 1e-5 relative): distributed renders sum their
/// film in the order bags arrive.
fn matches(d: &Path, a: &str, b: &str) {
    ok(&["compare", a, b], d);
}

#[test]
fn a_distributed_noise_stopped_render_is_within_its_target_against_a_16x_longer_render() {
    // The render of the samples it reached, as one process renders them.
    noise_stopped("noise-workers", &["--workers", "2"], matches);
}

#[test]
fn a_multi_process_noise_stopped_render_is_within_its_target_against_a_16x_longer_render() {
    // The orchestrator's chunks, their films committed by worker processes through
    // Redis: the render of the samples it reached, as one process renders them.
    noise_stopped("noise-processes", &["--processes", "2"], matches);
}

#[test]
fn a_distributed_render_previews_its_accum_film_and_stops_on_time() {
    let d = tmpdir("preview-workers");
    let s = scene();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_rayfarm"))
        .args([
            "render",
            &s,
            "--workers",
            "2",
            "--resolution",
            "48x40",
            "--spp",
            "512",
            "--preview",
            "watch/preview.png",
            "--preview-interval",
            "0.05",
            "-o",
            "previewed.exr",
            "--quiet",
        ])
        .current_dir(&*d)
        .spawn()
        .unwrap();
    let preview = d.join("watch/preview.png");
    let start = Instant::now();
    let mid = loop {
        if let Some(status) = child.try_wait().unwrap() {
            panic!("the render ended ({status}) before a preview was read");
        }
        if let Ok(bytes) = std::fs::read(&preview)
            && child.try_wait().unwrap().is_none()
        {
            break bytes;
        }
        assert!(
            start.elapsed() < Duration::from_secs(300),
            "no preview appeared"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    let img = image::load_from_memory_with_format(&mid, image::ImageFormat::Png)
        .expect("a mid-render preview is a whole PNG");
    assert_eq!((img.width(), img.height()), (48, 40));
    assert!(child.wait().unwrap().success());
    assert!(same_bytes(&preview, &d.join("previewed.png")));
    // Previewing changes nothing: the render without it.
    ok(
        &[
            "render",
            &s,
            "--workers",
            "2",
            "--resolution",
            "48x40",
            "--spp",
            "512",
            "-o",
            "plain.exr",
            "--quiet",
        ],
        &d,
    );
    matches(&d, "previewed.exr", "plain.exr");
    // A time limit stops it at the samples it reached, every pixel alike.
    time_limited("time-limit-workers", "2s", &["--workers", "2"], matches);
}

#[test]
fn a_multi_process_render_stops_on_time_and_previews_between_its_chunks() {
    let extra = ["--processes", "2", "--preview", "preview.png"];
    let d = time_limited("processes-budget", "4s", &extra, matches);
    // The last preview is the final image.
    assert!(same_bytes(&d.join("preview.png"), &d.join("limited.png")));
}

#[test]
fn budgets_are_checked_before_rendering() {
    let d = tmpdir("budget-errors");
    let s = scene();
    for (args, says) in [
        (vec!["--noise", "0"], "--noise 0"),
        (vec!["--noise=-1"], "--noise -1"),
        (vec!["--time-limit", "soon"], "--time-limit"),
        (vec!["--preview-interval", "0"], "--preview-interval 0"),
    ] {
        let mut all = vec!["render", s.as_str(), "--quiet"];
        all.extend(&args);
        let out = common::rayfarm(&all, &d);
        assert!(!out.status.success(), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(says), "{args:?}: {err}");
    }
}

/// tev's messages as a viewer reads them: (type, body after the type byte).
fn read_messages(mut s: std::net::TcpStream) -> Vec<(u8, Vec<u8>)> {
    use std::io::Read;
    let mut all = Vec::new();
    s.read_to_end(&mut all).unwrap();
    let mut out = Vec::new();
    let mut at = 0;
    while at < all.len() {
        let len = i32::from_le_bytes(all[at..at + 4].try_into().unwrap()) as usize;
        assert!(len >= 5 && at + len <= all.len(), "a message cut short");
        out.push((all[at + 4], all[at + 5..at + len].to_vec()));
        at += len;
    }
    out
}

/// A NUL-terminated string at `*at` of `b`.
fn cstr(b: &[u8], at: &mut usize) -> String {
    let end = *at + b[*at..].iter().position(|&c| c == 0).unwrap();
    let s = String::from_utf8(b[*at..end].to_vec()).unwrap();
    *at = end + 1;
    s
}

fn int(b: &[u8], at: &mut usize) -> usize {
    let v = i32::from_le_bytes(b[*at..*at + 4].try_into().unwrap());
    *at += 4;
    v as usize
}

#[test]
fn a_tev_display_server_is_sent_the_image_as_it_renders_and_the_final_image_last() {
    let d = tmpdir("display");
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap().to_string();
    let viewer = std::thread::spawn(move || read_messages(listener.accept().unwrap().0));
    let s = scene();
    // 150 pixels across: two tiles of 128, the second 22 wide.
    let (w, h) = (150usize, 40usize);
    ok(
        &[
            "render",
            &s,
            "--resolution",
            "150x40",
            "--spp",
            "512",
            "--display-server",
            &addr,
            "--preview-interval",
            "0.05",
            "-o",
            "shown.exr",
            "--quiet",
        ],
        &d,
    );
    let msgs = viewer.join().unwrap();
    let (kind, create) = &msgs[0];
    assert_eq!(*kind, 4, "the image is created first");
    let mut at = 1;
    let title = cstr(create, &mut at);
    assert!(title.starts_with("scene.pbrt ("), "{title}");
    assert_eq!((int(create, &mut at), int(create, &mut at)), (w, h));
    assert_eq!(int(create, &mut at), 3);
    let names: Vec<String> = (0..3).map(|_| cstr(create, &mut at)).collect();
    assert_eq!(names, ["R", "G", "B"]);
    // Replay the updates into an image, as tev does.
    let mut shown = vec![f32::NAN; w * h * 3];
    let mut updates = 0;
    for (kind, b) in &msgs[1..] {
        assert_eq!(*kind, 3, "then only tile updates");
        let mut at = 1;
        assert_eq!(cstr(b, &mut at), title);
        let channel = cstr(b, &mut at);
        let c = ["R", "G", "B"].iter().position(|n| *n == channel).unwrap();
        let [x, y, tw, th] = [0; 4].map(|_| int(b, &mut at));
        assert!(x % 128 == 0 && y % 128 == 0 && x + tw <= w && y + th <= h);
        assert_eq!(b.len(), at + tw * th * 4);
        for (i, v) in b[at..].chunks(4).enumerate() {
            let (px, py) = (x + i % tw, y + i / tw);
            shown[(py * w + px) * 3 + c] = f32::from_le_bytes(v.try_into().unwrap());
        }
        updates += 1;
    }
    // Two tiles of three channels each time the image changes: more than once.
    assert!(
        updates > 6,
        "{updates} updates: the image was not sent as it rendered"
    );
    let exr = common::pixels(&d.join("shown.exr"));
    assert_eq!(exr.len(), shown.len());
    assert!(
        exr.iter()
            .zip(&shown)
            .all(|(a, b)| a.to_bits() == b.to_bits()),
        "the viewer's last image is not the final render"
    );
}

#[test]
fn a_display_server_that_is_not_there_costs_a_warning_not_the_render() {
    let d = tmpdir("display-absent");
    // A port nothing listens on (bound, then released).
    let addr = {
        let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        l.local_addr().unwrap().to_string()
    };
    let s = scene();
    let o = ok(
        &[
            "render",
            &s,
            "--resolution",
            "16x16",
            "--spp",
            "4",
            "--display-server",
            &addr,
            "-o",
            "x.exr",
            "--quiet",
        ],
        &d,
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("display server") && err.contains(&addr),
        "{err}"
    );
    assert!(d.join("x.exr").exists());
    let bad = common::rayfarm(&["render", &s, "--display-server", "nohost"], &d);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("HOST:PORT"));
}
