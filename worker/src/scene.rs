//! What a worker loads for a job phase: the prepared scene's manifest (checked against
//! the hash the job names), the job's overrides, and the treelets of its services.

use anyhow::{Context, Result, anyhow, bail};
use rayfarm_proto::v1::Job;
use rayfarm_render::builder::Overrides;
use rayfarm_render::distributed::bag::Codec;
use rayfarm_render::distributed::job::apply_overrides;
use rayfarm_render::distributed::memory::load_within;
use rayfarm_render::distributed::service::Service;
use rayfarm_render::distributed::treelet::SceneIndex;
use rayfarm_render::distributed::worker::{Kept, Worker};
use rayfarm_render::prepared::BlobIoError;
use rayfarm_render::prepared::blob::BlobBytes;
use rayfarm_render::prepared::{MANIFEST, Manifest, manifest_hash, parse_manifest};
use rayfarm_store::{BlobStore, open_store};
use std::sync::Arc;

/// A prepared scene opened for a job: its store and its manifest with the job's
/// resolution, samples and depth applied.
pub struct JobScene {
    /// Where the blobs are.
    pub store: Box<dyn BlobStore>,
    /// The manifest as the job renders it.
    pub manifest: Manifest,
    /// The scene's BVH top and treelet ownership.
    pub index: Arc<SceneIndex>,
}

impl JobScene {
    /// Fetch blob `name` of the scene from its store (loading a worker, paging a treelet).
    pub fn fetch(&self, name: &str) -> Result<BlobBytes, BlobIoError> {
        self.store
            .get(name)
            .map(|b| BlobBytes::Owned(Box::new(b)))
            .map_err(BlobIoError::from)
    }
}

/// Open the scene of `job` from `store_url`, refusing a manifest whose hash is not the
/// job's (a worker pointed at the wrong scene must not render it).
pub fn open_scene(store_url: &str, job: &Job) -> Result<JobScene> {
    let store = open_store(store_url).with_context(|| format!("opening store {store_url}"))?;
    let bytes = store
        .get(MANIFEST)
        .with_context(|| format!("reading {MANIFEST} from {}", store.location()))?;
    let have = manifest_hash(&bytes);
    if have != job.manifest_hash {
        bail!(
            "{}/{MANIFEST} has hash {have} but the job expects {}: this store holds another \
             scene (check the blob store URL)",
            store.location(),
            job.manifest_hash
        );
    }
    let mut manifest = parse_manifest(&bytes, &format!("{}/{MANIFEST}", store.location()))?;
    apply_overrides(
        &mut manifest,
        &Overrides {
            spp: Some(job.spp),
            resolution: Some(glam::UVec2::new(job.width, job.height)),
            max_depth: Some(job.max_depth),
            seed: None,
        },
    );
    let index = Arc::new(SceneIndex::new(&manifest)?);
    Ok(JobScene {
        store,
        manifest,
        index,
    })
}

/// Parse a job's service names.
pub fn parse_services(names: &[String]) -> Result<Vec<Service>> {
    names
        .iter()
        .map(|n| {
            Service::parse(n)
                .ok_or_else(|| anyhow!("unknown service '{n}' (expected trace[N], shade or accum)"))
        })
        .collect()
}

/// Load a worker hosting `services` of the job's scene, taking the treelets an earlier
/// phase left in `kept`.
pub fn load_worker(
    id: u32,
    scene: &JobScene,
    services: &[Service],
    job: &Job,
    kept: &Kept,
) -> Result<Worker> {
    let codec = Codec::parse(&job.codec).ok_or_else(|| anyhow!("job codec '{}'", job.codec))?;
    let fetch = |name: &str| scene.fetch(name);
    let m = &scene.manifest;
    let budget = (job.worker_memory > 0).then_some(job.worker_memory);
    let load = |residency| {
        let bag_bytes = job.bag_bytes.max(1024) as usize;
        Worker::load(
            id,
            services,
            m,
            scene.index.clone(),
            (&fetch, kept),
            residency,
            bag_bytes,
            codec,
        )
    };
    let mut w = load_within(m, id, services, budget, load)
        .with_context(|| format!("loading {}", list(services)))?;
    w.set_durable_accum(true);
    Ok(w)
}

/// Services as a comma-separated list.
pub fn list(s: &[Service]) -> String {
    s.iter()
        .map(|s| s.to_string())
        .collect::<Vec<_>>()
        .join(", ")
}
