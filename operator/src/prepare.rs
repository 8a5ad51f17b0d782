//! Preparing a RenderJob's `.pbrt` scene on the cluster: the scene's directory in S3 is
//! listed, its inputs (every object's name, size and ETag, the treelet budget and the
//! prepared format's version) hashed, and the prepared scene looked for at
//! `s3://<bucket>/rayfarm-prepared/<hash>`; when it is not there a Kubernetes Job runs
//! `rayfarm prepare` into it. A scene whose inputs did not change is never prepared
//! twice, by this RenderJob or any other.

use crate::crd::RenderJobSpec;
use crate::platform::{JobRef, Orchestrators, Platform, PlatformError, PrepareSetup, PrepareState};
use crate::reconcile::{Ctx, Next, ReconcileError, parse_quantity, scene_failed, set_phase};
use rayfarm_store::Listed;

/// The directory of a bucket where prepared scenes are kept, by the hash of their inputs.
pub const PREPARED_DIR: &str = "rayfarm-prepared";

/// The treelet budget when `spec.prepare.treeletBytes` is not given (as `rayfarm prepare`).
pub const DEFAULT_TREELET_BYTES: u64 = 1 << 30;

/// Whether `spec.scene` names a pbrt-v4 scene file (to prepare) rather than a prepared
/// scene.
pub fn is_scene_file(scene: &str) -> bool {
    scene.ends_with(".pbrt") || scene.ends_with(".pbrt.gz")
}

/// The treelet budget of the prepare (`spec.prepare.treeletBytes`), or why it is wrong.
pub fn treelet_bytes(spec: &RenderJobSpec) -> Result<u64, String> {
    let Some(q) = spec.prepare.as_ref().and_then(|p| p.treelet_bytes.as_ref()) else {
        return Ok(DEFAULT_TREELET_BYTES);
    };
    match parse_quantity(q.as_str()) {
        Some(b) if b >= rayfarm_render::prepared::write::MIN_TREELET_BYTES => Ok(b),
        Some(b) => Err(format!(
            "spec.prepare.treeletBytes: {b} bytes is less than the smallest treelet ({} bytes)",
            rayfarm_render::prepared::write::MIN_TREELET_BYTES
        )),
        None => Err(format!(
            "spec.prepare.treeletBytes: '{}' is not a quantity (e.g. 256Mi)",
            q.as_str()
        )),
    }
}

/// The hash naming the prepared form of scene file `file` among `inputs` (the objects of
/// its directory; earlier prepared scenes under [`PREPARED_DIR`] excluded) at `budget`.
pub fn inputs_key(file: &str, budget: u64, inputs: &[Listed]) -> String {
    let mut text = format!(
        "rayfarm prepare\nformat {}\nscene {file}\ntreelet bytes {budget}\n",
        rayfarm_render::prepared::spec::MANIFEST_VERSION
    );
    for l in inputs.iter().filter(|l| !is_prepared_output(&l.name)) {
        text.push_str(&format!("{}\t{}\t{}\n", l.name, l.size, l.tag));
    }
    format!("{:032x}", xxhash_rust::xxh3::xxh3_128(text.as_bytes()))
}

/// Whether an object of a scene's directory is a prepared scene (not an input).
pub fn is_prepared_output(name: &str) -> bool {
    name.starts_with(PREPARED_DIR) && name[PREPARED_DIR.len()..].starts_with('/')
}

/// Where the prepared form of the scene file at `scene` with inputs hash `key` is kept.
pub fn prepared_url(scene: &str, key: &str) -> Option<String> {
    let rest = scene.strip_prefix("s3://")?;
    let bucket = rest.split('/').next().filter(|b| !b.is_empty())?;
    Some(format!("s3://{bucket}/{PREPARED_DIR}/{key}"))
}

