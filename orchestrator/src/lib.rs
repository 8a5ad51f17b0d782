//! The rayfarm orchestrator: a gRPC server (`rayfarm.v1.Orchestrator`) that schedules bags
//! between worker processes, holding metadata only, over the job state machine in
//! [`job`]; the [`plan`] it is given and the result it hands back; and the local runner
//! ([`cluster`]) that starts Redis shards and worker processes on this machine for
//! `rayfarm render --processes N`. The Kubernetes operator runs the same server, one per
//! RenderJob; this crate knows nothing of Kubernetes.

pub mod assemble;
pub mod cluster;
pub mod grpc;
pub mod job;
pub mod journal;
pub mod plan;

pub use grpc::{Handle, OrchestratorError, start};
pub use plan::{JobPlan, JobResult, PhaseResult, Progress};
