//! Prepared scenes: a scene cut into treelets that each fit one worker's memory, stored
//! as content-addressed, checksummed blobs plus a `manifest.json` (see `docs/format.md`).
//! Rendering a prepared scene in one process gives exactly the image of the scene file.

pub mod blob;
pub mod cut;
pub mod load;
pub mod sections;
pub mod spec;
pub mod spill;
pub mod view;
pub mod write;

pub use blob::{AlignedBuf, BlobBytes, BlobError};

/// The error of a blob fetch or write that the caller supplies (a store's error, kept
/// whole with its chain of causes, or a message).
pub type BlobIoError = Box<dyn std::error::Error + Send + Sync>;
pub use load::{LOAD_WINDOW_BYTES, LoadError, TreeletView, load_prepared, parse_manifest};
pub use spec::{MANIFEST, Manifest, manifest_hash};
pub use spill::{SpillError, SpillWriter, SpilledWorld};
pub use view::WorldSource;
pub use write::{PrepareError, PrepareOptions, prepare, prepare_world};
