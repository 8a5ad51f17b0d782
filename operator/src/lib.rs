//! The rayfarm orchestrator (DESIGN.md §3): a gRPC server that schedules bags between
//! worker processes, holding metadata only, plus the local runner that starts Redis
//! shards and worker processes on this machine (`rayfarm render --processes N`). The
//! Kubernetes operator builds on the same server.

pub mod grpc;
pub mod local;
pub mod plan;
pub mod state;

pub use grpc::{Handle, start};
pub use plan::{JobPlan, JobResult, PhaseResult, Progress};
