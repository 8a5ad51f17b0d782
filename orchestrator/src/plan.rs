//! What the orchestrator is asked to run, and what it hands back.

use rayfarm_render::distributed::allocate::{Allocation, CostModel, ServiceLoad};
use rayfarm_render::distributed::job::RunStats;
use rayfarm_render::prepared::Manifest;
use rayfarm_render::render::Image;
use std::time::Duration;

/// A render job as the orchestrator runs it.
#[derive(Clone)]
pub struct JobPlan {
    /// The job's name in metrics (`namespace/name` of a RenderJob; empty for the one job
    /// of a `--processes` render).
    pub name: String,
    /// Workers must present this token.
    pub token: String,
    /// Blob store URL of the prepared scene.
    pub store_url: String,
    /// The manifest with the job's overrides applied.
    pub manifest: Manifest,
    /// xxh3-64 (hex) of the manifest's bytes in the store.
    pub manifest_hash: String,
    /// Redis URLs of the ray-queue shards.
    pub shards: Vec<String>,
    /// Worker processes the job runs with (the phase starts when they registered).
    pub workers: u32,
    /// Bags are sealed at this many uncompressed bytes.
    pub bag_bytes: u64,
    /// Bag codec name (`lz4`, `zstd:1`, `none`).
    pub codec: String,
    /// The profiling pass (`None`: an even split, no profiling).
    pub profile: Option<rayfarm_render::distributed::job::ProfilePass>,
    /// Cost model of the allocation.
    pub cost: CostModel,
    /// How often workers heartbeat.
    pub heartbeat: Duration,
    /// A worker silent for this long is dead.
    pub dead_after: Duration,
    /// Bags a worker holds at most (sent, not yet acknowledged).
    pub in_hand: usize,
    /// Waiting for workers to register, or for any progress, fails after this long.
    pub stall_after: Duration,
    /// Memory budget of one worker in bytes: the allocation respects it and workers
    /// refuse more (`--worker-memory`; on Kubernetes the worker's memory limit).
    pub worker_memory: Option<u64>,
    /// Give the services of a dead worker to live ones (local mode); on Kubernetes the
    /// Deployment restarts the worker instead.
    pub adopt: bool,
    /// Every worker also holds the root treelet where the budget allows, so that rays
    /// start where they are made
    /// ([`rayfarm_render::distributed::allocate::allocate_with_everywhere`]).
    pub replicate_root: bool,
    /// Keep the render phase's state on the shards ([`crate::journal`]) so that an
    /// orchestrator started again on the same shards continues it (the operator's jobs;
    /// a `--processes` render's shards end with it).
    pub durable: bool,
    /// Render in chunks of samples, each ending with a preview, within a time limit
    /// (`None`: one batch of every sample, no preview).
    pub chunks: Option<ChunkPlan>,
    /// Stop after the profiling pass with a forecast of the render instead of rendering
    /// (a RenderJob's `spec.plan`): [`crate::job::State::forecast`].
    pub plan_only: bool,
}

/// A render phase in chunks of samples ([`rayfarm_render::progressive::PassSchedule`]):
/// after each, the Accum workers commit, the image so far is assembled (the preview),
/// and the next chunk's camera bags go out unless the time limit says stop. The image
/// of `S` samples a pixel equals the one-shot render at `spp = S`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ChunkPlan {
    /// Stop once the next chunk would not end within this much rendering (counted from
    /// the render phase's start; the first sample a pixel is always taken).
    pub time_limit: Option<Duration>,
    /// Stop once the estimated relative RMS error of the image is at most this (the
    /// chunks' batch means, [`rayfarm_render::progressive::BatchNoise`]).
    pub noise: Option<f64>,
    /// Seconds of rendering a chunk should last: how often the preview is new.
    pub chunk_seconds: f64,
}

/// The image of a render in chunks so far.
#[derive(Clone, Debug)]
pub struct Preview {
    /// Samples every pixel has in it.
    pub spp: u32,
    /// The image.
    pub image: std::sync::Arc<Image>,
    /// Counts the previews of the job (1 for the first): a new one has a larger number.
    pub seq: u64,
}

/// What one phase (profiling or final) produced.
#[derive(Clone)]
pub struct PhaseResult {
    /// The statistics summed over the workers' reports.
    pub run: RunStats,
    /// Workers declared dead during the phase.
    pub deaths: u32,
}

/// The result of a job.
pub struct JobResult {
    /// The image.
    pub image: Image,
    /// Samples counted per pixel (each is `spp`: the job fails otherwise).
    pub sample_counts: Vec<u32>,
    /// Samples every pixel got: the manifest's, or fewer where a time limit stopped a
    /// render in chunks.
    pub spp: u32,
    /// Why the render stopped (a render in chunks; `None`: one batch of every sample).
    pub stopped: Option<rayfarm_render::progressive::Stopped>,
    /// The estimated relative RMS error at the end (a render in chunks with a noise
    /// target, after two chunks).
    pub error: Option<f64>,
    /// The allocation of the final phase.
    pub allocation: Allocation,
    /// The profiling phase and the loads it measured.
    pub profile: Option<(PhaseResult, Vec<ServiceLoad>)>,
    /// The final phase.
    pub render: PhaseResult,
    /// What happened, in order (deaths, reassignments, phases).
    pub events: Vec<String>,
}

/// A worker gone from a job: what an operator reports as it happens (on Kubernetes an
/// Event about the worker's pod), recorded when the orchestrator removes the worker.
#[derive(Clone, Debug, PartialEq)]
pub struct Departure {
    /// The worker's name (its pod's name on Kubernetes).
    pub worker: String,
    /// `worker ID (NAME, pid P) declared dead: WHY; it hosted ...` or `... left (WHY); ...`.
    pub what: String,
    /// Declared dead (its unacknowledged bags are redone); else it left after committing.
    pub dead: bool,
}

/// Where a job stands.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Progress {
    /// `waiting`, `profiling`, `rendering`, `succeeded`, `planned` (a plan-only job's
    /// profiling done, its forecast made) or `failed`.
    pub phase: String,
    /// Paths completed in the current phase.
    pub paths_done: u64,
    /// Paths of the current phase.
    pub paths_total: u64,
    /// Live workers.
    pub workers: u32,
    /// Workers declared dead so far.
    pub deaths: u32,
    /// Why the job failed.
    pub error: Option<String>,
}
