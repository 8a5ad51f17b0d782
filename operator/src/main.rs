//! `rayfarm-operator`: the Kubernetes controller for RenderJobs (`run`), the same
//! lifecycle on this machine without Kubernetes (`local`), and the CRD generator
//! (`crdgen`).

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use futures::StreamExt;
use k8s_openapi::api::apps::v1::{Deployment, StatefulSet};
use k8s_openapi::api::batch::v1::Job as K8sJob;
use k8s_openapi::api::core::v1::Pod;
use kube::runtime::controller::Action;
use kube::runtime::reflector::ObjectRef;
use kube::runtime::{Controller, WatchStreamExt, predicates, reflector, watcher};
use kube::{Api, Client, ResourceExt};
use rayfarm_operator::crd::RenderJob;
use rayfarm_operator::platform::kubernetes::{Caches, ImagePolicy, JOB_LABEL, Kube, MANAGED};
use rayfarm_operator::reconcile::{
    Ctx, InProcess, Next, OperatorConfig, ReconcileError, reconcile_reporting, unsupported_family,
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
        /// Where /metrics is served (`[::]` takes IPv4 too on a dual-stack host).
        #[arg(long, default_value = "[::]:9090", env = "RAYFARM_METRICS_ADDR")]
        metrics_addr: std::net::SocketAddr,
        /// Orchestrators listen on ports from here, one per running job.
        #[arg(long, default_value_t = 50051, env = "RAYFARM_GRPC_PORT_BASE")]
        grpc_port_base: u16,
        /// The address orchestrators listen on.
        #[arg(long, default_value = "::", env = "RAYFARM_GRPC_HOST")]
        grpc_host: std::net::IpAddr,
        /// Watch RenderJobs only in these namespaces (comma-separated; default: all).
        #[arg(long, env = "RAYFARM_WATCH_NAMESPACES", value_delimiter = ',')]
        watch_namespaces: Vec<String>,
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
        /// Default image of the prepare Jobs (the `rayfarm` command).
        #[arg(long, env = "RAYFARM_CLI_IMAGE", default_value = "rayfarm/cli:0.1.0")]
        cli_image: String,
        /// Elect a leader among the operator's replicas over this Lease (in
        /// `RAYFARM_NAMESPACE`; this replica is `POD_NAME`): only the leader reconciles.
        #[arg(long, env = "RAYFARM_LEADER_LEASE")]
        leader_lease: Option<String>,
        /// The operator's memory limit (bytes, or a quantity such as 3Gi; the chart sets
        /// it from the container's limit): jobs whose image cannot be assembled within it
        /// are refused.
        #[arg(long, env = "RAYFARM_MEMORY_LIMIT")]
        memory_limit: Option<String>,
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
        /// Where a running job keeps its token and shards, so that this command started
        /// again after being killed continues the job (default: `$XDG_STATE_HOME/rayfarm`,
        /// else `~/.local/state/rayfarm`).
        #[arg(long, env = "RAYFARM_STATE_DIR")]
        state_dir: Option<PathBuf>,
    },
    /// Delete every RenderJob (of `--namespaces`, default all) and wait until each is gone:
    /// the chart's pre-delete hook runs it while the operator still runs, so that
    /// `helm uninstall` leaves no RenderJob stuck behind its finalizer.
    Drain {
        /// Only these namespaces (comma-separated; default: all).
        #[arg(long, env = "RAYFARM_WATCH_NAMESPACES", value_delimiter = ',')]
        namespaces: Vec<String>,
        /// Give up (and exit non-zero) after this many seconds.
        #[arg(long, default_value_t = 300)]
        timeout: u64,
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
            state_dir,
        } => {
            let text = std::fs::read_to_string(&job)
                .with_context(|| format!("reading {}", job.display()))?;
            let rj: RenderJob = serde_saphyr::from_str(&text)
                .map_err(|e| anyhow::anyhow!("{}: {e}", job.display()))?;
            let worker = match worker {
                Some(w) => w,
                None => std::env::current_exe()?.with_file_name("rayfarm-worker"),
            };
            let state_dir = state_dir
                .or_else(|| {
                    std::env::var_os("XDG_STATE_HOME").map(|d| PathBuf::from(d).join("rayfarm"))
                })
                .or_else(|| {
                    std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".local/state/rayfarm"))
                })
                .context("no --state-dir, and neither XDG_STATE_HOME nor HOME is set")?;
            let file = state_dir.join(format!(
                "{}-{}.json",
                rj.metadata.namespace.as_deref().unwrap_or("local"),
                rj.metadata.name.as_deref().unwrap_or("job")
            ));
            let platform = rayfarm_operator::platform::local::LocalPlatform::new(
                vec![worker.into()],
                log_dir.clone(),
            )
            .with_state_file(file.clone())
            .with_context(|| format!("the job's state file {}", file.display()))?;
            let (st, _) =
                rayfarm_operator::platform::local::run_local_with(rj, platform, log_dir).await?;
            // What the operator needs: size its memory limit from it (the chart's values
            // give it per film resolution).
            tracing::info!(
                peak_rss_mib = rayfarm_telemetry::cpu::peak_rss_bytes() >> 20,
                "the job ended"
            );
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
        Command::Drain {
            namespaces,
            timeout,
        } => drain(namespaces, Duration::from_secs(timeout)).await,
        Command::Run {
            metrics_addr,
            grpc_port_base,
            grpc_host,
            watch_namespaces,
            worker_image,
            redis_image,
            cli_image,
            leader_lease,
            memory_limit,
        } => {
            let memory_limit = match memory_limit.as_deref() {
                Some(q) => Some(rayfarm_operator::reconcile::parse_quantity(q).with_context(
                    || {
                        format!(
                            "--memory-limit (RAYFARM_MEMORY_LIMIT) '{q}' is not a memory quantity"
                        )
                    },
                )?),
                None => None,
            };
            let client = Client::try_default()
                .await
                .context("connecting to the Kubernetes API")?;
            let home = std::env::var("RAYFARM_NAMESPACE").ok();
            // The orchestrators of all jobs count into the operator's /metrics.
            let metrics = Arc::new(rayfarm_telemetry::metrics::Metrics::new());
            let bound =
                match rayfarm_telemetry::metrics::serve(metrics.clone(), metrics_addr).await {
                    // `[::]` on a host without IPv6: the same port on IPv4.
                    Err(e)
                        if metrics_addr.ip()
                            == std::net::IpAddr::from(std::net::Ipv6Addr::UNSPECIFIED)
                            && unsupported_family(&e) =>
                    {
                        let v4 = std::net::SocketAddr::from(([0, 0, 0, 0], metrics_addr.port()));
                        tracing::warn!(%metrics_addr, %v4, "no IPv6 here: /metrics on IPv4 only");
                        rayfarm_telemetry::metrics::serve(metrics.clone(), v4).await
                    }
                    other => other,
                }
                .with_context(|| format!("serving /metrics on {metrics_addr}"))?;
            // With several replicas, wait for the Lease before reconciling anything.
            let elector = match &leader_lease {
                Some(lease) => {
                    let ns = home.clone().context(
                        "--leader-lease needs RAYFARM_NAMESPACE (the operator's namespace)",
                    )?;
                    let pod = std::env::var("POD_NAME")
                        .or_else(|_| std::env::var("HOSTNAME"))
                        .context("--leader-lease needs POD_NAME (this replica's pod)")?;
                    let e =
                        rayfarm_operator::leader::Elector::new(client.clone(), &ns, lease, &pod);
                    e.acquire().await?;
                    Some(e)
                }
                None => None,
            };
            let scopes = scopes(&watch_namespaces);
            let watches: Vec<Watches> = scopes.iter().map(|ns| Watches::new(&client, ns)).collect();
            let caches = Caches {
                deployments: watches.iter().map(|w| w.deployments.0.clone()).collect(),
                pods: watches.iter().map(|w| w.pods.0.clone()).collect(),
            };
            let ctx = Arc::new(Ctx::new(
                Kube::new(client.clone(), "rayfarm-operator")
                    .with_home(home.clone())
                    .with_leader(elector.is_some())
                    .with_images(ImagePolicy::from_env())
                    .with_caches(caches),
                InProcess {
                    host: grpc_host,
                    metrics: Some((metrics, bound)),
                    metrics_linger: Duration::from_secs(
                        rayfarm_operator::platform::kubernetes::METRICS_LINGER_SECONDS,
                    ),
                },
                OperatorConfig {
                    worker_image,
                    redis_image,
                    cli_image,
                    grpc_port_base,
                    // The StatefulSet watch wakes a job whose shard got ready.
                    pending_poll: Duration::from_secs(30),
                    memory_limit,
                    ..Default::default()
                },
            ));
            tracing::info!(namespaces = ?scopes, "watching RenderJobs");
            let controllers = watches.into_iter().map(|w| w.run(ctx.clone()));
            let controllers = futures::future::join_all(controllers);
            match &elector {
                None => {
                    controllers.await;
                }
                Some(e) => {
                    tokio::select! {
                        // SIGTERM (a rollout, a drain): step down so that another
                        // replica takes over at once.
                        _ = controllers => e.release().await,
                        why = e.keep() => {
                            // Another replica may lead now: stop everything at once
                            // (the jobs continue from their journals there).
                            tracing::error!("{why}: no longer leading, exiting");
                            std::process::exit(1);
                        }
                    }
                }
            }
            tracing::info!(running = ctx.running_jobs(), "stopped");
            Ok(())
        }
    }
}

