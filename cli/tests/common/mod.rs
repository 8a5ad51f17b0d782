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

/// A fresh, empty temporary folder for one test.
pub fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("rayfarm-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The bundled scene with many triangles (cuts into several treelets).
pub fn gallery() -> String {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../examples/subdiv-gallery/scene.pbrt")
        .display()
        .to_string()
}
