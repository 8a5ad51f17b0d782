//! The Kubernetes platform: the objects a RenderJob owns (token Secret, Redis shard
//! StatefulSet and headless Service, the orchestrator Service, one worker Deployment per
//! service), applied with server-side apply, plus status, finalizer and events.

use super::{
    JobRef, OutputFiles, Platform, PlatformError, Pool, PrepareSetup, PrepareState, WorkerFailure,
    WorkerSetup,
};
use crate::crd::{RenderJob, RenderJobStatus};
use crate::reconcile::FINALIZER;
use k8s_openapi::api::apps::v1::{Deployment, StatefulSet};
use k8s_openapi::api::batch::v1::Job as K8sJob;
use k8s_openapi::api::core::v1::{ObjectReference, Pod, Secret, Service};
use k8s_openapi::api::networking::v1::NetworkPolicy;
use kube::api::{Api, DeleteParams, ListParams, Patch, PatchParams};
use kube::runtime::events::{Event, EventType, Recorder, Reporter};
use kube::{Client, Resource, ResourceExt};
use serde_json::{Value, json};
use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, Mutex};

/// Every (API group, resource, verbs) this platform and the controller call, for the
/// chart's ClusterRole to grant (`operator/tests/chart.rs` checks that it does). Keep it
/// next to the calls: a verb missing from the role is a 403 that no mock catches.
pub const API_VERBS: &[(&str, &str, &[&str])] = &[
    // The controller's reflector, finalizer patches, and `rayfarm-operator drain`.
    (
        "rayfarm.dev",
        "renderjobs",
        &["list", "watch", "patch", "delete"],
    ),
    ("rayfarm.dev", "renderjobs/status", &["patch"]),
    // Setting blockOwnerDeletion on owned objects (OwnerReferencesPermissionEnforcement).
    ("rayfarm.dev", "renderjobs/finalizers", &["update"]),
    // Everything below is written with server-side apply: a patch, which the API server
    // also authorizes as create when the object is new (the real-cluster test found
    // this); under the OwnerReferencesPermissionEnforcement admission plugin, changing an
    // existing object's ownerReferences (one left by an earlier RenderJob of the same
    // name) needs delete.
    //
    // Shards and worker pools: also read back, watched (a change or deletion wakes the
    // owning RenderJob), and removed by `cleanup` as collections (by the job's label).
    (
        "apps",
        "deployments",
        &[
            "list",
            "watch",
            "create",
            "patch",
            "delete",
            "deletecollection",
        ],
    ),
    (
        "apps",
        "statefulsets",
        &[
            "get",
            "list",
            "watch",
            "create",
            "patch",
            "delete",
            "deletecollection",
        ],
    ),
    ("", "services", &["create", "patch", "delete"]),
    // Prepare Jobs of `.pbrt` scenes: watched (a finished one wakes its RenderJob), read
    // back for their state, removed by `cleanup`.
    (
        "batch",
        "jobs",
        &[
            "get",
            "list",
            "watch",
            "create",
            "patch",
            "delete",
            "deletecollection",
        ],
    ),
    ("", "secrets", &["get", "create", "patch", "delete"]),
    // Worker pods, watched for failures; the leading replica labels its own pod.
    ("", "pods", &["list", "watch", "patch"]),
    // The leader Lease of the operator's replicas (operator::leader).
    (
        "coordination.k8s.io",
        "leases",
        &["get", "create", "update"],
    ),
    // The shards' NetworkPolicy.
    (
        "networking.k8s.io",
        "networkpolicies",
        &["create", "patch", "delete", "deletecollection"],
    ),
    ("events.k8s.io", "events", &["create", "patch"]),
];

/// How the pods the operator creates get their images (the chart's `image.*.pullPolicy`
/// and `imagePullSecrets`, passed as `RAYFARM_*` variables).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ImagePolicy {
    /// `imagePullPolicy` of the worker containers (`None`: the cluster's default).
    pub worker_pull_policy: Option<String>,
    /// `imagePullPolicy` of the Redis containers.
    pub redis_pull_policy: Option<String>,
    /// `imagePullPolicy` of the prepare Jobs' containers (the CLI image).
    pub cli_pull_policy: Option<String>,
    /// Names of Secrets in each job's namespace for pulling from private registries.
    pub pull_secrets: Vec<String>,
}

