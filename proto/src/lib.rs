//! rayfarm's two wire protocols. The control plane is gRPC (`rayfarm.v1`, generated from
//! `proto/rayfarm/v1/orchestrator.proto`): workers register, receive bag assignments and
//! acknowledge them. The data plane is a set of Redis ray-queue shards ([`shards`]) that
//! hold bag payloads between the worker that made a bag and the worker that takes it.

pub mod convert;
pub mod shards;

/// The generated gRPC types and stubs of `rayfarm.v1`.
#[allow(missing_docs)]
pub mod v1 {
    tonic::include_proto!("rayfarm.v1");
}

/// How the job token travels with every control-plane call.
pub const TOKEN_HEADER: &str = "x-rayfarm-token";
