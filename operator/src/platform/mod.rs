//! What the reconciler needs from the place a job runs. Kubernetes implements it with
//! the API server ([`kubernetes`]); the local mode with processes on this machine
//! ([`local`]). The reconciler's lifecycle code is the same for both.

pub mod blobs;
pub mod kubernetes;
pub mod local;

use crate::crd::{RenderJob, RenderJobStatus};
use rayfarm_orchestrator::plan::{JobPlan, JobResult, Progress};
use rayfarm_render::distributed::allocate::Allocation;
use std::sync::Arc;

/// A finished job's encoded output files (name, bytes): the EXR and the PNG.
pub type OutputFiles = Vec<(String, Vec<u8>)>;

/// Why a platform call failed.
#[derive(Debug, thiserror::Error)]
pub enum PlatformError {
    /// The Kubernetes API refused or failed.
    #[error("kubernetes API: {0}")]
    Kube(String),
    /// A store could not be read or written.
    #[error("store: {0}")]
    Store(#[from] rayfarm_store::StoreError),
    /// The job's image could not be encoded for output.
    #[error("output: {0}")]
    Output(#[from] crate::reconcile::OutputError),
    /// A blocking task (store I/O) panicked or was cancelled.
    #[error("blocking task: {0}")]
    Blocking(String),
    /// A local process could not be started.
    #[error("local: {0}")]
    Local(String),
    /// The orchestrator could not start.
    #[error("orchestrator: {0}")]
    Orchestrator(#[from] rayfarm_orchestrator::OrchestratorError),
    /// The platform cannot do what the job asks.
    #[error("{0}")]
    Unsupported(String),
}

/// The identity of a job on its platform.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct JobRef {
    /// Namespace.
    pub namespace: String,
    /// Name.
    pub name: String,
    /// UID (owner references).
    pub uid: String,
    /// The spec generation.
    pub generation: i64,
}

impl JobRef {
    /// The identity of `rj`.
    pub fn of(rj: &RenderJob) -> JobRef {
        JobRef {
            namespace: rj
                .metadata
                .namespace
                .clone()
                .unwrap_or_else(|| "default".into()),
            name: rj.metadata.name.clone().unwrap_or_default(),
            uid: rj.metadata.uid.clone().unwrap_or_default(),
            generation: rj.metadata.generation.unwrap_or(0),
        }
    }
}

/// The job's workers: identical pods (one Deployment on Kubernetes) that the
/// orchestrator gives their services, and new ones at the profiling→render switch. The
/// RenderJob's `workers` is the whole budget, heavy services are replicated and light
/// ones share pods as the allocation decides, and no pod restarts to change services
/// (it keeps the treelets it holds and still needs).
#[derive(Clone, Debug, PartialEq)]
pub struct Pool {
    /// Workers.
    pub replicas: u32,
}

/// Where workers find the orchestrator and what they run.
#[derive(Clone, Debug, PartialEq)]
pub struct WorkerSetup {
    /// The orchestrator's gRPC URL as workers dial it.
    pub orchestrator_url: String,
    /// The token Secret's name (Kubernetes) or the token (local).
    pub token: String,
    /// Worker container image.
    pub image: String,
    /// CPU and memory per worker.
    pub cpu: Option<String>,
    /// Memory per worker.
    pub memory: Option<String>,
    /// Storage credentials Secret.
    pub storage_secret: Option<String>,
}

/// A prepare Job: `rayfarm prepare SCENE --out OUT --treelet-bytes N` in the CLI image.
#[derive(Clone, Debug, PartialEq)]
pub struct PrepareSetup {
    /// The Job's name (it names the inputs' hash: a changed scene is a new Job).
    pub name: String,
    /// The `.pbrt` scene file's URL.
    pub scene: String,
    /// Where the prepared scene goes.
    pub out: String,
    /// The treelet budget in bytes.
    pub treelet_bytes: u64,
    /// The image with the `rayfarm` command.
    pub image: String,
    /// CPU of the Job's pod.
    pub cpu: Option<String>,
    /// Memory of the Job's pod.
    pub memory: Option<String>,
    /// Storage credentials Secret.
    pub storage_secret: Option<String>,
}

/// Where a prepare Job stands.
#[derive(Clone, Debug, PartialEq)]
pub enum PrepareState {
    /// Created or running; what it is doing, for the status.
    Running(String),
    /// Done: the prepared scene is where [`PrepareSetup::out`] says.
    Succeeded,
    /// Failed for good; why (its pod's last words).
    Failed(String),
}

/// The place a job runs.
#[tonic::async_trait]
pub trait Platform: Send + Sync + 'static {
    /// The job's token (created once, kept in a Secret on Kubernetes).
    async fn ensure_token(&self, job: &JobRef) -> Result<String, PlatformError>;
    /// Create `n` ray-queue shards with `password`; their URLs once all are ready.
    async fn ensure_shards(
        &self,
        job: &JobRef,
        n: u32,
        password: &str,
        image: &str,
    ) -> Result<Option<Vec<String>>, PlatformError>;
    /// Make the orchestrator listening on `port` reachable; returns the URL workers dial.
    async fn expose_orchestrator(&self, job: &JobRef, port: u16) -> Result<String, PlatformError>;
    /// Run the pool at its size (create, scale up or down; 0 stops it).
    async fn scale_workers(
        &self,
        job: &JobRef,
        setup: &WorkerSetup,
        pool: &Pool,
    ) -> Result<(), PlatformError>;
    /// Worker failures seen since the last call (for events; the job goes on).
    async fn worker_failures(&self, job: &JobRef) -> Result<Vec<WorkerFailure>, PlatformError>;
    /// The store URL and manifest bytes of the prepared scene at `scene`.
    async fn read_manifest(
        &self,
        job: &JobRef,
        scene: &str,
        secret: Option<&str>,
    ) -> Result<(String, Vec<u8>), PlatformError>;
    /// Every object beside the scene file `scene` (`s3://bucket/dir/scene.pbrt`: all of
    /// `s3://bucket/dir/`), whose names, sizes and ETags name its prepared form.
    async fn scene_inputs(
        &self,
        job: &JobRef,
        scene: &str,
        secret: Option<&str>,
    ) -> Result<Vec<rayfarm_store::Listed>, PlatformError>;
    /// Run the prepare Job `setup` (create it the first time) and say where it stands.
    async fn prepare_scene(
        &self,
        job: &JobRef,
        setup: &PrepareSetup,
    ) -> Result<PrepareState, PlatformError> {
        let _ = (job, setup);
        Err(PlatformError::Unsupported(
            "this platform cannot prepare a .pbrt scene: run `rayfarm prepare` and give spec.scene the prepared scene".into(),
        ))
    }
    /// Write the output files under `output`; returns the EXR's URL. The files are
    /// shared, not copied: an 8K EXR is ~0.4 GB, kept until it is written.
    async fn write_output(
        &self,
        job: &JobRef,
        output: &str,
        secret: Option<&str>,
        files: Arc<OutputFiles>,
    ) -> Result<String, PlatformError>;
    /// Whether the pool has workers but no Deployment (deleted by hand), from what the
    /// platform already watches: no API call. `false` when it cannot tell.
    fn pool_missing(&self, _job: &JobRef, _pool: &Pool) -> bool {
        false
    }
    /// Remove the job's workers and shards (what owner references do not).
    async fn cleanup(&self, job: &JobRef) -> Result<(), PlatformError>;
    /// Replace the job's status.
    async fn patch_status(
        &self,
        job: &JobRef,
        status: &RenderJobStatus,
    ) -> Result<(), PlatformError>;
    /// Add the finalizer (true if it was added now).
    async fn add_finalizer(&self, rj: &RenderJob) -> Result<bool, PlatformError>;
    /// Remove the finalizer.
    async fn remove_finalizer(&self, rj: &RenderJob) -> Result<(), PlatformError>;
    /// Publish an event about the job.
    async fn event(&self, job: &JobRef, warning: bool, reason: &str, message: &str);
    /// Publish an event about one worker of the job, named `worker` (its pod on
    /// Kubernetes, where it is the event's related object): events of different workers
    /// with the same reason stay apart, while repeats for one worker are counted as one
    /// series (the Events API keys series on reason and objects, never on the note).
    async fn worker_event(
        &self,
        job: &JobRef,
        worker: &str,
        warning: bool,
        reason: &str,
        message: &str,
    ) {
        let _ = worker;
        self.event(job, warning, reason, message).await
    }
}

/// A worker that failed ([`Platform::worker_failures`]).
#[derive(Clone, Debug, PartialEq)]
pub struct WorkerFailure {
    /// The worker's name: its pod's on Kubernetes.
    pub worker: String,
    /// What happened, for people (`worker pod NAME failed (restarts: 2)`).
    pub what: String,
}

/// A running orchestrator as the reconciler sees it.
pub trait JobRuntime: Send + Sync {
    /// Progress of the current phase.
    fn progress(&self) -> Progress;
    /// The render phase's allocation, once chosen.
    fn allocation(&self) -> Option<Allocation>;
    /// The result, once (after success).
    fn take_result(&self) -> Option<JobResult>;
    /// The newest preview of a render in chunks (`spec.stop`, `spec.preview`).
    fn preview(&self) -> Option<rayfarm_orchestrator::plan::Preview>;
    /// A plan-only job's forecast, once its profiling pass ended (phase `planned`).
    fn forecast(&self) -> Option<rayfarm_render::distributed::forecast::Plan>;
    /// Stop the job (deletion, suspension).
    fn stop(&self, why: &str);
    /// The workers gone from the job (declared dead, or left), after the first `seen`.
    fn departures(&self, seen: usize) -> Vec<rayfarm_orchestrator::grpc::Departure>;
}

/// Starts orchestrators.
#[tonic::async_trait]
pub trait Orchestrators: Send + Sync + 'static {
    /// Start one for `plan` listening on `port` (0: any).
    async fn start(
        &self,
        plan: JobPlan,
        port: u16,
    ) -> Result<(Box<dyn JobRuntime>, u16), PlatformError>;
}
