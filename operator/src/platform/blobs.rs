//! Reading a job's manifest and writing its outputs through a blob store, the same on
//! every platform (they differ only in where the S3 settings come from). Store calls
//! block, so they run on tokio's blocking pool.

use super::{OutputFiles, PlatformError};
use rayfarm_render::prepared::MANIFEST;
use rayfarm_store::{BlobStore, StoreError};
use std::sync::Arc;

/// Opens the store at a URL (a platform's choice of S3 settings applied).
pub type Opener = dyn Fn(&str) -> Result<Box<dyn BlobStore>, StoreError> + Send + Sync;

/// The store URL of a scene given as its store or its `manifest.json`, and the manifest's
/// bytes.
pub async fn read_manifest(
    scene: &str,
    open: Box<Opener>,
) -> Result<(String, Vec<u8>), PlatformError> {
    let base = scene
        .strip_suffix(MANIFEST)
        .map(|b| b.trim_end_matches('/'))
        .unwrap_or(scene)
        .to_string();
    let b2 = base.clone();
    let bytes = tokio::task::spawn_blocking(move || {
        open(&b2)?.get(MANIFEST).map(|b| b.as_slice().to_vec())
    })
    .await
    .map_err(|e| PlatformError::Blocking(e.to_string()))??;
    Ok((base, bytes))
}

/// Store `files` under the output URL; returns the URL of the first (the EXR).
pub async fn write_output(
    output: &str,
    files: Arc<OutputFiles>,
    open: Box<Opener>,
) -> Result<String, PlatformError> {
    let base = output.trim_end_matches('/').to_string();
    let first = files.first().map(|f| f.0.clone()).unwrap_or_default();
    let b2 = base.clone();
    tokio::task::spawn_blocking(move || {
        let store = open(&b2)?;
        for (name, data) in files.iter() {
            store.put(name, data)?;
        }
        Ok::<_, StoreError>(())
    })
    .await
    .map_err(|e| PlatformError::Blocking(e.to_string()))??;
    Ok(format!("{base}/{first}"))
}

/// Every object under the directory of the scene file at `scene` (`…/dir/scene.pbrt`).
pub async fn scene_inputs(
    scene: &str,
    open: Box<Opener>,
) -> Result<Vec<rayfarm_store::Listed>, PlatformError> {
    let dir = scene
        .rsplit_once('/')
        .map(|(d, _)| d.to_string())
        .unwrap_or_default();
    tokio::task::spawn_blocking(move || open(&dir)?.list())
        .await
        .map_err(|e| PlatformError::Blocking(e.to_string()))?
        .map_err(Into::into)
}