/// The prepared scene to render for a `.pbrt` `spec.scene`: `Ok(url)` once it is in the
/// store (prepared earlier from the same inputs, or by this job's Job just now);
/// `Err(next)` while the Job runs (the phase is Preparing) or when preparing failed (the
/// phase is Failed, naming why).
pub async fn prepared_scene<P: Platform, O: Orchestrators>(
    job: &JobRef,
    ctx: &Ctx<P, O>,
    spec: &RenderJobSpec,
    st: &mut crate::crd::RenderJobStatus,
) -> Result<Result<String, Next>, ReconcileError> {
    let p = &ctx.platform;
    let secret = spec.storage_secret_ref.as_ref().map(|s| s.name.as_str());
    macro_rules! fail {
        ($msg:expr) => {
            return scene_failed(ctx, job, st, &$msg).await.map(Err)
        };
    }
    let budget = match treelet_bytes(spec) {
        Ok(b) => b,
        Err(e) => fail!(e),
    };
    let file = spec
        .scene
        .rsplit('/')
        .next()
        .unwrap_or_default()
        .to_string();
    let inputs = match p.scene_inputs(job, &spec.scene, secret).await {
        Ok(i) => i,
        Err(e) => fail!(format!("listing the directory of {}: {e}", spec.scene)),
    };
    if !inputs.iter().any(|l| l.name == file) {
        fail!(format!("{}: no such scene file", spec.scene));
    }
    let key = inputs_key(&file, budget, &inputs);
    let Some(url) = prepared_url(&spec.scene, &key) else {
        fail!(format!("{}: not an s3://bucket/… URL", spec.scene));
    };
    let was_preparing = st.phase.as_deref() == Some("Preparing");
    if p.read_manifest(job, &url, secret).await.is_ok() {
        if st.prepared_scene.as_deref() != Some(url.as_str()) {
            st.prepared_scene = Some(url.clone());
            let (reason, msg) = if was_preparing {
                ("Prepared", format!("prepared {} into {url}", spec.scene))
            } else {
                (
                    "PreparedSceneReused",
                    format!(
                        "{} and the files beside it are unchanged since they were prepared into {url}: reusing it",
                        spec.scene
                    ),
                )
            };
            p.event(job, false, reason, &msg).await;
        }
        return Ok(Ok(url));
    }
    let resources = spec.prepare.as_ref().and_then(|p| p.resources.as_ref());
    let setup = PrepareSetup {
        name: format!("{}-prepare-{}", job.name, &key[..10]),
        scene: spec.scene.clone(),
        out: url.clone(),
        treelet_bytes: budget,
        image: spec
            .images
            .as_ref()
            .and_then(|i| i.cli.clone())
            .unwrap_or_else(|| ctx.config.cli_image.clone()),
        cpu: resources.and_then(|r| r.cpu.as_ref().map(|q| q.as_str().to_string())),
        memory: resources.and_then(|r| r.memory.as_ref().map(|q| q.as_str().to_string())),
        storage_secret: secret.map(str::to_string),
    };
    match p.prepare_scene(job, &setup).await {
        Ok(PrepareState::Running(msg)) => {
            st.start_time.get_or_insert_with(crate::reconcile::now);
            set_phase(ctx, job, st, "Preparing", &msg).await?;
            Ok(Err(Next::Requeue(ctx.config.pending_poll)))
        }
        Ok(PrepareState::Succeeded) => fail!(format!(
            "the prepare Job {} succeeded, but {url}/manifest.json cannot be read",
            setup.name
        )),
        Ok(PrepareState::Failed(msg)) => fail!(format!("{}: {msg}", spec.scene)),
        Err(PlatformError::Unsupported(msg)) => fail!(msg),
        Err(e) => Err(e.into()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn listed(name: &str, size: u64, tag: &str) -> Listed {
        Listed {
            name: name.into(),
            size,
            tag: tag.into(),
        }
    }

    #[test]
    fn the_key_follows_the_inputs_and_the_budget_but_not_earlier_outputs() {
        let inputs = vec![
            listed("geometry/a.ply", 100, "e1"),
            listed("scene.pbrt", 10, "e2"),
        ];
        let k = inputs_key("scene.pbrt", 1 << 20, &inputs);
        assert_eq!(k.len(), 32);
        assert_eq!(k, inputs_key("scene.pbrt", 1 << 20, &inputs));
        let mut changed = inputs.clone();
        changed[0].tag = "e3".into();
        assert_ne!(k, inputs_key("scene.pbrt", 1 << 20, &changed));
        assert_ne!(k, inputs_key("scene.pbrt", 2 << 20, &inputs));
        assert_ne!(k, inputs_key("other.pbrt", 1 << 20, &inputs));
        let mut with_output = inputs.clone();
        with_output.push(listed("rayfarm-prepared/abc/manifest.json", 5, "e4"));
        assert_eq!(k, inputs_key("scene.pbrt", 1 << 20, &with_output));
        assert!(!is_prepared_output("rayfarm-prepared.pbrt"));
    }

    #[test]
    fn prepared_scenes_go_to_the_scenes_bucket() {
        assert_eq!(
            prepared_url("s3://scenes/a/b/scene.pbrt", "k").as_deref(),
            Some("s3://scenes/rayfarm-prepared/k")
        );
        assert_eq!(prepared_url("scene.pbrt", "k"), None);
        assert!(is_scene_file("s3://b/x.pbrt") && is_scene_file("s3://b/x.pbrt.gz"));
        assert!(!is_scene_file("s3://b/prepared") && !is_scene_file("s3://b/p/manifest.json"));
    }
}