impl ImagePolicy {
    /// From `RAYFARM_WORKER_IMAGE_PULL_POLICY`, `RAYFARM_REDIS_IMAGE_PULL_POLICY`,
    /// `RAYFARM_CLI_IMAGE_PULL_POLICY` and
    /// `RAYFARM_IMAGE_PULL_SECRETS` (comma-separated names).
    pub fn from_env() -> ImagePolicy {
        let var = |k: &str| std::env::var(k).ok().filter(|v| !v.trim().is_empty());
        ImagePolicy {
            worker_pull_policy: var("RAYFARM_WORKER_IMAGE_PULL_POLICY"),
            redis_pull_policy: var("RAYFARM_REDIS_IMAGE_PULL_POLICY"),
            cli_pull_policy: var("RAYFARM_CLI_IMAGE_PULL_POLICY"),
            pull_secrets: var("RAYFARM_IMAGE_PULL_SECRETS")
                .map(|v| {
                    v.split(',')
                        .map(|s| s.trim().to_string())
                        .filter(|s| !s.is_empty())
                        .collect()
                })
                .unwrap_or_default(),
        }
    }

    /// Set `policy` on the first container of the pod spec `pod`, and the pull secrets.
    fn apply(&self, pod: &mut Value, policy: &Option<String>) {
        if let Some(p) = policy {
            pod["containers"][0]["imagePullPolicy"] = json!(p);
        }
        if !self.pull_secrets.is_empty() {
            pod["imagePullSecrets"] = self
                .pull_secrets
                .iter()
                .map(|n| json!({ "name": n }))
                .collect();
        }
    }
}

/// What the controller already watches, so that a reconcile reads it instead of
/// calling the API: the operator's worker Deployments and worker pods (one store per
/// watched namespace, or one for the cluster).
#[derive(Clone)]
pub struct Caches {
    /// Deployments labelled `app.kubernetes.io/managed-by=rayfarm-operator`.
    pub deployments: Vec<kube::runtime::reflector::Store<Deployment>>,
    /// Worker pods (`app.kubernetes.io/component=worker`, managed by the operator).
    pub pods: Vec<kube::runtime::reflector::Store<Pod>>,
}

/// The label selector of everything the operator creates.
pub const MANAGED: &str = "app.kubernetes.io/managed-by=rayfarm-operator";

/// The field manager of every apply.
pub const MANAGER: &str = "rayfarm-operator";
/// Label: the RenderJob an object belongs to.
pub const JOB_LABEL: &str = "rayfarm.dev/job";
/// Label with the RenderJob's namespace, on objects kept in the operator's namespace.
pub const JOB_NAMESPACE_LABEL: &str = "rayfarm.dev/job-namespace";

/// Kubernetes as a [`Platform`].
pub struct Kube {
    client: Client,
    recorder: Recorder,
    /// Restart counts of worker containers already reported.
    restarts: Mutex<HashMap<String, i32>>,
    /// The operator's own namespace, where its pod (and so every orchestrator) runs.
    home: Option<String>,
    images: ImagePolicy,
    caches: Option<Caches>,
    /// Replicas elect a leader: orchestrator Services select the leading pod.
    leader: bool,
}

impl Kube {
    /// A platform on `client`, reporting events as `controller`.
    pub fn new(client: Client, controller: &str) -> Kube {
        let recorder = Recorder::new(
            client.clone(),
            Reporter {
                controller: controller.into(),
                instance: std::env::var("POD_NAME").ok(),
            },
        );
        Kube {
            client,
            recorder,
            restarts: Mutex::new(HashMap::new()),
            home: None,
            images: ImagePolicy::default(),
            caches: None,
            leader: false,
        }
    }

    /// Pull policies and pull secrets of the pods it creates.
    pub fn with_images(mut self, images: ImagePolicy) -> Kube {
        self.images = images;
        self
    }

    /// Read Deployments and worker pods from the controller's watches.
    pub fn with_caches(mut self, caches: Caches) -> Kube {
        self.caches = Some(caches);
        self
    }

    /// Orchestrator Services select only the leading replica (leader election is on).
    pub fn with_leader(mut self, leader: bool) -> Kube {
        self.leader = leader;
        self
    }

    /// The operator runs in `namespace` (`RAYFARM_NAMESPACE`, from the downward API): the
    /// orchestrator Services of RenderJobs in other namespaces go there, since a Service
    /// only selects pods of its own namespace.
    pub fn with_home(mut self, namespace: Option<String>) -> Kube {
        self.home = namespace.filter(|n| !n.is_empty());
        self
    }

    fn api<K>(&self, ns: &str) -> Api<K>
    where
        K: Resource<Scope = k8s_openapi::NamespaceResourceScope>,
        <K as Resource>::DynamicType: Default,
    {
        Api::namespaced(self.client.clone(), ns)
    }
}

fn kerr(e: kube::Error) -> PlatformError {
    PlatformError::Kube(e.to_string())
}

