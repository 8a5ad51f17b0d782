//! `rayfarm-operator`: the Kubernetes controller for RenderJobs (`run`), the same
//! lifecycle on this machine without Kubernetes (`local`), and the CRD generator
//! (`crdgen`).

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use futures::StreamExt;
use kube::runtime::controller::Action;
use kube::runtime::{Controller, WatchStreamExt, predicates, reflector, watcher};
use kube::{Api, Client};
use rayfarm_operator::crd::RenderJob;
use rayfarm_operator::platform::kubernetes::Kube;
use rayfarm_operator::reconcile::{
    Ctx, InProcess, Next, OperatorConfig, ReconcileError, reconcile,
};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

#[derive(Parser)]
#[command(
    name = "rayfarm-operator",
    version,
    about = "The rayfarm RenderJob operator"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the controller in a cluster (or against the current kubeconfig).
    Run {
        /// Where /metrics is served.
        #[arg(long, default_value = "0.0.0.0:9090", env = "RAYFARM_METRICS_ADDR")]
        metrics_addr: std::net::SocketAddr,
        /// Orchestrators listen on ports from here, one per running job.
        #[arg(long, default_value_t = 50051, env = "RAYFARM_GRPC_PORT_BASE")]
        grpc_port_base: u16,
        /// Default worker image.
        #[arg(
            long,
            env = "RAYFARM_WORKER_IMAGE",
            default_value = "rayfarm/worker:0.1.0"
        )]
        worker_image: String,
        /// Default Redis image.
        #[arg(long, env = "RAYFARM_REDIS_IMAGE", default_value = "redis:7-alpine")]
        redis_image: String,
    },
    /// Run one RenderJob (YAML) on this machine: Redis shards and worker processes.
    Local {
        /// The RenderJob manifest (scene and output may be local directories).
        #[arg(long)]
        job: PathBuf,
        /// The worker program (default: `rayfarm-worker` next to this binary).
        #[arg(long)]
        worker: Option<PathBuf>,
        /// Directory for worker logs (default: inherited stderr).
        #[arg(long)]
        log_dir: Option<PathBuf>,
    },
    /// Write the RenderJob CRD (to stdout, or into DIR/crds and DIR/charts/rayfarm/crds).
    Crdgen {
        /// Repository root to write into.
        #[arg(long)]
        root: Option<PathBuf>,
    },
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    rayfarm_telemetry::init_logging("info");
    let rt = match tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            tracing::error!("cannot start the runtime: {e}");
            return std::process::ExitCode::FAILURE;
        }
    };
    match rt.block_on(run(cli)) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("operator failed: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

async fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Crdgen { root } => {
            let yaml = rayfarm_operator::crd_yaml()
                .map_err(|e| anyhow::anyhow!("generating the CRD: {e}"))?;
            match root {
                None => print!("{yaml}"),
                Some(r) => {
                    for p in rayfarm_operator::CRD_PATHS {
                        let path = r.join(p);
                        if let Some(d) = path.parent() {
                            std::fs::create_dir_all(d)?;
                        }
                        std::fs::write(&path, &yaml)
                            .with_context(|| format!("writing {}", path.display()))?;
                    }
                }
            }
            Ok(())
        }
        Command::Local {
            job,
            worker,
            log_dir,
        } => {
            let text = std::fs::read_to_string(&job)
                .with_context(|| format!("reading {}", job.display()))?;
            let rj: RenderJob = serde_saphyr::from_str(&text)
                .map_err(|e| anyhow::anyhow!("{}: {e}", job.display()))?;
            let worker = match worker {
                Some(w) => w,
                None => std::env::current_exe()?.with_file_name("rayfarm-worker"),
            };
            let (st, _) =
                rayfarm_operator::platform::local::run_local(rj, vec![worker.into()], log_dir)
                    .await?;
            match st.phase.as_deref() {
                Some("Succeeded") => {
                    println!("{}", st.output_url.unwrap_or_default());
                    Ok(())
                }
                other => {
                    let why = st
                        .conditions
                        .iter()
                        .find(|c| c.type_ == "Failed")
                        .map(|c| c.message.clone())
                        .unwrap_or_default();
                    bail!(
                        "the job ended {}: {why}",
                        other.unwrap_or("without a phase")
                    )
                }
            }
        }
        Command::Run {
            metrics_addr,
            grpc_port_base,
            worker_image,
            redis_image,
        } => {
            let client = Client::try_default()
                .await
                .context("connecting to the Kubernetes API")?;
            // The orchestrators of all jobs count into the operator's /metrics.
            let metrics = Arc::new(rayfarm_telemetry::metrics::Metrics::new());
            let bound = rayfarm_telemetry::metrics::serve(metrics.clone(), metrics_addr).await?;
            let ctx = Arc::new(Ctx::new(
                Kube::new(client.clone(), "rayfarm-operator")
                    .with_home(std::env::var("RAYFARM_NAMESPACE").ok()),
                InProcess {
                    host: std::net::IpAddr::from([0, 0, 0, 0]),
                    metrics: Some((metrics, bound)),
                },
                OperatorConfig {
                    worker_image,
                    redis_image,
                    grpc_port_base,
                    ..Default::default()
                },
            ));
            let api: Api<RenderJob> = Api::all(client);
            let (reader, writer) = reflector::store();
            let stream = reflector(writer, watcher(api, watcher::Config::default()))
                .applied_objects()
                .predicate_filter(predicates::generation, Default::default());
            tracing::info!("watching RenderJobs");
            Controller::for_stream(stream, reader)
                .shutdown_on_signal()
                .run(
                    |rj, ctx: Arc<Ctx<Kube, InProcess>>| async move {
                        reconcile(&rj, &ctx).await.map(|n| match n {
                            Next::Requeue(d) => Action::requeue(d),
                            Next::AwaitChange => Action::await_change(),
                        })
                    },
                    |_rj, e: &ReconcileError, _ctx| {
                        tracing::warn!(error = %e, "reconcile failed");
                        Action::requeue(Duration::from_secs(5))
                    },
                    ctx,
                )
                .for_each(|_| futures::future::ready(()))
                .await;
            Ok(())
        }
    }
}
