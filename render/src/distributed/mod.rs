//! Distributed rendering (docs/architecture.md: "Services and the flow of a ray",
//! "Runtimes", "Profiling and allocation"): the scene's treelets live on different
//! workers and rays move between them in compressed bags. This module holds the parts
//! every runtime shares (records and bags, services, the treelet-local traversal, the
//! worker's record processing, the orchestrator's scheduling, profiling-based
//! allocation) and the embedded runtime, where workers are threads of one process.

pub mod allocate;
pub mod bag;
pub mod embedded;
pub mod film_bytes;
pub mod forecast;
pub mod job;
pub mod memory;
pub mod queue;
pub mod records;
pub mod scheduler;
pub mod service;
pub mod shading;
pub mod treelet;
pub mod wire;
pub mod worker;

use crate::prepared::BlobIoError;
use crate::prepared::blob::{BlobBytes, BlobError};
use crate::prepared::load::LoadError;

/// Fetches a blob of the prepared scene by name (from a store, or from memory).
pub type Fetch<'a> = dyn Fn(&str) -> Result<BlobBytes, BlobIoError> + Sync + 'a;

/// Why a distributed render failed.
#[derive(Debug, thiserror::Error)]
pub enum DistError {
    /// The manifest is inconsistent.
    #[error("manifest: {0}")]
    Manifest(String),
    /// A blob could not be fetched.
    #[error("fetching {name}: {source}")]
    Fetch {
        /// Blob name.
        name: String,
        /// Why.
        #[source]
        source: BlobIoError,
    },
    /// A blob is corrupt or inconsistent.
    #[error(transparent)]
    Load(#[from] LoadError),
    /// A blob's container is corrupt.
    #[error(transparent)]
    Blob(#[from] BlobError),
    /// A bag is corrupt.
    #[error(transparent)]
    Bag(#[from] bag::BagError),
    /// A record cannot be processed where it arrived.
    #[error("record: {0}")]
    Record(String),
    /// The scheduler refused a call.
    #[error(transparent)]
    BagScheduler(#[from] scheduler::SchedulerError),
    /// Allocation failed.
    #[error(transparent)]
    Allocation(#[from] allocate::AllocError),
    /// The job failed (a bag was rejected, paths were lost).
    #[error("job failed: {0}")]
    Job(String),
    /// A worker thread could not be started or died.
    #[error("worker: {0}")]
    Worker(String),
    /// A worker was given more scene data than its memory budget holds.
    #[error(
        "worker {worker}: {services} need {need} bytes of scene data (while loading), more \
         than its memory budget of {budget} bytes leaves ({} are reserved for the runtime)",
        memory::RESERVE_BYTES
    )]
    OverBudget {
        /// The worker.
        worker: u32,
        /// The services it was to host.
        services: String,
        /// Bytes they need.
        need: u64,
        /// The worker's budget.
        budget: u64,
    },
}