/// The namespaces to watch: each of `names`, or the whole cluster (`None`).
fn scopes(names: &[String]) -> Vec<Option<String>> {
    let names: Vec<Option<String>> = names
        .iter()
        .map(|n| n.trim())
        .filter(|n| !n.is_empty())
        .map(|n| Some(n.to_string()))
        .collect();
    if names.is_empty() { vec![None] } else { names }
}

fn api_in<K>(client: &Client, ns: &Option<String>) -> Api<K>
where
    K: kube::Resource<DynamicType = (), Scope = k8s_openapi::NamespaceResourceScope>
        + Clone
        + serde::de::DeserializeOwned
        + std::fmt::Debug,
{
    match ns {
        Some(n) => Api::namespaced(client.clone(), n),
        None => Api::all(client.clone()),
    }
}

type Reflected<K> = (
    reflector::Store<K>,
    futures::stream::BoxStream<'static, Result<K, watcher::Error>>,
);

fn reflect<K>(api: Api<K>, cfg: watcher::Config) -> Reflected<K>
where
    K: kube::Resource<DynamicType = ()>
        + Clone
        + serde::de::DeserializeOwned
        + std::fmt::Debug
        + Send
        + Sync
        + 'static,
{
    let (reader, writer) = reflector::store();
    let stream = reflector(writer, watcher(api, cfg))
        .touched_objects()
        .boxed();
    (reader, stream)
}

