//! `rayfarm-s3`: serves a directory as an S3-compatible object store.
//!
//! Each bucket is a subdirectory of `--root` and each object a file under it (s3s-fs);
//! every request must be signed (SigV4) with the one key pair taken from
//! `AWS_ACCESS_KEY_ID` and `AWS_SECRET_ACCESS_KEY`, the variables the clients of the
//! same Secret use. It is what the e2e cluster runs instead of MinIO: small, built with
//! the workspace, and covered by this crate's tests. It is not meant for production
//! (one key pair, no TLS, no bucket policies).
//!
//! ```text
//! AWS_ACCESS_KEY_ID=... AWS_SECRET_ACCESS_KEY=... \
//!     rayfarm-s3 --listen 0.0.0.0:9000 --root /data --bucket scenes --bucket renders
//! ```
//!
//! It runs until SIGTERM or SIGINT and then exits with status 0.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Parser;
use rayfarm_store::testserver::FsServer;

/// Command line of `rayfarm-s3`.
#[derive(Parser)]
#[command(
    name = "rayfarm-s3",
    version,
    about = "Serve a directory as an S3-compatible object store (the rayfarm e2e cluster's)",
    after_help = "Credentials: AWS_ACCESS_KEY_ID and AWS_SECRET_ACCESS_KEY (both required); \
                  only requests signed with them are served."
)]
struct Cli {
    /// IP address and port to listen on (`0.0.0.0:9000`, `[::]:9000`; port 0 picks one).
    #[arg(long, value_name = "ADDR", default_value = "0.0.0.0:9000")]
    listen: SocketAddr,
    /// Directory holding the buckets, one subdirectory each (created if missing).
    #[arg(long, value_name = "DIR")]
    root: PathBuf,
    /// A bucket to create if missing (repeatable; existing buckets are served too).
    #[arg(long = "bucket", value_name = "NAME")]
    buckets: Vec<String>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    rayfarm_telemetry::init_logging("info");
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{e:#}");
            ExitCode::FAILURE
        }
    }
}

/// A required, non-empty environment variable.
fn required_env(name: &str, what: &str) -> Result<String> {
    match std::env::var(name) {
        Ok(v) if !v.is_empty() => Ok(v),
        Ok(_) => bail!("{name} is empty: it must hold {what}"),
        Err(std::env::VarError::NotPresent) => bail!("{name} is not set: it must hold {what}"),
        Err(std::env::VarError::NotUnicode(_)) => bail!("{name} is not valid UTF-8"),
    }
}

fn run(cli: Cli) -> Result<()> {
    let access_key = required_env(
        "AWS_ACCESS_KEY_ID",
        "the access key id clients sign their requests with",
    )?;
    let secret_key = required_env(
        "AWS_SECRET_ACCESS_KEY",
        "the secret key clients sign their requests with",
    )?;
    let server = FsServer::new(
        &cli.root,
        cli.buckets.iter().map(String::as_str),
        &access_key,
        &secret_key,
    )
    .with_context(|| format!("setting up the store in {}", cli.root.display()))?;

    let rt = tokio::runtime::Builder::new_multi_thread()
        .thread_name("rayfarm-s3")
        .enable_all()
        .build()
        .context("starting the tokio runtime")?;
    let result = rt.block_on(async {
        // Signal handlers first: a SIGTERM right after the start line must not kill us.
        let shutdown = shutdown_signal().context("installing the SIGTERM/SIGINT handlers")?;
        let listener = tokio::net::TcpListener::bind(cli.listen)
            .await
            .with_context(|| format!("cannot listen on {}", cli.listen))?;
        let addr = listener
            .local_addr()
            .context("reading the listening address")?;
        tracing::info!(
            listen = %addr,
            root = %cli.root.display(),
            buckets = %cli.buckets.join(","),
            "rayfarm-s3 serving"
        );
        server.serve(listener, shutdown).await;
        tracing::info!("signal received, stopping");
        anyhow::Ok(())
    });
    // In-flight requests get a moment to finish their file operations.
    rt.shutdown_timeout(Duration::from_secs(5));
    result
}

/// A future that completes on the first SIGTERM or SIGINT.
fn shutdown_signal() -> Result<impl Future<Output = ()>> {
    use tokio::signal::unix::{SignalKind, signal};
    let mut term = signal(SignalKind::terminate()).context("SIGTERM")?;
    let mut int = signal(SignalKind::interrupt()).context("SIGINT")?;
    Ok(async move {
        tokio::select! {
            _ = term.recv() => {}
            _ = int.recv() => {}
        }
    })
}
