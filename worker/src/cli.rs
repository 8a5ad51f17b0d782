//! The worker's command line (flags and `RAYFARM_*` variables), shared by the
//! `rayfarm-worker` binary and `rayfarm worker`.

use crate::process::{Config, run};
use clap::Args;
use std::net::SocketAddr;
use std::process::ExitCode;
use std::time::Duration;

/// Worker process options.
#[derive(Args, Debug, Clone)]
#[command(
    version,
    about = "A rayfarm worker process: hosts services of a render job"
)]
pub struct WorkerArgs {
    /// The orchestrator's gRPC address.
    #[arg(long, env = "RAYFARM_ORCHESTRATOR")]
    pub orchestrator: String,
    /// The job token (from the job's Secret).
    #[arg(long, env = "RAYFARM_TOKEN", hide_env_values = true)]
    pub token: String,
    /// Services to host (comma-separated: `trace[N]`, `shade`, `accum`); empty: the orchestrator chooses.
    #[arg(long, env = "RAYFARM_SERVICES", value_delimiter = ',')]
    pub services: Vec<String>,
    /// Blob store URL of the prepared scene (default: the job's).
    #[arg(long, env = "RAYFARM_STORE")]
    pub store: Option<String>,
    /// Ray-queue shard URLs, comma-separated (default: the job's).
    #[arg(long, env = "RAYFARM_SHARDS", value_delimiter = ',')]
    pub shards: Vec<String>,
    /// Name in messages (default: host name and pid).
    #[arg(long, env = "RAYFARM_WORKER_NAME")]
    pub name: Option<String>,
    /// Address of the /metrics endpoint.
    #[arg(long, env = "RAYFARM_METRICS_ADDR", default_value = "127.0.0.1:0")]
    pub metrics_addr: SocketAddr,
    /// Seconds to keep trying to reach the orchestrator or a shard.
    #[arg(long, env = "RAYFARM_CONNECT_TIMEOUT", default_value_t = 30.0)]
    pub connect_timeout: f64,
    /// Memory this worker may use, in bytes (reported to the orchestrator).
    #[arg(long, env = "RAYFARM_WORKER_MEMORY", default_value_t = 0)]
    pub memory: u64,
    /// Seconds to keep serving /metrics after the work is done (a job's end, SIGTERM),
    /// so that a scraper polling every N seconds sees the final counts (N or more).
    #[arg(long, env = "RAYFARM_METRICS_LINGER", default_value_t = 0.0)]
    pub metrics_linger: f64,
}

/// The standalone binary's arguments.
#[derive(clap::Parser, Debug)]
#[command(name = "rayfarm-worker")]
pub struct Standalone {
    #[command(flatten)]
    /// The options.
    pub args: WorkerArgs,
}

/// Run a worker with `args`; prints the error and returns a failure code.
pub fn main(args: WorkerArgs) -> ExitCode {
    rayfarm_telemetry::init_logging("info");
    let cfg = Config {
        orchestrator: args.orchestrator,
        token: args.token,
        services: args
            .services
            .into_iter()
            .filter(|s| !s.is_empty())
            .collect(),
        store: args.store,
        shards: args.shards.into_iter().filter(|s| !s.is_empty()).collect(),
        name: args
            .name
            .unwrap_or_else(|| format!("pid {}", std::process::id())),
        metrics_addr: args.metrics_addr,
        connect_timeout: Duration::from_secs_f64(args.connect_timeout.clamp(0.1, 3600.0)),
        memory_bytes: args.memory,
        metrics_linger: Duration::from_secs_f64(args.metrics_linger.clamp(0.0, 3600.0)),
    };
    let rt = match tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            tracing::error!("cannot start the runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    match rt.block_on(run(cfg)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("worker failed: {e:#}");
            ExitCode::FAILURE
        }
    }
}
