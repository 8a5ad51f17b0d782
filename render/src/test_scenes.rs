//! Locating the shared pbrt-v4 test scenes (never committed to the project). Tests that
//! need them skip, with a message, where they are absent.

use std::path::PathBuf;

/// The shared scenes folder: `$RAYFARM_SCENES`, else `../shared/scenes` beside the
/// repository.
pub fn scenes_root() -> Option<PathBuf> {
    let p = match std::env::var_os("RAYFARM_SCENES") {
        Some(p) => PathBuf::from(p),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/scenes"),
    };
    if p.is_dir() {
        Some(p)
    } else {
        eprintln!(
            "skipping: shared test scenes not found at {} (set RAYFARM_SCENES)",
            p.display()
        );
        None
    }
}

/// A file under the shared scenes folder, or `None` (with a skip message) if absent.
pub fn scene_file(rel: &str) -> Option<PathBuf> {
    let p = scenes_root()?.join(rel);
    if p.exists() {
        Some(p)
    } else {
        eprintln!("skipping: {} not found", p.display());
        None
    }
}