fn labels(job: &JobRef, component: &str) -> Value {
    json!({
        "app.kubernetes.io/name": "rayfarm",
        "app.kubernetes.io/part-of": "rayfarm",
        "app.kubernetes.io/component": component,
        "app.kubernetes.io/managed-by": MANAGER,
        JOB_LABEL: job.name,
    })
}

fn owner(job: &JobRef) -> Value {
    json!([{
        "apiVersion": "rayfarm.dev/v1alpha1",
        "kind": "RenderJob",
        "name": job.name,
        "uid": job.uid,
        "controller": true,
        "blockOwnerDeletion": true,
    }])
}

fn meta(job: &JobRef, name: &str, component: &str) -> Value {
    json!({
        "name": name,
        "namespace": job.namespace,
        "labels": labels(job, component),
        "ownerReferences": owner(job),
    })
}

fn security() -> Value {
    json!({
        "runAsNonRoot": true,
        "allowPrivilegeEscalation": false,
        "readOnlyRootFilesystem": true,
        "capabilities": { "drop": ["ALL"] },
        "seccompProfile": { "type": "RuntimeDefault" },
    })
}

/// The token Secret.
pub fn token_secret(job: &JobRef, token: &str) -> Value {
    json!({
        "apiVersion": "v1",
        "kind": "Secret",
        "metadata": meta(job, &format!("{}-token", job.name), "token"),
        "type": "Opaque",
        "stringData": { "token": token },
    })
}

/// The Redis shards: a StatefulSet of `n` and its headless Service.
pub fn shard_objects(job: &JobRef, n: u32, image: &str, images: &ImagePolicy) -> (Value, Value) {
    let name = format!("{}-redis", job.name);
    let sel = json!({ JOB_LABEL: job.name, "app.kubernetes.io/component": "redis" });
    let sts = json!({
        "apiVersion": "apps/v1",
        "kind": "StatefulSet",
        "metadata": meta(job, &name, "redis"),
        "spec": {
            "replicas": n,
            "serviceName": name,
            "podManagementPolicy": "Parallel",
            "selector": { "matchLabels": sel },
            "template": {
                "metadata": { "labels": labels(job, "redis") },
                "spec": {
                    "securityContext": { "runAsNonRoot": true, "runAsUser": 999, "fsGroup": 999 },
                    "containers": [{
                        "name": "redis",
                        "image": image,
                        "args": ["--requirepass", "$(REDIS_PASSWORD)", "--save", "", "--appendonly", "no",
                                 "--maxmemory-policy", "noeviction"],
                        "env": [{ "name": "REDIS_PASSWORD", "valueFrom": { "secretKeyRef": {
                            "name": format!("{}-token", job.name), "key": "token" } } }],
                        "ports": [{ "name": "redis", "containerPort": 6379 }],
                        "readinessProbe": { "tcpSocket": { "port": 6379 }, "periodSeconds": 2 },
                        "securityContext": security(),
                        "volumeMounts": [{ "name": "data", "mountPath": "/data" }],
                    }],
                    "volumes": [{ "name": "data", "emptyDir": {} }],
                },
            },
        },
    });
    let mut sts = sts;
    images.apply(
        &mut sts["spec"]["template"]["spec"],
        &images.redis_pull_policy,
    );
    let svc = json!({
        "apiVersion": "v1",
        "kind": "Service",
        "metadata": meta(job, &name, "redis"),
        "spec": {
            "clusterIP": "None",
            "selector": sel,
            "ports": [{ "name": "redis", "port": 6379 }],
        },
    });
    (sts, svc)
}

/// The shards' NetworkPolicy: Redis answers only the job's own pods (its workers) and
/// the operator's pods (the orchestrator) in the operator's namespace `home` (the job's
/// when unknown) — not pods labelled so elsewhere, which any tenant could create. A
/// password guards the shards too; this keeps other tenants from even connecting.
/// (Only enforced where the cluster's network plugin implements NetworkPolicy.)
pub fn shard_network_policy(job: &JobRef, home: Option<&str>) -> Value {
    let home = home.unwrap_or(&job.namespace);
    json!({
        "apiVersion": "networking.k8s.io/v1",
        "kind": "NetworkPolicy",
        "metadata": meta(job, &format!("{}-redis", job.name), "redis"),
        "spec": {
            "podSelector": { "matchLabels": { JOB_LABEL: job.name, "app.kubernetes.io/component": "redis" } },
            "policyTypes": ["Ingress"],
            "ingress": [{
                "from": [
                    { "podSelector": { "matchLabels": { JOB_LABEL: job.name } } },
                    {
                        "namespaceSelector": { "matchLabels": { "kubernetes.io/metadata.name": home } },
                        "podSelector": { "matchLabels": {
                            "app.kubernetes.io/part-of": "rayfarm",
                            "app.kubernetes.io/component": "operator",
                        } },
                    },
                ],
                "ports": [{ "protocol": "TCP", "port": 6379 }],
            }],
        },
    })
}

