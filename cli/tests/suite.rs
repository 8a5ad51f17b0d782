//! `rayfarm bench --only suite` end to end on a tiny matrix: the result file holds every
//! run with its time breakdown and efficiency, and the plots are PNGs; `--plot` redraws
//! them from the file.

mod common;

use common::{json, ok, tmpdir};

#[test]
fn the_suite_writes_its_results_and_plots() {
    let d = tmpdir("suite");
    ok(
        &[
            "bench",
            "--only",
            "suite",
            "--sizes",
            "0.01,0.02",
            "--suite-workers",
            "2,3",
            "--modes",
            "embedded,processes",
            "--suite-resolution",
            "24x16",
            "--suite-spp",
            "1",
            "--results",
            "results",
            "--cache",
            "cache",
        ],
        &d,
    );
    let files: Vec<_> = std::fs::read_dir(d.join("results"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .collect();
    let file = files
        .iter()
        .find(|p| p.extension().is_some_and(|e| e == "json"))
        .expect("a result file");
    let r = json(file);
    let scenes = r["scenes"].as_array().unwrap();
    assert_eq!(scenes.len(), 2);
    for sc in scenes {
        // `rayfarm prepare` ran as its own process and reported its peak, which holds
        // at least the scene it wrote.
        let peak = sc["prepare_peak_rss_bytes"].as_u64().unwrap_or(0);
        assert!(peak >= sc["bytes"].as_u64().unwrap(), "{sc}");
    }
    let runs = r["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 2 * 2 * 2);
    for run in runs {
        assert!(run["rays"].as_u64().unwrap() > 0, "{run}");
        assert!(run["load_seconds"].as_f64().unwrap() > 0.0, "{run}");
        assert!(run["trace_seconds"].as_f64().unwrap() > 0.0, "{run}");
        assert!(run["efficiency"].as_f64().unwrap() > 0.0, "{run}");
        // A worker holding every treelet a path needs sends no ray (the root treelet
        // is on every worker): bytes per transfer are there exactly when transfers are.
        assert_eq!(
            run["bytes_per_ray_transfer"].as_f64().unwrap() > 0.0,
            run["transfers_per_path"].as_f64().unwrap() > 0.0,
            "{run}"
        );
        if run["mode"] == "processes" {
            assert!(!run["timeline"].as_array().unwrap().is_empty());
            assert!(run["worker_peak_rss_bytes"].as_u64().unwrap() > 0);
        }
    }
    let plots = file.with_extension("");
    let names = [
        "time_breakdown",
        "efficiency",
        "bytes_per_ray",
        "load_time",
        "paths_per_second",
        "prepare_memory",
    ];
    for n in names {
        let p = plots.join(format!("{n}.png"));
        let img = image::open(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        assert_eq!((img.width(), img.height()), (1000, 620));
        // Not blank: axes and lines draw dark pixels.
        let rgb = img.to_rgb8();
        assert!(
            rgb.pixels().filter(|p| p.0[0] < 100).count() > 1000,
            "{n} looks empty"
        );
    }
    // Redraw from the file alone.
    std::fs::remove_dir_all(&plots).unwrap();
    ok(
        &["bench", "--only", "suite", "--plot", file.to_str().unwrap()],
        &d,
    );
    assert!(plots.join("load_time.png").exists());
}

/// `--suite-prepare-only`: the prepare-memory curve alone, with a fixed treelet budget;
/// each measured scene is deleted, and the peaks are the `prepare` processes' own.
#[test]
fn the_prepare_only_suite_records_each_sizes_prepare_peak_and_deletes_the_scene() {
    let d = tmpdir("suite-prepare");
    ok(
        &[
            "bench",
            "--only",
            "suite",
            "--suite-prepare-only",
            "--sizes",
            "0.01,0.03",
            "--suite-treelet-bytes",
            "2MiB",
            "--results",
            "results",
            "--cache",
            "cache",
        ],
        &d,
    );
    let file = std::fs::read_dir(d.join("results"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|e| e == "json"))
        .expect("a result file");
    let r = json(&file);
    assert!(r["runs"].as_array().unwrap().is_empty(), "{r}");
    let scenes = r["scenes"].as_array().unwrap();
    assert_eq!(scenes.len(), 2);
    for sc in scenes {
        assert_eq!(sc["treelet_bytes"].as_u64(), Some(2 << 20), "{sc}");
        let peak = sc["prepare_peak_rss_bytes"].as_u64().unwrap_or(0);
        assert!(peak >= sc["bytes"].as_u64().unwrap(), "{sc}");
        // The cut and write stage's own peak (VmHWM reset after building) is within it.
        let cut = sc["prepare_cut_peak_rss_bytes"].as_u64().unwrap_or(0);
        assert!(cut > 0 && cut <= peak, "{sc}");
    }
    // The larger scene has more treelets of the same budget.
    assert!(scenes[1]["treelets"].as_u64() > scenes[0]["treelets"].as_u64());
    // Nothing of the scenes is left in the cache: sources and prepared output are gone.
    let left: Vec<_> = std::fs::read_dir(d.join("cache"))
        .unwrap()
        .flatten()
        .filter(|e| e.path().is_dir())
        .map(|e| e.path())
        .collect();
    assert!(left.is_empty(), "{left:?}");
    let plot = file.with_extension("").join("prepare_memory.png");
    let img = image::open(&plot).unwrap_or_else(|e| panic!("{}: {e}", plot.display()));
    assert_eq!((img.width(), img.height()), (1000, 620));
}
