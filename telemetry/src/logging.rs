//! One `tracing` subscriber for every rayfarm binary. The filter comes from `RUST_LOG`
//! (`EnvFilter` syntax: `info`, `rayfarm_orchestrator=debug,warn`, …), falling back to
//! the binary's own default; `RAYFARM_LOG_FORMAT=json` switches to one JSON object per
//! line for log collectors (the Helm chart sets it). Output goes to stderr so that it
//! never mixes with what a command prints on stdout.

use std::io::IsTerminal;
use tracing_subscriber::EnvFilter;
use tracing_subscriber::fmt::format::FmtSpan;

/// The environment variable that selects the output format (`text` or `json`).
pub const FORMAT_ENV: &str = "RAYFARM_LOG_FORMAT";

/// Install the process's subscriber: `RUST_LOG` if set (and valid), else `default`
/// (for example `"info"` for servers, `"warn"` for the CLI whose progress bar owns the
/// terminal). Calling it twice is harmless (the first subscriber stays), so tests and
/// library entry points that may run inside another binary can call it too.
pub fn init_logging(default: &str) {
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(default));
    let json = std::env::var(FORMAT_ENV).is_ok_and(|v| v.eq_ignore_ascii_case("json"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        // Colours only on a terminal: log files and `kubectl logs` get plain text.
        .with_ansi(std::io::stderr().is_terminal())
        .with_span_events(FmtSpan::NONE);
    let _ = if json {
        builder.json().try_init()
    } else {
        builder.try_init()
    };
}