/// The Service workers reach the job's orchestrator through (it runs in the operator pod).
/// With `leader`, only the operator pod labelled [`crate::leader::LEADER_LABEL`] (the
/// replica holding the Lease) is selected.
pub fn orchestrator_service(job: &JobRef, port: u16, home: Option<&str>, leader: bool) -> Value {
    let (ns, name) = orchestrator_place(job, home);
    let metadata = if ns == job.namespace {
        meta(job, &name, "orchestrator")
    } else {
        // Owner references cannot cross namespaces: the finalizer's cleanup deletes it.
        let mut l = labels(job, "orchestrator");
        l[JOB_NAMESPACE_LABEL] = json!(job.namespace);
        json!({ "name": name, "namespace": ns, "labels": l })
    };
    let mut selector = json!({ "app.kubernetes.io/part-of": "rayfarm", "app.kubernetes.io/component": "operator" });
    if leader {
        selector[crate::leader::LEADER_LABEL] = json!("true");
    }
    json!({
        "apiVersion": "v1",
        "kind": "Service",
        "metadata": metadata,
        "spec": {
            "selector": selector,
            "ports": [{ "name": "grpc", "port": port, "targetPort": port }],
        },
    })
}

/// Namespace and name of a job's orchestrator Service: `<job>-orchestrator` in the job's
/// namespace when the operator runs there (or its namespace is unknown), else in the
/// operator's namespace `home`, named after both (hashed when too long for a name).
pub fn orchestrator_place(job: &JobRef, home: Option<&str>) -> (String, String) {
    match home {
        Some(h) if h != job.namespace => {
            let mut base = format!("{}-{}", job.namespace, job.name);
            if base.len() > 50 {
                let hash = xxhash_rust::xxh3::xxh3_64(base.as_bytes());
                base.truncate(41);
                base = format!("{}-{:08x}", base.trim_end_matches('-'), hash as u32);
            }
            (h.to_string(), format!("{base}-orchestrator"))
        }
        _ => (job.namespace.clone(), format!("{}-orchestrator", job.name)),
    }
}

/// Seconds a worker pod keeps serving /metrics after its work (within the pod's 30 s
/// termination grace), and a finished job's orchestrator series stay on the operator's:
/// longer than the chart's default scrape interval (15 s), so that the last counts of a
/// job reach Prometheus before they go.
pub const METRICS_LINGER_SECONDS: u64 = 20;

/// The name of the job's worker Deployment.
pub fn workers_name(job: &JobRef) -> String {
    format!("{}-workers", job.name)
}

/// A container's resources: the same requests and limits of CPU and memory, when given.
fn pod_resources(cpu: &Option<String>, memory: &Option<String>) -> Value {
    let mut q = serde_json::Map::new();
    if let Some(c) = cpu {
        q.insert("cpu".into(), json!(c));
    }
    if let Some(m) = memory {
        q.insert("memory".into(), json!(m));
    }
    if q.is_empty() {
        json!({})
    } else {
        json!({ "requests": q.clone(), "limits": q })
    }
}

/// A container's `envFrom` of the storage Secret (the S3 settings), if any.
fn secret_env(secret: &Option<String>) -> Value {
    match secret {
        Some(s) => json!([{ "secretRef": { "name": s } }]),
        None => json!([]),
    }
}

