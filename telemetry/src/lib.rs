//! What every rayfarm process reports about itself, set up the same way in each binary:
//! [`logging`] installs the one `tracing` subscriber (so `RUST_LOG` works everywhere),
//! [`cpu`] reads this process's CPU time and peak memory for the statistics, and
//! [`metrics`] is the Prometheus registry with per-job scopes that workers and the
//! orchestrator serve on `/metrics`.

pub mod cpu;
pub mod logging;
#[cfg(feature = "metrics")]
pub mod metrics;

pub use logging::init_logging;