/// The watches of one scope (a namespace or the cluster): RenderJobs, and what they
/// own — worker Deployments, shard StatefulSets, prepare Jobs, worker pods — so that a change to any
/// of them (a Deployment deleted by hand, a pod that crashed) wakes its RenderJob, and
/// reconciles read them from memory instead of calling the API.
struct Watches {
    renderjobs: Reflected<RenderJob>,
    deployments: Reflected<Deployment>,
    statefulsets: Reflected<StatefulSet>,
    jobs: Reflected<K8sJob>,
    pods: Reflected<Pod>,
}

impl Watches {
    fn new(client: &Client, ns: &Option<String>) -> Watches {
        let managed = watcher::Config::default().labels(MANAGED);
        let workers = watcher::Config::default()
            .labels(&format!("{MANAGED},app.kubernetes.io/component=worker"));
        Watches {
            renderjobs: reflect(api_in(client, ns), watcher::Config::default()),
            deployments: reflect(api_in(client, ns), managed.clone()),
            statefulsets: reflect(api_in(client, ns), managed.clone()),
            jobs: reflect(api_in(client, ns), managed),
            pods: reflect(api_in(client, ns), workers),
        }
    }

    async fn run(self, ctx: Arc<Ctx<Kube, InProcess>>) {
        let (reader, stream) = self.renderjobs;
        // Status writes bump no generation: only spec changes (and deletion, and the
        // owned objects below) wake a RenderJob; a running job polls its orchestrator.
        let stream = stream.predicate_filter(predicates::generation, Default::default());
        Controller::for_stream(stream, reader)
            .owns_stream(self.deployments.1)
            .owns_stream(self.statefulsets.1)
            .owns_stream(self.jobs.1)
            .watches_stream(self.pods.1, |pod: Pod| {
                let job = pod.labels().get(JOB_LABEL)?.clone();
                Some(ObjectRef::<RenderJob>::new(&job).within(&pod.namespace()?))
            })
            .shutdown_on_signal()
            .run(
                |rj, ctx: Arc<Ctx<Kube, InProcess>>| async move {
                    reconcile_reporting(&rj, &ctx).await.map(|n| match n {
                        Next::Requeue(d) => Action::requeue(d),
                        Next::AwaitChange => Action::await_change(),
                    })
                },
                |_rj, _e: &ReconcileError, _ctx| Action::requeue(Duration::from_secs(5)),
                ctx,
            )
            .for_each(|r| {
                match r {
                    Ok(_) => {}
                    // The reconcile's own errors were reported (Event, log) by
                    // reconcile_reporting; these are the controller's: a watch that
                    // failed (RBAC, a CRD missing), a queue error.
                    Err(kube::runtime::controller::Error::ReconcilerFailed(_, _)) => {}
                    // A wake-up for an object deleted since (a RenderJob gone with its
                    // owned objects): nothing to do.
                    Err(kube::runtime::controller::Error::ObjectNotFound(r)) => {
                        tracing::debug!(object = %r, "gone before its reconcile")
                    }
                    Err(e) => tracing::error!(error = %e, "controller"),
                }
                futures::future::ready(())
            })
            .await;
    }
}