/// The Deployment of the job's workers: identical pods, no service of their own (the
/// orchestrator assigns services, see [`Pool`]).
pub fn worker_deployment(
    job: &JobRef,
    setup: &WorkerSetup,
    pool: &Pool,
    images: &ImagePolicy,
) -> Value {
    let name = workers_name(job);
    let l = labels(job, "worker");
    let resources = pod_resources(&setup.cpu, &setup.memory);
    let mut env = vec![
        json!({ "name": "RAYFARM_ORCHESTRATOR", "value": setup.orchestrator_url }),
        json!({ "name": "RAYFARM_TOKEN", "valueFrom": { "secretKeyRef": { "name": setup.token, "key": "token" } } }),
        json!({ "name": "RAYFARM_METRICS_ADDR", "value": "0.0.0.0:9100" }),
        json!({ "name": "RAYFARM_METRICS_LINGER", "value": METRICS_LINGER_SECONDS.to_string() }),
        json!({ "name": "RAYFARM_WORKER_NAME", "valueFrom": { "fieldRef": { "fieldPath": "metadata.name" } } }),
    ];
    if let Some(m) = &setup.memory {
        env.push(json!({ "name": "RAYFARM_WORKER_MEMORY_QUANTITY", "value": m }));
    }
    let env_from = secret_env(&setup.storage_secret);
    let mut d = json!({
        "apiVersion": "apps/v1",
        "kind": "Deployment",
        "metadata": { "name": name, "namespace": job.namespace, "labels": l.clone(), "ownerReferences": owner(job) },
        "spec": {
            "replicas": pool.replicas,
            "selector": { "matchLabels": { JOB_LABEL: job.name, "app.kubernetes.io/component": "worker" } },
            "template": {
                "metadata": { "labels": l },
                "spec": {
                    "terminationGracePeriodSeconds": 30,
                    "securityContext": { "runAsNonRoot": true },
                    "containers": [{
                        "name": "worker",
                        "image": setup.image,
                        "env": env,
                        "envFrom": env_from,
                        "ports": [{ "name": "metrics", "containerPort": 9100 }],
                        "resources": resources,
                        "securityContext": security(),
                    }],
                },
            },
        },
    });
    images.apply(
        &mut d["spec"]["template"]["spec"],
        &images.worker_pull_policy,
    );
    d
}

/// The Job that prepares a `.pbrt` scene: `rayfarm prepare` in the CLI image, the scene
/// fetched and the BLASes spilled into an `emptyDir` (the root file system is read-only),
/// its last log lines kept as the termination message for the RenderJob's status.
pub fn prepare_job(job: &JobRef, setup: &PrepareSetup, images: &ImagePolicy) -> Value {
    let l = labels(job, "prepare");
    let resources = pod_resources(&setup.cpu, &setup.memory);
    let env_from = secret_env(&setup.storage_secret);
    let mut j = json!({
        "apiVersion": "batch/v1",
        "kind": "Job",
        "metadata": { "name": setup.name, "namespace": job.namespace, "labels": l.clone(), "ownerReferences": owner(job) },
        "spec": {
            "backoffLimit": 1,
            "template": {
                "metadata": { "labels": l },
                "spec": {
                    "restartPolicy": "Never",
                    "securityContext": { "runAsNonRoot": true },
                    "containers": [{
                        "name": "prepare",
                        "image": setup.image,
                        "args": [
                            "prepare", setup.scene, "--out", setup.out,
                            "--treelet-bytes", setup.treelet_bytes.to_string(),
                            "--quiet", "--stats",
                        ],
                        "env": [
                            { "name": "RAYFARM_SPILL_DIR", "value": "/scratch" },
                            { "name": "TMPDIR", "value": "/scratch" },
                        ],
                        "envFrom": env_from,
                        "resources": resources,
                        "securityContext": security(),
                        "terminationMessagePolicy": "FallbackToLogsOnError",
                        "volumeMounts": [{ "name": "scratch", "mountPath": "/scratch" }],
                    }],
                    "volumes": [{ "name": "scratch", "emptyDir": {} }],
                },
            },
        },
    });
    images.apply(&mut j["spec"]["template"]["spec"], &images.cli_pull_policy);
    j
}

impl Kube {
    /// The termination message of the prepare Job's last failed pod (its last log lines).
    async fn prepare_pod_message(&self, job: &JobRef, name: &str) -> Option<String> {
        let lp = ListParams::default().labels(&format!("job-name={name}"));
        let pods = self.api::<Pod>(&job.namespace).list(&lp).await.ok()?;
        pods.items
            .iter()
            .filter_map(|p| p.status.as_ref()?.container_statuses.as_ref())
            .flatten()
            .filter_map(|c| c.state.as_ref()?.terminated.as_ref()?.message.clone())
            .map(|m| m.trim().lines().last().unwrap_or_default().to_string())
            .next_back()
    }
}

async fn apply<K>(api: &Api<K>, name: &str, obj: &Value) -> Result<(), PlatformError>
where
    K: Clone + serde::de::DeserializeOwned + std::fmt::Debug,
{
    api.patch(
        name,
        &PatchParams::apply(MANAGER).force(),
        &Patch::Apply(obj),
    )
    .await
    .map(|_| ())
    .map_err(kerr)
}

fn secret_lookup(s: &Secret) -> impl Fn(&str) -> Option<String> + '_ {
    move |k: &str| {
        s.data
            .as_ref()
            .and_then(|d| d.get(k))
            .and_then(|v| String::from_utf8(v.0.clone()).ok())
            .or_else(|| s.string_data.as_ref().and_then(|d| d.get(k).cloned()))
    }
}

