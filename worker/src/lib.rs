//! The rayfarm worker process: one process hosts services of a render job. It registers
//! with the orchestrator over gRPC, loads the treelets of its services from the blob
//! store, and processes the bags assigned to it, reading and writing payloads on the
//! Redis ray-queue shards. The library serves the `rayfarm-worker` binary and the
//! `rayfarm worker` subcommand alike; its errors are `anyhow` reports because each one
//! ends the process with a message.

pub mod cli;
pub mod process;
pub mod scene;

pub use process::{Config, run};