/// `rayfarm-operator drain`: delete every RenderJob in scope and wait until none is left.
async fn drain(namespaces: Vec<String>, timeout: Duration) -> Result<()> {
    let client = Client::try_default()
        .await
        .context("connecting to the Kubernetes API")?;
    let deadline = tokio::time::Instant::now() + timeout;
    for ns in scopes(&namespaces) {
        let api: Api<RenderJob> = api_in(&client, &ns);
        let lp = kube::api::ListParams::default();
        loop {
            let left = api.list(&lp).await.context("listing RenderJobs")?;
            if left.items.is_empty() {
                break;
            }
            for rj in &left.items {
                if rj.metadata.deletion_timestamp.is_none() {
                    let rns = rj.namespace().unwrap_or_default();
                    let name = rj.name_any();
                    tracing::info!(renderjob = %format!("{rns}/{name}"), "deleting");
                    let r: Api<RenderJob> = Api::namespaced(client.clone(), &rns);
                    match r.delete(&name, &Default::default()).await {
                        Ok(_) => {}
                        Err(kube::Error::Api(e)) if e.code == 404 => {}
                        Err(e) => {
                            return Err(e)
                                .with_context(|| format!("deleting RenderJob {rns}/{name}"));
                        }
                    }
                }
            }
            if tokio::time::Instant::now() > deadline {
                let names: Vec<String> = left
                    .items
                    .iter()
                    .map(|r| format!("{}/{}", r.namespace().unwrap_or_default(), r.name_any()))
                    .collect();
                bail!(
                    "{} RenderJob(s) still there after {} s (is the operator running? it removes their finalizer): {}",
                    names.len(),
                    timeout.as_secs(),
                    names.join(", ")
                );
            }
            tokio::time::sleep(Duration::from_millis(500)).await;
        }
    }
    tracing::info!("no RenderJob left");
    Ok(())
}