impl Kube {
    /// Opens stores with the S3 settings of `secret` in `ns`.
    async fn opener(
        &self,
        ns: &str,
        secret: Option<&str>,
    ) -> Result<Box<super::blobs::Opener>, PlatformError> {
        let cfg = self.s3_config(ns, secret).await?;
        Ok(Box::new(move |u| rayfarm_store::open_store_with(u, &cfg)))
    }

    async fn s3_config(
        &self,
        ns: &str,
        secret: Option<&str>,
    ) -> Result<rayfarm_store::S3Config, PlatformError> {
        match secret {
            None => Ok(rayfarm_store::S3Config::from_env()),
            Some(name) => {
                let s: Secret = self.api::<Secret>(ns).get(name).await.map_err(|e| {
                    PlatformError::Kube(format!("reading the storage Secret {name}: {e}"))
                })?;
                Ok(rayfarm_store::S3Config::from_lookup(secret_lookup(&s)))
            }
        }
    }
}

#[tonic::async_trait]
impl Platform for Kube {
    async fn ensure_token(&self, job: &JobRef) -> Result<String, PlatformError> {
        let api = self.api::<Secret>(&job.namespace);
        let name = format!("{}-token", job.name);
        if let Some(s) = api.get_opt(&name).await.map_err(kerr)?
            && let Some(t) = secret_lookup(&s)("token")
        {
            return Ok(t);
        }
        let token = format!(
            "{:016x}{:016x}",
            rand::random::<u64>(),
            rand::random::<u64>()
        );
        apply(&api, &name, &token_secret(job, &token)).await?;
        Ok(token)
    }

    async fn ensure_shards(
        &self,
        job: &JobRef,
        n: u32,
        password: &str,
        image: &str,
    ) -> Result<Option<Vec<String>>, PlatformError> {
        let (sts, svc) = shard_objects(job, n, image, &self.images);
        let name = format!("{}-redis", job.name);
        apply(&self.api::<Service>(&job.namespace), &name, &svc).await?;
        apply(
            &self.api::<NetworkPolicy>(&job.namespace),
            &name,
            &shard_network_policy(job, self.home.as_deref()),
        )
        .await?;
        let api = self.api::<StatefulSet>(&job.namespace);
        apply(&api, &name, &sts).await?;
        let cur = api.get(&name).await.map_err(kerr)?;
        let ready = cur
            .status
            .as_ref()
            .and_then(|s| s.ready_replicas)
            .unwrap_or(0);
        if ready < n as i32 {
            return Ok(None);
        }
        Ok(Some(
            (0..n)
                .map(|i| {
                    format!(
                        "redis://:{password}@{name}-{i}.{name}.{}.svc:6379/",
                        job.namespace
                    )
                })
                .collect(),
        ))
    }

    async fn expose_orchestrator(&self, job: &JobRef, port: u16) -> Result<String, PlatformError> {
        let home = self.home.as_deref();
        let (ns, name) = orchestrator_place(job, home);
        apply(
            &self.api::<Service>(&ns),
            &name,
            &orchestrator_service(job, port, home, self.leader),
        )
        .await?;
        Ok(format!("http://{name}.{ns}.svc:{port}"))
    }

    async fn scale_workers(
        &self,
        job: &JobRef,
        setup: &WorkerSetup,
        pool: &Pool,
    ) -> Result<(), PlatformError> {
        let api = self.api::<Deployment>(&job.namespace);
        let mut setup = setup.clone();
        setup.token = format!("{}-token", job.name);
        let d = worker_deployment(job, &setup, pool, &self.images);
        apply(&api, &workers_name(job), &d).await
    }

    async fn worker_failures(&self, job: &JobRef) -> Result<Vec<WorkerFailure>, PlatformError> {
        let is_worker = |p: &Pod| {
            let l = p.labels();
            p.namespace().as_deref() == Some(job.namespace.as_str())
                && l.get(JOB_LABEL) == Some(&job.name)
                && l.get("app.kubernetes.io/component").map(String::as_str) == Some("worker")
        };
        let pods: Vec<Pod> = match &self.caches {
            Some(c) => c
                .pods
                .iter()
                .flat_map(|s| s.state())
                .filter(|p| is_worker(p))
                .map(|p| (*p).clone())
                .collect(),
            None => {
                self.api::<Pod>(&job.namespace)
                    .list(&ListParams::default().labels(&format!(
                        "{JOB_LABEL}={},app.kubernetes.io/component=worker",
                        job.name
                    )))
                    .await
                    .map_err(kerr)?
                    .items
            }
        };
        let mut out = Vec::new();
        let mut seen = self
            .restarts
            .lock()
            .map_err(|_| PlatformError::Kube("lock".into()))?;
        for p in pods {
            let name = p.name_any();
            let st = p.status.as_ref();
            let restarts: i32 = st
                .and_then(|s| s.container_statuses.as_ref())
                .map_or(0, |cs| cs.iter().map(|c| c.restart_count).sum());
            let failed = st.and_then(|s| s.phase.as_deref()) == Some("Failed");
            let before = seen
                .insert(name.clone(), restarts + failed as i32)
                .unwrap_or(0);
            if restarts + failed as i32 > before {
                out.push(WorkerFailure {
                    what: format!("worker pod {name} failed (restarts: {restarts})"),
                    worker: name,
                });
            }
        }
        Ok(out)
    }

