//! Helpers shared by the `rayfarm` binary's integration tests.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Run `rayfarm` with `args` in `cwd`.
pub fn rayfarm(args: &[&str], cwd: &Path) -> Output {
    rayfarm_env(args, cwd, &[])
}

/// Run `rayfarm` with extra environment variables.
pub fn rayfarm_env(args: &[&str], cwd: &Path, env: &[(String, String)]) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_rayfarm"));
    c.args(args).current_dir(cwd);
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().expect("run rayfarm")
}

/// A fresh, empty temporary folder for one test, removed when the test is done with it
/// (a failing test's folder is kept for a look, its path is in the panic message).
pub struct TmpDir(PathBuf);

impl std::ops::Deref for TmpDir {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<Path> for TmpDir {
    fn as_ref(&self) -> &Path {
        &self.0
    }
}

impl Drop for TmpDir {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

/// Create the [`TmpDir`] of one test.
pub fn tmpdir(name: &str) -> TmpDir {
    let d = std::env::temp_dir().join(format!("rayfarm-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    TmpDir(d)
}

/// The bundled scene with many triangles (cuts into several treelets).
pub fn gallery() -> String {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../examples/subdiv-gallery/scene.pbrt")
        .display()
        .to_string()
}

/// The linear pixels of an image file.
pub fn pixels(p: &Path) -> Vec<f32> {
    use rayfarm_render::imageio::{ColorEncoding, read_image};
    read_image(p, ColorEncoding::Linear)
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
        .pixels
}

/// Two renders are the same image: every value equal up to float summation order
/// (relative 1e-5, absolute floor 1e-6).
pub fn assert_same_image(a: &Path, b: &Path) {
    let (a, b) = (pixels(a), pixels(b));
    assert_eq!(a.len(), b.len());
    for (i, (x, y)) in a.iter().zip(&b).enumerate() {
        let tol = 1e-5 * x.abs().max(y.abs()) + 1e-6;
        assert!((x - y).abs() <= tol, "value {i}: {x} vs {y}");
    }
}

/// Run `rayfarm` and insist it succeeds.
pub fn ok(args: &[&str], cwd: &Path) -> Output {
    let out = rayfarm(args, cwd);
    assert!(
        out.status.success(),
        "rayfarm {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// A JSON file.
pub fn json(p: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display())))
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}