    async fn read_manifest(
        &self,
        job: &JobRef,
        scene: &str,
        secret: Option<&str>,
    ) -> Result<(String, Vec<u8>), PlatformError> {
        let open = self.opener(&job.namespace, secret).await?;
        super::blobs::read_manifest(scene, open).await
    }

    async fn scene_inputs(
        &self,
        job: &JobRef,
        scene: &str,
        secret: Option<&str>,
    ) -> Result<Vec<rayfarm_store::Listed>, PlatformError> {
        let open = self.opener(&job.namespace, secret).await?;
        super::blobs::scene_inputs(scene, open).await
    }

    async fn prepare_scene(
        &self,
        job: &JobRef,
        setup: &PrepareSetup,
    ) -> Result<PrepareState, PlatformError> {
        let api = self.api::<K8sJob>(&job.namespace);
        let Some(j) = api.get_opt(&setup.name).await.map_err(kerr)? else {
            apply(&api, &setup.name, &prepare_job(job, setup, &self.images)).await?;
            return Ok(PrepareState::Running(format!(
                "preparing {} with the Job {}",
                setup.scene, setup.name
            )));
        };
        let status = j.status.unwrap_or_default();
        if status.succeeded.unwrap_or(0) > 0 {
            return Ok(PrepareState::Succeeded);
        }
        let failed = status
            .conditions
            .unwrap_or_default()
            .into_iter()
            .find(|c| c.type_ == "Failed" && c.status == "True");
        if let Some(c) = failed {
            let last = self.prepare_pod_message(job, &setup.name).await;
            return Ok(PrepareState::Failed(format!(
                "the prepare Job {} failed ({}{}){}",
                setup.name,
                c.reason.unwrap_or_default(),
                c.message.map(|m| format!(": {m}")).unwrap_or_default(),
                last.map(|m| format!("; its pod said: {m}"))
                    .unwrap_or_default(),
            )));
        }
        let since = status
            .start_time
            .map(|t| format!(" since {}", t.0))
            .unwrap_or_default();
        Ok(PrepareState::Running(format!(
            "preparing {} with the Job {} ({} pod(s) running{since}, {} failed)",
            setup.scene,
            setup.name,
            status.active.unwrap_or(0),
            status.failed.unwrap_or(0)
        )))
    }

    async fn write_output(
        &self,
        job: &JobRef,
        output: &str,
        secret: Option<&str>,
        files: Arc<OutputFiles>,
    ) -> Result<String, PlatformError> {
        let open = self.opener(&job.namespace, secret).await?;
        super::blobs::write_output(output, files, open).await
    }

    fn pool_missing(&self, job: &JobRef, pool: &Pool) -> bool {
        let Some(c) = &self.caches else {
            return false;
        };
        let r = kube::runtime::reflector::ObjectRef::<Deployment>::new(&workers_name(job))
            .within(&job.namespace);
        pool.replicas > 0 && c.deployments.iter().all(|s| s.get(&r).is_none())
    }

    async fn cleanup(&self, job: &JobRef) -> Result<(), PlatformError> {
        let ns = &job.namespace;
        let lp = ListParams::default().labels(&format!("{JOB_LABEL}={}", job.name));
        let dp = DeleteParams::background();
        self.api::<Deployment>(ns)
            .delete_collection(&dp, &lp)
            .await
            .map_err(kerr)?;
        self.api::<StatefulSet>(ns)
            .delete_collection(&dp, &lp)
            .await
            .map_err(kerr)?;
        self.api::<NetworkPolicy>(ns)
            .delete_collection(&dp, &lp)
            .await
            .map_err(kerr)?;
        self.api::<K8sJob>(ns)
            .delete_collection(&dp, &lp)
            .await
            .map_err(kerr)?;
        let orchestrator = orchestrator_place(job, self.home.as_deref());
        for (ns, name) in [(ns.clone(), format!("{}-redis", job.name)), orchestrator] {
            match self.api::<Service>(&ns).delete(&name, &dp).await {
                Ok(_) => {}
                Err(kube::Error::Api(e)) if e.code == 404 => {}
                Err(e) => return Err(kerr(e)),
            }
        }
        Ok(())
    }

    async fn patch_status(
        &self,
        job: &JobRef,
        status: &RenderJobStatus,
    ) -> Result<(), PlatformError> {
        let api: Api<RenderJob> = self.api(&job.namespace);
        let body = json!({
            "apiVersion": "rayfarm.dev/v1alpha1",
            "kind": "RenderJob",
            "status": status,
        });
        api.patch_status(
            &job.name,
            &PatchParams::apply(MANAGER).force(),
            &Patch::Apply(&body),
        )
        .await
        .map(|_| ())
        .map_err(kerr)
    }

    async fn add_finalizer(&self, rj: &RenderJob) -> Result<bool, PlatformError> {
        if rj.finalizers().iter().any(|f| f == FINALIZER) {
            return Ok(false);
        }
        let job = JobRef::of(rj);
        let api: Api<RenderJob> = self.api(&job.namespace);
        let mut f: Vec<String> = rj.finalizers().to_vec();
        f.push(FINALIZER.into());
        let patch = json!({ "metadata": { "finalizers": f } });
        api.patch(&job.name, &PatchParams::default(), &Patch::Merge(&patch))
            .await
            .map_err(kerr)?;
        Ok(true)
    }

    async fn remove_finalizer(&self, rj: &RenderJob) -> Result<(), PlatformError> {
        let job = JobRef::of(rj);
        let api: Api<RenderJob> = self.api(&job.namespace);
        let f: Vec<String> = rj
            .finalizers()
            .iter()
            .filter(|f| *f != FINALIZER)
            .cloned()
            .collect();
        let patch = json!({ "metadata": { "finalizers": f } });
        match api
            .patch(&job.name, &PatchParams::default(), &Patch::Merge(&patch))
            .await
        {
            Ok(_) => Ok(()),
            Err(kube::Error::Api(e)) if e.code == 404 => Ok(()),
            Err(e) => Err(kerr(e)),
        }
    }

    async fn event(&self, job: &JobRef, warning: bool, reason: &str, message: &str) {
        self.publish(job, None, warning, reason, message).await
    }

    async fn worker_event(
        &self,
        job: &JobRef,
        worker: &str,
        warning: bool,
        reason: &str,
        message: &str,
    ) {
        let pod = object_ref("v1", "Pod", worker, &job.namespace, None);
        self.publish(job, Some(pod), warning, reason, message).await
    }
}

impl Kube {
    /// An Event regarding the job's RenderJob, `related` to one of its pods if given.
    async fn publish(
        &self,
        job: &JobRef,
        related: Option<ObjectReference>,
        warning: bool,
        reason: &str,
        message: &str,
    ) {
        let reference = object_ref(
            "rayfarm.dev/v1alpha1",
            "RenderJob",
            &job.name,
            &job.namespace,
            Some(&job.uid),
        );
        let ev = Event {
            type_: if warning {
                EventType::Warning
            } else {
                EventType::Normal
            },
            reason: reason.into(),
            note: Some(event_note(message)),
            action: "Reconcile".into(),
            secondary: related,
        };
        if let Err(e) = self.recorder.publish(&ev, &reference).await {
            tracing::warn!(job = %job.name, error = %e, "cannot publish an event");
        }
    }
}

/// A reference to an object for an Event (`regarding` or `related`).
fn object_ref(
    api_version: &str,
    kind: &str,
    name: &str,
    namespace: &str,
    uid: Option<&str>,
) -> ObjectReference {
    ObjectReference {
        api_version: Some(api_version.into()),
        kind: Some(kind.into()),
        name: Some(name.into()),
        namespace: Some(namespace.into()),
        uid: uid.map(Into::into),
        ..Default::default()
    }
}

/// The Events API takes notes of at most 1024 *bytes*: longer messages are cut at a
/// character boundary, with an ellipsis.
pub fn event_note(message: &str) -> String {
    const MAX: usize = 1024;
    if message.len() <= MAX {
        return message.to_string();
    }
    let mut end = MAX - '…'.len_utf8();
    while !message.is_char_boundary(end) {
        end -= 1;
    }
    format!("{}…", &message[..end])
}

/// Labels as a map (tests).
pub fn label_map(v: &Value) -> BTreeMap<String, String> {
    v.as_object()
        .map(|m| {
            m.iter()
                .map(|(k, v)| (k.clone(), v.as_str().unwrap_or_default().to_string()))
                .collect()
        })
        .unwrap_or_default()
}
