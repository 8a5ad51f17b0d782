//! The reconciler against a mocked Kubernetes API (`tower-test`): every request it makes
//! is recorded (method, path, body) and answered by a small in-memory API server, and
//! each test asserts the requests of one lifecycle step. The orchestrator is scripted.

use http::{Request, Response, StatusCode};
use kube::Client;
use kube::client::Body;
use rayfarm_operator::crd::{RenderJob, RenderJobSpec};
use rayfarm_operator::platform::kubernetes::Kube;
use rayfarm_operator::platform::{JobRuntime, Orchestrators, PlatformError};
use rayfarm_operator::reconcile::{Ctx, FINALIZER, Next, OperatorConfig, reconcile};
use rayfarm_orchestrator::grpc::Departure;
use rayfarm_orchestrator::plan::{JobPlan, JobResult, PhaseResult, Preview, Progress};
use rayfarm_render::distributed::allocate::Allocation;
use rayfarm_render::distributed::forecast::{Forecast, Plan, ProfileFigures, Runtime};
use rayfarm_render::distributed::job::RunStats;
use rayfarm_render::distributed::scheduler::BagScheduler;
use rayfarm_render::distributed::service::Service;
use serde_json::{Value, json};
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

/// One request the reconciler made.
#[derive(Clone, Debug)]
struct Req {
    method: String,
    path: String,
    query: String,
    body: Value,
}

/// What the fake API server holds and answers.
#[derive(Default)]
struct World {
    objects: HashMap<String, Value>,
    pods: Vec<Value>,
    log: Vec<Req>,
    /// Ready replicas reported for StatefulSets.
    ready: bool,
    /// Requests ("METHOD path") answered once with a 500, as an API server under load.
    fail_once: Vec<String>,
    /// The request with this index (counted from 0) is answered with this status code.
    fail_nth: Option<(usize, u16)>,
    /// Requests answered so far.
    served: usize,
}

fn object_path(path: &str) -> String {
    path.trim_end_matches("/status").to_string()
}

async fn serve(
    mut handle: tower_test::mock::Handle<Request<Body>, Response<Body>>,
    w: Arc<Mutex<World>>,
) {
    while let Some((req, send)) = handle.next_request().await {
        let method = req.method().to_string();
        let path = req.uri().path().to_string();
        let query = req.uri().query().unwrap_or_default().to_string();
        let bytes = req.into_body().collect_bytes().await.unwrap_or_default();
        let body: Value = serde_json::from_slice(&bytes).unwrap_or(Value::Null);
        let mut world = w.lock().unwrap();
        world.log.push(Req {
            method: method.clone(),
            path: path.clone(),
            query,
            body: body.clone(),
        });
        let key = object_path(&path);
        let call = format!("{method} {path}");
        let nth = world.served;
        world.served += 1;
        let (status, out) = match method.as_str() {
            _ if world.fail_nth.is_some_and(|(n, _)| n == nth) => {
                let code = world.fail_nth.map_or(500, |f| f.1);
                let reason = match code {
                    409 => "Conflict",
                    429 => "TooManyRequests",
                    504 => "Timeout",
                    _ => "InternalError",
                };
                (
                    StatusCode::from_u16(code).unwrap(),
                    json!({"kind": "Status", "apiVersion": "v1", "status": "Failure", "reason": reason, "code": code, "message": format!("injected {code} for request {nth} ({call})")}),
                )
            }
            _ if world.fail_once.contains(&call) => {
                world.fail_once.retain(|c| *c != call);
                (
                    StatusCode::INTERNAL_SERVER_ERROR,
                    json!({"kind": "Status", "apiVersion": "v1", "status": "Failure", "reason": "InternalError", "code": 500, "message": "etcdserver: request timed out"}),
                )
            }
            "GET" if path.ends_with("/pods") => (
                StatusCode::OK,
                json!({"apiVersion": "v1", "kind": "PodList", "metadata": {}, "items": world.pods}),
            ),
            "GET" => match world.objects.get(&key) {
                Some(o) => {
                    let mut o = o.clone();
                    if path.contains("/statefulsets/") && world.ready {
                        let n = o["spec"]["replicas"].clone();
                        o["status"] = json!({"replicas": n, "readyReplicas": n});
                    }
                    (StatusCode::OK, o)
                }
                None => (
                    StatusCode::NOT_FOUND,
                    json!({"kind": "Status", "apiVersion": "v1", "status": "Failure", "reason": "NotFound", "code": 404, "message": "not found"}),
                ),
            },
            "PATCH" => {
                let mut o = world
                    .objects
                    .get(&key)
                    .cloned()
                    .unwrap_or_else(|| body.clone());
                merge(&mut o, &body);
                if o.get("metadata").is_none() {
                    o["metadata"] = json!({});
                }
                o["metadata"]["name"] = json!(key.rsplit('/').next().unwrap_or_default());
                world.objects.insert(key, o.clone());
                (StatusCode::OK, o)
            }
            "POST" => {
                let mut o = body.clone();
                o["metadata"]["name"].as_str().is_none().then(|| {
                    o["metadata"]["name"] = json!("generated");
                });
                (StatusCode::CREATED, o)
            }
            "DELETE" => {
                world.objects.retain(|k, _| !k.starts_with(&key));
                (
                    StatusCode::OK,
                    json!({"kind": "Status", "apiVersion": "v1", "status": "Success", "metadata": {}}),
                )
            }
            _ => (StatusCode::METHOD_NOT_ALLOWED, json!({})),
        };
        drop(world);
        let resp = Response::builder()
            .status(status)
            .header("content-type", "application/json")
            .body(Body::from(serde_json::to_vec(&out).unwrap()))
            .unwrap();
        send.send_response(resp);
    }
}

fn merge(a: &mut Value, b: &Value) {
    match (a, b) {
        (Value::Object(a), Value::Object(b)) => {
            for (k, v) in b {
                merge(a.entry(k.clone()).or_insert(Value::Null), v);
            }
        }
        (a, b) => *a = b.clone(),
    }
}

/// The scripted orchestrator.
#[derive(Default)]
struct Script {
    progress: Mutex<Option<Progress>>,
    allocation: Mutex<Option<Allocation>>,
    result: Mutex<Option<JobResult>>,
    forecast: Mutex<Option<Plan>>,
    preview: Mutex<Option<Preview>>,
    plans: Mutex<Vec<JobPlan>>,
    stopped: Mutex<Vec<String>>,
    /// The workers gone so far.
    gone: Mutex<Vec<Departure>>,
}

struct Fake(Arc<Script>);

impl JobRuntime for Fake {
    fn progress(&self) -> Progress {
        self.0.progress.lock().unwrap().clone().unwrap_or(Progress {
            phase: "profiling".into(),
            paths_done: 0,
            paths_total: 100,
            workers: 0,
            deaths: 0,
            error: None,
        })
    }
    fn allocation(&self) -> Option<Allocation> {
        self.0.allocation.lock().unwrap().clone()
    }
    fn take_result(&self) -> Option<JobResult> {
        self.0.result.lock().unwrap().take()
    }
    fn forecast(&self) -> Option<Plan> {
        self.0.forecast.lock().unwrap().clone()
    }
    fn preview(&self) -> Option<Preview> {
        self.0.preview.lock().unwrap().clone()
    }
    fn stop(&self, why: &str) {
        self.0.stopped.lock().unwrap().push(why.into());
    }
    fn departures(&self, seen: usize) -> Vec<Departure> {
        self.0
            .gone
            .lock()
            .unwrap()
            .iter()
            .skip(seen)
            .cloned()
            .collect()
    }
}

struct FakeOrchestrators(Arc<Script>);

#[tonic::async_trait]
impl Orchestrators for FakeOrchestrators {
    async fn start(
        &self,
        plan: JobPlan,
        _port: u16,
    ) -> Result<(Box<dyn JobRuntime>, u16), PlatformError> {
        self.0.plans.lock().unwrap().push(plan);
        Ok((Box::new(Fake(self.0.clone())), 50051))
    }
}

struct Env {
    ctx: Ctx<Kube, FakeOrchestrators>,
    world: Arc<Mutex<World>>,
    script: Arc<Script>,
    scene: PathBuf,
    out: PathBuf,
}

fn tmpdir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!(
        "rayfarm-rec-{tag}-{}-{:x}",
        std::process::id(),
        rand::random::<u64>()
    ));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The bundled Cornell box prepared into a directory (one treelet: trace[0] and accum).
fn prepared_scene() -> PathBuf {
    use rayfarm_store::BlobStore;
    let path =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../examples/cornell-glass/scene.pbrt");
    let mut diag = rayfarm_render::diag::Diagnostics::default();
    let ov = rayfarm_render::builder::Overrides {
        spp: Some(1),
        resolution: Some(glam::UVec2::new(16, 16)),
        max_depth: Some(2),
        seed: None,
    };
    let (scene, _) = rayfarm_render::builder::load_scene(&path, &ov, &mut diag).unwrap();
    let dir = tmpdir("scene");
    let store = rayfarm_store::LocalStore::new(&dir);
    let m = rayfarm_render::prepared::prepare(
        &scene,
        "cornell",
        &rayfarm_render::prepared::PrepareOptions {
            treelet_bytes: 1 << 30,
        },
        &mut |n, d| store.put(n, d).map_err(Into::into),
    )
    .unwrap();
    store
        .put("manifest.json", &serde_json::to_vec(&m).unwrap())
        .unwrap();
    dir
}

fn env() -> Env {
    env_with_home(None)
}

/// An operator running in namespace `home` (None: unknown, as outside a pod).
fn env_with_home(home: Option<&str>) -> Env {
    env_with(
        |k| k.with_home(home.map(String::from)),
        OperatorConfig {
            // Every reconcile writes the progress (the throttle has its own test).
            status_every: std::time::Duration::ZERO,
            ..OperatorConfig::default()
        },
    )
}

/// An operator whose platform `platform` adjusts, with `config`.
fn env_with(platform: impl FnOnce(Kube) -> Kube, config: OperatorConfig) -> Env {
    let (svc, handle) = tower_test::mock::pair::<Request<Body>, Response<Body>>();
    let world = Arc::new(Mutex::new(World {
        ready: true,
        ..Default::default()
    }));
    tokio::spawn(serve(handle, world.clone()));
    let client = Client::new(svc, "default");
    let script = Arc::new(Script::default());
    Env {
        ctx: Ctx::new(
            platform(Kube::new(client, "rayfarm-operator")),
            FakeOrchestrators(script.clone()),
            config,
        ),
        world,
        script,
        scene: prepared_scene(),
        out: tmpdir("out"),
    }
}

fn job(e: &Env, spec: Value) -> RenderJob {
    let mut base = json!({
        "scene": e.scene.display().to_string(),
        "output": e.out.display().to_string(),
        "workers": 4,
        "rayQueue": {"workersPerShard": 2},
        "resolution": {"width": 16, "height": 16},
    });
    merge(&mut base, &spec);
    let spec: RenderJobSpec = serde_json::from_value(base).unwrap();
    let mut rj = RenderJob::new("gallery", spec);
    rj.metadata.namespace = Some("renders".into());
    rj.metadata.uid = Some("uid-1".into());
    rj.metadata.generation = Some(3);
    rj.metadata.finalizers = Some(vec![FINALIZER.into()]);
    // The API server holds the object the reconciler patches.
    e.world
        .lock()
        .unwrap()
        .objects
        .insert(RJ.to_string(), serde_json::to_value(&rj).unwrap());
    rj
}

fn take_log(e: &Env) -> Vec<Req> {
    std::mem::take(&mut e.world.lock().unwrap().log)
}

fn calls(log: &[Req]) -> Vec<String> {
    log.iter()
        .map(|r| format!("{} {}", r.method, r.path))
        .collect()
}

fn status_of(e: &Env) -> Value {
    e.world
        .lock()
        .unwrap()
        .objects
        .get("/apis/rayfarm.dev/v1alpha1/namespaces/renders/renderjobs/gallery")
        .map(|o| o["status"].clone())
        .unwrap_or(Value::Null)
}

fn with_status(e: &Env, mut rj: RenderJob) -> RenderJob {
    let st = status_of(e);
    if !st.is_null() {
        rj.status = Some(serde_json::from_value(st).unwrap());
    }
    rj
}

const NS: &str = "/api/v1/namespaces/renders";
const APPS: &str = "/apis/apps/v1/namespaces/renders";
const RJ: &str = "/apis/rayfarm.dev/v1alpha1/namespaces/renders/renderjobs/gallery";
const EVENTS: &str = "/apis/events.k8s.io/v1/namespaces/renders/events";
const NETPOL: &str = "/apis/networking.k8s.io/v1/namespaces/renders/networkpolicies";
const JOBS: &str = "/apis/batch/v1/namespaces/renders/jobs";

/// The calls that remove a job's workers, shards and orchestrator Service, in order.
fn cleanup() -> Vec<String> {
    vec![
        format!("DELETE {APPS}/deployments"),
        format!("DELETE {APPS}/statefulsets"),
        format!("DELETE {NETPOL}"),
        format!("DELETE {JOBS}"),
        format!("DELETE {NS}/services/gallery-redis"),
        format!("DELETE {NS}/services/gallery-orchestrator"),
    ]
}

/// First reconcile: shards, orchestrator Service, the worker Deployment with the whole
/// budget (`workers: 4`) and no service of its own, status Profiling.
async fn start(e: &Env) -> RenderJob {
    start_with(e, json!({})).await
}

/// [`start`] for a job with more of a spec.
async fn start_with(e: &Env, spec: Value) -> RenderJob {
    let rj = job(e, spec);
    let next = reconcile(&rj, &e.ctx).await.unwrap();
    assert_eq!(next, Next::Requeue(OperatorConfig::default().poll));
    let log = take_log(e);
    assert_eq!(
        calls(&log),
        vec![
            format!("PATCH {RJ}/status"),
            format!("POST {EVENTS}"),
            format!("GET {NS}/secrets/gallery-token"),
            format!("PATCH {NS}/secrets/gallery-token"),
            format!("PATCH {NS}/services/gallery-redis"),
            format!("PATCH {NETPOL}/gallery-redis"),
            format!("PATCH {APPS}/statefulsets/gallery-redis"),
            format!("GET {APPS}/statefulsets/gallery-redis"),
            format!("PATCH {NS}/services/gallery-orchestrator"),
            format!("PATCH {APPS}/deployments/gallery-workers"),
            format!("PATCH {RJ}/status"),
            format!("POST {EVENTS}"),
        ]
    );
    assert_eq!(log[0].body["status"]["phase"], "Pending");
    assert!(
        log[3].query.contains("fieldManager=rayfarm-operator"),
        "{}",
        log[3].query
    );
    assert!(log[3].query.contains("force=true"));
    // Two shards for 4 workers at 2 per shard, owned by the RenderJob, password from the token.
    let sts = &log[6].body;
    // The shards answer only the job's pods and the operator.
    let np = &log[5].body;
    assert_eq!(
        np["spec"]["podSelector"]["matchLabels"]["rayfarm.dev/job"],
        "gallery"
    );
    assert_eq!(
        np["spec"]["ingress"][0]["from"][0]["podSelector"]["matchLabels"]["rayfarm.dev/job"],
        "gallery"
    );
    assert_eq!(np["metadata"]["ownerReferences"][0]["uid"], "uid-1");
    // The operator's pods only in its own namespace (unknown here: the job's).
    assert_eq!(
        np["spec"]["ingress"][0]["from"][1]["namespaceSelector"]["matchLabels"]["kubernetes.io/metadata.name"],
        "renders"
    );
    assert_eq!(sts["spec"]["replicas"], 2);
    assert_eq!(sts["metadata"]["ownerReferences"][0]["kind"], "RenderJob");
    assert_eq!(sts["metadata"]["ownerReferences"][0]["uid"], "uid-1");
    assert_eq!(log[4].body["spec"]["clusterIP"], "None");
    assert_eq!(log[8].body["spec"]["ports"][0]["port"], 50051);
    {
        let d = &log[9].body;
        assert_eq!(d["spec"]["replicas"], 4);
        assert_eq!(
            d["spec"]["selector"]["matchLabels"]["app.kubernetes.io/component"],
            "worker"
        );
        let env = d["spec"]["template"]["spec"]["containers"][0]["env"]
            .as_array()
            .unwrap();
        let get = |n: &str| env.iter().find(|v| v["name"] == n).cloned().unwrap();
        assert_eq!(
            get("RAYFARM_ORCHESTRATOR")["value"],
            "http://gallery-orchestrator.renders.svc:50051"
        );
        assert_eq!(
            get("RAYFARM_TOKEN")["valueFrom"]["secretKeyRef"]["name"],
            "gallery-token"
        );
        assert_eq!(
            d["spec"]["template"]["spec"]["containers"][0]["securityContext"]["readOnlyRootFilesystem"],
            true
        );
    }
    // The orchestrator gives each pod its services.
    assert!(
        log[9].body["spec"]["template"]["spec"]["containers"][0]["env"]
            .as_array()
            .unwrap()
            .iter()
            .all(|v| v["name"] != "RAYFARM_SERVICES")
    );
    let st = &log[10].body["status"];
    assert_eq!(st["phase"], "Profiling");
    assert_eq!(st["observedGeneration"], 3);
    let cond = st["conditions"].as_array().unwrap();
    assert!(
        cond.iter()
            .any(|c| c["type"] == "Progressing" && c["status"] == "True")
    );
    assert_eq!(log[11].body["reason"], "Profiling");
    // The orchestrator got the shards (with the token as password) and the budget.
    let plan = e.script.plans.lock().unwrap()[0].clone();
    assert_eq!(plan.workers, 4);
    assert_eq!(plan.shards.len(), 2);
    assert!(plan.shards[0].starts_with("redis://:"));
    assert!(plan.shards[0].ends_with("@gallery-redis-0.gallery-redis.renders.svc:6379/"));
    assert!(!plan.adopt);
    with_status(e, rj)
}

fn allocation() -> Allocation {
    Allocation {
        workers: vec![
            vec![Service::Trace(0)],
            vec![Service::Trace(0)],
            vec![Service::Trace(0)],
            vec![Service::Accum],
        ],
        per_service: vec![(Service::Trace(0), 3), (Service::Accum, 1)],
        work: vec![(Service::Trace(0), 3.0), (Service::Accum, 1.0)],
    }
}

fn progress(phase: &str, done: u64) -> Progress {
    Progress {
        phase: phase.into(),
        paths_done: done,
        paths_total: 1000,
        workers: 4,
        deaths: 0,
        error: None,
    }
}

async fn to_rendering(e: &Env, rj: RenderJob) -> RenderJob {
    *e.script.progress.lock().unwrap() = Some(progress("rendering", 100));
    *e.script.allocation.lock().unwrap() = Some(allocation());
    reconcile(&rj, &e.ctx).await.unwrap();
    let log = take_log(e);
    assert_eq!(
        calls(&log),
        vec![
            format!("GET {NS}/pods"),
            format!("PATCH {RJ}/status"),
            format!("POST {EVENTS}"),
        ]
    );
    assert!(
        log[0]
            .query
            .contains("labelSelector=rayfarm.dev%2Fjob%3Dgallery"),
        "{}",
        log[0].query
    );
    // The same pods render: the Deployment is not touched.
    let st = &log[1].body["status"];
    assert_eq!(st["phase"], "Rendering");
    assert_eq!(st["allocation"]["perService"]["trace[0]"], 3);
    assert_eq!(st["progress"]["pathsDone"], 100);
    assert_eq!(st["progress"]["percent"], "10%");
    with_status(e, rj)
}

#[tokio::test]
async fn first_reconcile_creates_shards_and_the_worker_pool() {
    let e = env();
    start(&e).await;
}

#[tokio::test]
async fn a_missing_finalizer_is_added_first() {
    let e = env();
    let mut rj = job(&e, json!({}));
    rj.metadata.finalizers = None;
    assert_eq!(
        reconcile(&rj, &e.ctx).await.unwrap(),
        Next::Requeue(std::time::Duration::ZERO)
    );
    let log = take_log(&e);
    assert_eq!(calls(&log), vec![format!("PATCH {RJ}")]);
    assert_eq!(log[0].body["metadata"]["finalizers"][0], FINALIZER);
}

#[tokio::test]
async fn profiling_done_records_the_allocation_and_keeps_the_same_workers() {
    let e = env();
    let rj = start(&e).await;
    to_rendering(&e, rj).await;
}

#[tokio::test]
async fn render_done_writes_the_output_succeeds_and_cleans_up() {
    let e = env();
    let rj = start(&e).await;
    let rj = to_rendering(&e, rj).await;
    let img = rayfarm_render::render::Image {
        width: 2,
        height: 1,
        rgb: vec![0.25, 0.5, 1.0, 2.0, 0.0, 0.125],
    };
    let m = e.script.plans.lock().unwrap()[0].manifest.clone();
    // What the two phases measured (the figures the dashboards integrate to).
    let phase = |paths, seconds, sent, received, closest, shadow, transfers| {
        let mut run = RunStats::from_reports(&m, seconds, Vec::new(), BagScheduler::new(1).stats());
        run.paths = paths;
        run.ray_transfers = transfers;
        run.bytes_compressed = sent;
        run.orchestrator.total.bytes = received;
        run.closest_rays = closest;
        run.shadow_rays = shadow;
        PhaseResult { run, deaths: 0 }
    };
    *e.script.result.lock().unwrap() = Some(JobResult {
        image: img,
        sample_counts: vec![1, 1],
        spp: 1,
        stopped: None,
        error: None,
        allocation: allocation(),
        profile: Some((phase(600, 0.5, 1000, 1100, 900, 300, 70), Vec::new())),
        render: phase(256_000, 12.25, 40_000, 42_000, 500_000, 200_000, 31_000),
        events: Vec::new(),
    });
    *e.script.progress.lock().unwrap() = Some(progress("succeeded", 1000));
    assert_eq!(reconcile(&rj, &e.ctx).await.unwrap(), Next::AwaitChange);
    let log = take_log(&e);
    assert_eq!(
        calls(&log),
        [
            vec![format!("GET {NS}/pods"), format!("POST {EVENTS}")],
            cleanup(),
            vec![format!("PATCH {RJ}/status"), format!("POST {EVENTS}")],
        ]
        .concat()
    );
    // The job's own totals, summed over both phases, before the job is Succeeded.
    let rendered = &log[1].body;
    assert_eq!(rendered["type"], "Normal");
    assert_eq!(rendered["reason"], "Rendered");
    assert_eq!(
        rendered["note"],
        "paths=256600 seconds=12.75 bytesSent=41000 bytesReceived=43100 rays=701200 \
         rayTransfers=31070 phases=profiling+render"
    );
    assert_eq!(rendered["regarding"]["kind"], "RenderJob");
    assert_eq!(rendered["regarding"]["name"], "gallery");
    assert_eq!(log[9].body["reason"], "Succeeded");
    assert!(
        log[2]
            .query
            .contains("labelSelector=rayfarm.dev%2Fjob%3Dgallery")
    );
    let st = &log[8].body["status"];
    assert_eq!(st["phase"], "Succeeded");
    let url = st["outputUrl"].as_str().unwrap();
    assert!(url.ends_with("/gallery.exr"), "{url}");
    assert!(st["completionTime"].is_string());
    let exr = rayfarm_render::imageio::read_image(
        &e.out.join("gallery.exr"),
        rayfarm_render::imageio::ColorEncoding::Linear,
    )
    .unwrap();
    assert_eq!(exr.pixels, vec![0.25, 0.5, 1.0, 2.0, 0.0, 0.125]);
    assert!(e.out.join("gallery.png").exists());
    // A finished job is left alone.
    let rj = with_status(&e, rj);
    assert_eq!(reconcile(&rj, &e.ctx).await.unwrap(), Next::AwaitChange);
    assert!(take_log(&e).is_empty());
}

/// A forecast on `workers` workers (the allocation's summary names them).
fn forecast(workers: u32, seconds: f64, cpu_hours: f64) -> Forecast {
    Forecast {
        workers,
        allocation: allocation(),
        allocation_summary: format!("trace[0]×3 accum×1 on {workers} workers"),
        worker_memory_bytes: vec![300 << 20, (412 << 20) + 1, 200 << 20],
        load_seconds: 1.5,
        render_seconds: seconds,
        cpu_hours,
        ray_transfers: 12_345.4,
        wire_bytes: 6_789_012.6,
        ray_wire_bytes: 5_000_000.0,
        redis_bytes_per_second: 123_456.7,
        traffic_from_trial: false,
    }
}

#[tokio::test]
async fn a_plan_job_stops_after_profiling_with_the_plan_in_its_status_and_renders_once_unset() {
    let e = env();
    let rj = start_with(&e, json!({"plan": true})).await;
    assert!(e.script.plans.lock().unwrap()[0].plan_only);
    *e.script.forecast.lock().unwrap() = Some(Plan {
        runtime: Runtime::Cluster,
        paths: 256,
        depth: 2,
        depth_factor: 1.0,
        profile: ProfileFigures {
            paths: 64,
            depth: 2,
            segments_per_path: 1.5,
            ray_compression: 0.5,
            other_compression: 0.5,
            load_seconds_per_byte: 1e-9,
            seconds: 0.4567,
        },
        asked: forecast(4, 10.0, 0.0111),
        fastest_at_same_cost: forecast(6, 7.25, 0.0110),
    });
    *e.script.progress.lock().unwrap() = Some(progress("planned", 1));
    assert_eq!(reconcile(&rj, &e.ctx).await.unwrap(), Next::AwaitChange);
    let log = take_log(&e);
    // Nothing is left running, nothing is written to the output.
    assert_eq!(
        calls(&log),
        [
            vec![format!("GET {NS}/pods")],
            cleanup(),
            vec![format!("PATCH {RJ}/status"), format!("POST {EVENTS}")],
        ]
        .concat()
    );
    assert!(std::fs::read_dir(&e.out).unwrap().next().is_none());
    let st = &log[7].body["status"];
    assert_eq!(st["phase"], "Planned");
    assert!(
        st.get("outputUrl").is_none() && st.get("progress").is_none(),
        "{st}"
    );
    assert!(st["completionTime"].is_string());
    let plan = &st["plan"];
    assert_eq!(plan["paths"], 256);
    assert_eq!(plan["profiledPaths"], 64);
    assert_eq!(plan["profileSeconds"], 0.457);
    let asked = &plan["asked"];
    assert_eq!(asked["workers"], 4);
    assert_eq!(asked["allocation"], "trace[0]×3 accum×1 on 4 workers");
    // The most any worker needs, rounded up to whole MiB.
    assert_eq!(asked["workerMemory"], "413Mi");
    assert_eq!(asked["workerMemoryBytes"], (412u64 << 20) + 1);
    assert_eq!(asked["renderSeconds"], 10.0);
    assert_eq!(asked["loadSeconds"], 1.5);
    assert_eq!(asked["cpuHours"], 0.0111);
    assert_eq!(asked["rayTransfers"], 12_345);
    assert_eq!(asked["wireBytes"], 6_789_013);
    assert_eq!(asked["redisBytesPerSecond"], 123_457);
    assert_eq!(asked["trafficFromTrial"], false);
    assert_eq!(plan["fastestAtSameCost"]["workers"], 6);
    let cond = |t: &str| {
        st["conditions"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["type"] == t)
            .cloned()
            .unwrap()
    };
    assert_eq!(cond("Ready")["status"], "True");
    assert_eq!(cond("Ready")["reason"], "Planned");
    assert_eq!(cond("Progressing")["status"], "False");
    assert_eq!(cond("Failed")["status"], "False");
    let ev = &log[8].body;
    assert_eq!(ev["reason"], "Planned");
    let note = ev["note"].as_str().unwrap();
    assert!(
        note.starts_with("planned: 4 workers (trace[0]×3 accum×1 on 4 workers), 10.0 s"),
        "{note}"
    );
    assert!(
        note.contains("fastest at no more CPU-hours: 6 workers, 7.2 s"),
        "{note}"
    );
    // Left alone while the spec still asks for a plan.
    let mut rj = with_status(&e, rj);
    assert_eq!(reconcile(&rj, &e.ctx).await.unwrap(), Next::AwaitChange);
    assert!(take_log(&e).is_empty());
    // `spec.plan` unset: the render starts, the plan stays beside it.
    rj.spec.plan = false;
    rj.metadata.generation = Some(4);
    *e.script.progress.lock().unwrap() = None;
    *e.script.forecast.lock().unwrap() = None;
    assert!(matches!(
        reconcile(&rj, &e.ctx).await.unwrap(),
        Next::Requeue(_)
    ));
    let plans = e.script.plans.lock().unwrap().clone();
    assert_eq!(plans.len(), 2, "a second orchestrator, for the render");
    assert!(!plans[1].plan_only);
    // The last status applied (server-side apply: a field left out is removed).
    let log = take_log(&e);
    let last = log
        .iter()
        .rev()
        .find(|r| r.path == format!("{RJ}/status"))
        .expect("a status");
    let st = &last.body["status"];
    assert_eq!(st["phase"], "Profiling");
    assert_eq!(st["observedGeneration"], 4);
    assert_eq!(st["plan"]["asked"]["workers"], 4, "{st}");
    assert!(st.get("completionTime").is_none(), "{st}");
    assert!(st["startTime"].is_string());
}

#[tokio::test]
async fn a_render_that_ends_between_two_polls_still_reports_rendering_first() {
    let e = env();
    let rj = start(&e).await;
    // The orchestrator went from profiling to succeeded before the operator looked.
    *e.script.progress.lock().unwrap() = Some(progress("succeeded", 1000));
    *e.script.allocation.lock().unwrap() = Some(allocation());
    assert_eq!(
        reconcile(&rj, &e.ctx).await.unwrap(),
        Next::Requeue(std::time::Duration::ZERO)
    );
    let log = take_log(&e);
    let st = &log
        .iter()
        .find(|r| r.method == "PATCH" && r.path.ends_with("/status"))
        .expect("a status patch")
        .body["status"];
    assert_eq!(st["phase"], "Rendering");
    assert_eq!(st["allocation"]["perService"]["trace[0]"], 3);
    let reasons: Vec<&Value> = log
        .iter()
        .filter(|r| r.path.ends_with("/events"))
        .map(|r| &r.body["reason"])
        .collect();
    assert_eq!(reasons, vec!["Rendering"], "{log:?}");
}

#[tokio::test]
async fn a_worker_pod_failure_is_reported_and_the_job_continues() {
    let e = env();
    let rj = start(&e).await;
    let rj = to_rendering(&e, rj).await;
    e.world.lock().unwrap().pods = vec![json!({
        "apiVersion": "v1", "kind": "Pod",
        "metadata": {"name": "gallery-trace-0-abc", "namespace": "renders"},
        "status": {"phase": "Running", "containerStatuses": [{
            "name": "worker", "restartCount": 1, "ready": true, "image": "w", "imageID": "w",
        }]},
    })];
    *e.script.progress.lock().unwrap() = Some(progress("rendering", 400));
    let next = reconcile(&rj, &e.ctx).await.unwrap();
    assert!(matches!(next, Next::Requeue(_)));
    let log = take_log(&e);
    assert_eq!(
        calls(&log),
        vec![
            format!("GET {NS}/pods"),
            format!("POST {EVENTS}"),
            format!("PATCH {RJ}/status")
        ]
    );
    assert_eq!(log[1].body["type"], "Warning");
    assert_eq!(log[1].body["reason"], "WorkerFailed");
    assert!(
        log[1].body["note"]
            .as_str()
            .unwrap()
            .contains("gallery-trace-0-abc")
    );
    assert_eq!(log[2].body["status"]["phase"], "Rendering");
    assert_eq!(log[2].body["status"]["progress"]["pathsDone"], 400);
}

#[tokio::test]
async fn each_worker_gone_gets_one_event_naming_it() {
    // A pod deleted leaves no failed container behind: only the orchestrator sees the
    // worker go (declared dead, or left on SIGTERM). Each is reported once, as its own
    // Event related to its pod: two workers lost are two Events, not one series whose
    // note names only the first (the Events API keys series on reason and objects).
    let e = env();
    let rj = start(&e).await;
    let rj = to_rendering(&e, rj).await;
    e.script.gone.lock().unwrap().extend([
        Departure {
            worker: "gallery-accum-7f-x2".into(),
            what: "worker 3 (gallery-accum-7f-x2, pid 1) declared dead: disconnected; \
                   it hosted accum"
                .into(),
            dead: true,
        },
        Departure {
            worker: "gallery-trace-0-9c-k1".into(),
            what: "worker 4 (gallery-trace-0-9c-k1, pid 1) left (SIGTERM); it hosted trace[0]"
                .into(),
            dead: false,
        },
        Departure {
            worker: "gallery-trace-1-3d-q8".into(),
            what: "worker 5 (gallery-trace-1-3d-q8, pid 1) declared dead: stopped \
                   heartbeating; it hosted trace[1]"
                .into(),
            dead: true,
        },
    ]);
    *e.script.progress.lock().unwrap() = Some(progress("rendering", 400));
    assert!(matches!(
        reconcile(&rj, &e.ctx).await.unwrap(),
        Next::Requeue(_)
    ));
    let log = take_log(&e);
    let with = |reason: &str| -> Vec<serde_json::Value> {
        log.iter()
            .filter(|c| c.body["reason"] == reason)
            .inspect(|c| {
                assert_eq!(
                    c.method,
                    "POST",
                    "{reason} is a new Event: {:?}",
                    calls(&log)
                )
            })
            .map(|c| c.body.clone())
            .collect()
    };
    let lost = with("WorkerLost");
    assert_eq!(lost.len(), 2, "{:?}", calls(&log));
    for (ev, pod) in lost
        .iter()
        .zip(["gallery-accum-7f-x2", "gallery-trace-1-3d-q8"])
    {
        assert_eq!(ev["type"], "Warning");
        let note = ev["note"].as_str().unwrap();
        assert!(note.contains(pod), "{note}");
        assert!(note.contains("its bags are reassigned"), "{note}");
        assert_eq!(ev["related"]["kind"], "Pod", "{ev}");
        assert_eq!(ev["related"]["name"], pod, "{ev}");
        assert_eq!(ev["regarding"]["kind"], "RenderJob", "{ev}");
    }
    let left = with("WorkerLeft");
    assert_eq!(left.len(), 1, "{:?}", calls(&log));
    assert_eq!(left[0]["type"], "Normal");
    assert_eq!(left[0]["related"]["name"], "gallery-trace-0-9c-k1");
    assert!(
        left[0]["note"]
            .as_str()
            .unwrap()
            .contains("gallery-trace-0-9c-k1")
    );
    // The next look has nothing new to report.
    let rj = with_status(&e, rj);
    reconcile(&rj, &e.ctx).await.unwrap();
    assert!(
        !take_log(&e)
            .iter()
            .any(|c| c.body["reason"] == "WorkerLost" || c.body["reason"] == "WorkerLeft"),
        "reported twice"
    );
}

#[tokio::test]
async fn a_failed_job_is_not_started_again_from_a_stale_cached_object() {
    // The shard was lost: the orchestrator failed the job, the reconciler wrote Failed and
    // cleaned up. The next reconcile can come from the controller's cache before the
    // watch delivered that status (the RenderJob still says Rendering): before, it found
    // no running job and started the render over from scratch, which then "succeeded".
    let e = env();
    let rj = start(&e).await;
    let rj = to_rendering(&e, rj).await;
    *e.script.progress.lock().unwrap() = Some(Progress {
        error: Some("ray-queue shard redis://gallery-redis-0 is unreachable".into()),
        ..progress("rendering", 400)
    });
    assert_eq!(reconcile(&rj, &e.ctx).await.unwrap(), Next::AwaitChange);
    let log = take_log(&e);
    let failed = log
        .iter()
        .find(|r| r.path == format!("{RJ}/status"))
        .expect("a status patch");
    assert_eq!(failed.body["status"]["phase"], "Failed");
    let stale = rj.clone();
    assert_eq!(
        stale.status.as_ref().and_then(|s| s.phase.as_deref()),
        Some("Rendering")
    );
    assert_eq!(reconcile(&stale, &e.ctx).await.unwrap(), Next::AwaitChange);
    assert_eq!(
        calls(&take_log(&e)),
        Vec::<String>::new(),
        "nothing done again"
    );
    assert_eq!(
        e.script.plans.lock().unwrap().len(),
        1,
        "no second orchestrator"
    );
}

#[tokio::test]
async fn an_invalid_spec_fails_with_a_condition_naming_the_field() {
    let e = env();
    let rj = job(&e, json!({"workers": 0}));
    assert_eq!(reconcile(&rj, &e.ctx).await.unwrap(), Next::AwaitChange);
    let log = take_log(&e);
    assert_eq!(
        calls(&log),
        vec![format!("PATCH {RJ}/status"), format!("POST {EVENTS}")]
    );
    let st = &log[0].body["status"];
    assert_eq!(st["phase"], "Failed");
    let failed = st["conditions"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["type"] == "Failed")
        .unwrap()
        .clone();
    assert_eq!(failed["status"], "True");
    assert!(
        failed["message"].as_str().unwrap().contains("spec.workers"),
        "{failed}"
    );
    assert_eq!(log[1].body["type"], "Warning");
    assert!(
        e.script.plans.lock().unwrap().is_empty(),
        "nothing was started"
    );
}

#[tokio::test]
async fn a_duration_that_is_not_one_fails_naming_its_field() {
    for (spec, field) in [
        (
            json!({"stop": {"timeLimit": "ten minutes"}}),
            "spec.stop.timeLimit",
        ),
        (json!({"preview": {"every": "0s"}}), "spec.preview.every"),
        (json!({"stop": {"noise": 0.0}}), "spec.stop.noise"),
    ] {
        let e = env();
        let rj = job(&e, spec);
        assert_eq!(reconcile(&rj, &e.ctx).await.unwrap(), Next::AwaitChange);
        let log = take_log(&e);
        assert_eq!(log[0].body["status"]["phase"], "Failed");
        let msg = failed_message(&log);
        assert!(msg.contains(field), "{msg}");
        assert!(e.script.plans.lock().unwrap().is_empty());
    }
}

#[tokio::test]
async fn a_render_in_chunks_writes_its_previews_and_the_samples_it_reached() {
    let e = env();
    let rj = start_with(
        &e,
        json!({"stop": {"timeLimit": "1m 30s", "noise": 0.05}, "preview": {"every": "10s"}}),
    )
    .await;
    assert_eq!(
        e.script.plans.lock().unwrap()[0].chunks,
        Some(rayfarm_orchestrator::plan::ChunkPlan {
            time_limit: Some(std::time::Duration::from_secs(90)),
            noise: Some(0.05),
            chunk_seconds: 10.0,
        })
    );
    let rj = to_rendering(&e, rj).await;
    // A preview: preview.png under the output, its URL and samples in the status.
    let img = rayfarm_render::render::Image {
        width: 2,
        height: 1,
        rgb: vec![0.25, 0.5, 1.0, 2.0, 0.0, 0.125],
    };
    *e.script.preview.lock().unwrap() = Some(Preview {
        spp: 3,
        image: Arc::new(img.clone()),
        seq: 1,
    });
    *e.script.progress.lock().unwrap() = Some(progress("rendering", 300));
    reconcile(&rj, &e.ctx).await.unwrap();
    let log = take_log(&e);
    let st = &log.last().unwrap().body["status"];
    assert_eq!(st["phase"], "Rendering");
    let url = st["previewUrl"].as_str().unwrap();
    assert!(url.ends_with("/preview.png"), "{url}");
    assert_eq!(st["previewSamplesPerPixel"], 3);
    let png = e.out.join("preview.png");
    let pv =
        rayfarm_render::imageio::read_image(&png, rayfarm_render::imageio::ColorEncoding::Srgb)
            .unwrap();
    assert_eq!((pv.width, pv.height), (2, 1));
    // The same preview is not written again.
    std::fs::remove_file(&png).unwrap();
    let rj = with_status(&e, rj);
    reconcile(&rj, &e.ctx).await.unwrap();
    take_log(&e);
    assert!(!png.exists(), "written once");
    // The time limit ended the render: the status says how many samples it has.
    let mut r = result(&e);
    r.spp = 5;
    r.stopped = Some(rayfarm_render::progressive::Stopped::TimeLimit);
    r.error = Some(0.0712345);
    *e.script.result.lock().unwrap() = Some(r);
    *e.script.progress.lock().unwrap() = Some(progress("succeeded", 1000));
    assert_eq!(reconcile(&rj, &e.ctx).await.unwrap(), Next::AwaitChange);
    let log = take_log(&e);
    let st = &log
        .iter()
        .rev()
        .find(|r| r.path == format!("{RJ}/status"))
        .unwrap()
        .body["status"];
    assert_eq!(st["phase"], "Succeeded");
    assert_eq!(st["samplesPerPixel"], 5);
    assert_eq!(st["stoppedBy"], "TimeLimit");
    assert_eq!(st["estimatedError"], 0.07123);
    assert_eq!(
        st["previewSamplesPerPixel"], 3,
        "the last preview stays recorded"
    );
}

/// The Failed condition's message of the job's last status patch in `log`.
fn failed_message(log: &[Req]) -> String {
    let st = &log
        .iter()
        .rev()
        .find(|r| r.body["status"]["phase"] == "Failed")
        .expect("a Failed patch")
        .body["status"];
    st["conditions"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["type"] == "Failed")
        .unwrap()["message"]
        .as_str()
        .unwrap()
        .to_string()
}

/// The operator with the chart's default memory limit, 3 GiB.
fn limit_3g() -> OperatorConfig {
    OperatorConfig {
        memory_limit: Some(3 << 30),
        ..OperatorConfig::default()
    }
}

#[tokio::test]
async fn a_film_that_cannot_fit_the_operator_or_an_accum_worker_is_refused_before_it_starts() {
    let e = env_with(|k| k, limit_3g());
    // 60000x60000 assembled in the operator: ~107 GiB against its 3 GiB.
    let rj = job(&e, json!({"resolution": {"width": 60000, "height": 60000}}));
    assert_eq!(reconcile(&rj, &e.ctx).await.unwrap(), Next::AwaitChange);
    let m = failed_message(&take_log(&e));
    assert!(
        m.starts_with("spec.resolution: a 60000x60000 film needs about 107.5 GiB in the operator")
            && m.ends_with(
                "but the operator's memory limit (the chart's resources.limits.memory) is 3.0 GiB"
            ),
        "{m}"
    );
    assert!(
        e.script.plans.lock().unwrap().is_empty(),
        "nothing was started"
    );

    // 8K fits the operator's 3 GiB, not an Accum worker of 1 GiB (its film is ~1.1 GiB).
    let e = env_with(|k| k, limit_3g());
    let rj = job(
        &e,
        json!({"resolution": {"width": 7680, "height": 4320}, "workerResources": {"memory": "1Gi"}}),
    );
    assert_eq!(reconcile(&rj, &e.ctx).await.unwrap(), Next::AwaitChange);
    let m = failed_message(&take_log(&e));
    assert!(
        m.contains("a 7680x4320 film needs about 1.2 GiB in the Accum worker")
            && m.ends_with("spec.workerResources.memory is 1.0 GiB"),
        "{m}"
    );
    assert!(
        e.script.plans.lock().unwrap().is_empty(),
        "nothing was started"
    );

    // With 2Gi workers it starts.
    let e = env_with(|k| k, limit_3g());
    let rj = job(
        &e,
        json!({"resolution": {"width": 7680, "height": 4320}, "workerResources": {"memory": "2Gi"}}),
    );
    assert_eq!(
        reconcile(&rj, &e.ctx).await.unwrap(),
        Next::Requeue(OperatorConfig::default().poll)
    );
    assert_eq!(e.script.plans.lock().unwrap().len(), 1);
}

#[tokio::test]
async fn deletion_stops_the_job_cleans_up_and_removes_the_finalizer() {
    let e = env();
    let mut rj = start(&e).await;
    rj.metadata.deletion_timestamp = Some(k8s_openapi::apimachinery::pkg::apis::meta::v1::Time(
        k8s_openapi::jiff::Timestamp::now(),
    ));
    assert_eq!(reconcile(&rj, &e.ctx).await.unwrap(), Next::AwaitChange);
    let log = take_log(&e);
    assert_eq!(
        calls(&log),
        [cleanup(), vec![format!("PATCH {RJ}")]].concat()
    );
    assert_eq!(log[6].body["metadata"]["finalizers"], json!([]));
    assert_eq!(e.script.stopped.lock().unwrap().len(), 1);
}

#[tokio::test]
async fn a_suspended_job_scales_to_zero_and_resumes() {
    let e = env();
    let rj = start(&e).await;
    let mut sus = rj.clone();
    sus.spec.suspend = true;
    assert_eq!(reconcile(&sus, &e.ctx).await.unwrap(), Next::AwaitChange);
    let log = take_log(&e);
    assert_eq!(
        log.last().map(|r| r.body["reason"].clone()),
        Some(json!("Suspended"))
    );
    assert!(calls(&log).contains(&format!("DELETE {APPS}/deployments")));
    assert_eq!(status_of(&e)["phase"], "Suspended");
    // Resume: starts again from Pending with fresh workers.
    let rj = with_status(&e, rj);
    reconcile(&rj, &e.ctx).await.unwrap();
    let log = take_log(&e);
    assert_eq!(log[0].body["status"]["phase"], "Pending");
    assert_eq!(status_of(&e)["phase"], "Profiling");
    assert_eq!(e.script.plans.lock().unwrap().len(), 2);
}

#[tokio::test]
async fn a_job_outside_the_operators_namespace_gets_its_orchestrator_service_there() {
    let e = env_with_home(Some("rayfarm"));
    let rj = job(&e, json!({}));
    reconcile(&rj, &e.ctx).await.unwrap();
    let log = take_log(&e);
    let svc = "/api/v1/namespaces/rayfarm/services/renders-gallery-orchestrator";
    let at = log
        .iter()
        .position(|r| r.method == "PATCH" && r.path == svc)
        .unwrap_or_else(|| panic!("no {svc} in {:?}", calls(&log)));
    let body = &log[at].body;
    assert_eq!(body["metadata"]["namespace"], "rayfarm");
    assert_eq!(body["metadata"]["ownerReferences"], Value::Null);
    assert_eq!(
        body["metadata"]["labels"]["rayfarm.dev/job-namespace"],
        "renders"
    );
    assert_eq!(
        body["spec"]["selector"]["app.kubernetes.io/component"],
        "operator"
    );
    // Everything else stays in the job's namespace, and the workers dial the Service there.
    assert!(!calls(&log).contains(&format!("PATCH {NS}/services/gallery-orchestrator")));
    let d = log
        .iter()
        .find(|r| r.path == format!("{APPS}/deployments/gallery-workers"))
        .unwrap();
    let env = d.body["spec"]["template"]["spec"]["containers"][0]["env"]
        .as_array()
        .unwrap();
    let url = env
        .iter()
        .find(|v| v["name"] == "RAYFARM_ORCHESTRATOR")
        .unwrap();
    assert_eq!(
        url["value"],
        "http://renders-gallery-orchestrator.rayfarm.svc:50051"
    );
    // Deletion removes it from the operator's namespace (no owner reference would).
    let mut rj = with_status(&e, rj);
    rj.metadata.deletion_timestamp = Some(k8s_openapi::apimachinery::pkg::apis::meta::v1::Time(
        k8s_openapi::jiff::Timestamp::now(),
    ));
    reconcile(&rj, &e.ctx).await.unwrap();
    let log = take_log(&e);
    assert!(
        calls(&log).contains(&format!("DELETE {svc}")),
        "{:?}",
        calls(&log)
    );
}

/// A finished job's result, as the orchestrator hands it over.
fn result(e: &Env) -> JobResult {
    let img = rayfarm_render::render::Image {
        width: 2,
        height: 1,
        rgb: vec![0.25, 0.5, 1.0, 2.0, 0.0, 0.125],
    };
    let m = e.script.plans.lock().unwrap()[0].manifest.clone();
    let run = RunStats::from_reports(&m, 1.0, Vec::new(), BagScheduler::new(1).stats());
    JobResult {
        image: img,
        sample_counts: vec![1, 1],
        spp: 1,
        stopped: None,
        error: None,
        allocation: allocation(),
        profile: None,
        render: PhaseResult { run, deaths: 0 },
        events: Vec::new(),
    }
}

#[tokio::test]
async fn a_failed_api_call_mid_render_keeps_the_render() {
    let e = env();
    let rj = start(&e).await;
    let rj = to_rendering(&e, rj).await;
    // The progress write fails once: the reconcile fails (and is retried)...
    *e.script.progress.lock().unwrap() = Some(progress("rendering", 500));
    e.world
        .lock()
        .unwrap()
        .fail_once
        .push(format!("PATCH {RJ}/status"));
    assert!(reconcile(&rj, &e.ctx).await.is_err());
    // ...and the retry carries on with the same orchestrator: nothing stopped, nothing
    // started again, the progress recorded.
    reconcile(&rj, &e.ctx).await.unwrap();
    assert!(e.script.stopped.lock().unwrap().is_empty());
    assert_eq!(e.script.plans.lock().unwrap().len(), 1);
    assert_eq!(status_of(&e)["progress"]["pathsDone"], 500);
    assert_eq!(e.ctx.running_jobs(), 1);
    // The same when the render is done and the Succeeded write fails: the image (which
    // the orchestrator hands over once) is kept and written by the retry.
    *e.script.result.lock().unwrap() = Some(result(&e));
    *e.script.progress.lock().unwrap() = Some(progress("succeeded", 1000));
    e.world
        .lock()
        .unwrap()
        .fail_once
        .push(format!("DELETE {APPS}/deployments"));
    take_log(&e);
    assert!(reconcile(&rj, &e.ctx).await.is_err());
    assert_eq!(reconcile(&rj, &e.ctx).await.unwrap(), Next::AwaitChange);
    assert_eq!(status_of(&e)["phase"], "Succeeded");
    // The job's totals were reported once, by the reconcile that took the result.
    let rendered: Vec<Value> = take_log(&e)
        .into_iter()
        .filter(|r| r.path == EVENTS && r.body["reason"] == "Rendered")
        .map(|r| r.body["note"].clone())
        .collect();
    assert_eq!(
        rendered,
        vec![json!(
            "paths=0 seconds=1.00 bytesSent=0 bytesReceived=0 rays=0 rayTransfers=0 phases=render"
        )]
    );
    let exr = rayfarm_render::imageio::read_image(
        &e.out.join("gallery.exr"),
        rayfarm_render::imageio::ColorEncoding::Linear,
    )
    .unwrap();
    assert_eq!(exr.pixels, vec![0.25, 0.5, 1.0, 2.0, 0.0, 0.125]);
    assert_eq!(e.ctx.running_jobs(), 0, "the finished job is dropped");
}

#[tokio::test]
async fn a_reconcile_error_reaches_the_renderjobs_events() {
    let e = env();
    let rj = job(&e, json!({}));
    e.world
        .lock()
        .unwrap()
        .fail_once
        .push(format!("GET {NS}/secrets/gallery-token"));
    let err = rayfarm_operator::reconcile::reconcile_reporting(&rj, &e.ctx)
        .await
        .unwrap_err();
    let log = take_log(&e);
    let ev = log
        .iter()
        .rfind(|r| r.path == EVENTS)
        .unwrap_or_else(|| panic!("no event in {:?}", calls(&log)));
    assert_eq!(ev.body["type"], "Warning");
    assert_eq!(ev.body["reason"], "ReconcileError");
    let note = ev.body["note"].as_str().unwrap();
    assert!(note.contains("request timed out"), "{note}");
    assert!(err.to_string().contains("request timed out"));
}

#[tokio::test]
async fn a_running_job_writes_its_progress_at_most_every_few_seconds() {
    let e = env_with(|k| k, OperatorConfig::default());
    let rj = start(&e).await;
    // Polled every second, the job makes no write between status intervals (only the
    // worker pod check, which a watch serves from memory in the operator).
    for done in [10, 20, 30] {
        *e.script.progress.lock().unwrap() = Some(progress("profiling", done));
        reconcile(&rj, &e.ctx).await.unwrap();
    }
    let log = take_log(&e);
    assert!(log.iter().all(|r| r.method == "GET"), "{:?}", calls(&log));
    // A phase change is written at once.
    to_rendering(&e, rj).await;
}

#[tokio::test]
async fn a_worker_deployment_deleted_by_hand_is_created_again() {
    use k8s_openapi::api::apps::v1::Deployment;
    use kube::runtime::{reflector, watcher};
    let (deployments, mut writer) = reflector::store::<Deployment>();
    let (pods, _pw) = reflector::store();
    let caches = rayfarm_operator::platform::kubernetes::Caches {
        deployments: vec![deployments],
        pods: vec![pods],
    };
    let e = env_with(
        |k| k.with_caches(caches),
        OperatorConfig {
            status_every: std::time::Duration::ZERO,
            ..OperatorConfig::default()
        },
    );
    let rj = job(&e, json!({}));
    reconcile(&rj, &e.ctx).await.unwrap();
    let rj = with_status(&e, rj);
    // The watch has seen the Deployment: nothing to repair.
    let deploy = |name: &str| -> Deployment {
        serde_json::from_value(json!({
            "apiVersion": "apps/v1", "kind": "Deployment",
            "metadata": {"name": name, "namespace": "renders"},
        }))
        .unwrap()
    };
    writer.apply_watcher_event(&watcher::Event::Apply(deploy("gallery-workers")));
    take_log(&e);
    reconcile(&rj, &e.ctx).await.unwrap();
    let applied = |log: &[Req]| {
        log.iter()
            .filter(|r| r.method == "PATCH" && r.path.starts_with(&format!("{APPS}/deployments/")))
            .count()
    };
    assert_eq!(applied(&take_log(&e)), 0);
    // Someone deletes it: the next reconcile (the watch wakes it) applies it again.
    writer.apply_watcher_event(&watcher::Event::Delete(deploy("gallery-workers")));
    reconcile(&rj, &e.ctx).await.unwrap();
    assert_eq!(applied(&take_log(&e)), 1);
}

#[test]
fn pods_get_the_charts_pull_policy_and_secrets() {
    use rayfarm_operator::platform::kubernetes::{ImagePolicy, shard_objects, worker_deployment};
    use rayfarm_operator::platform::{JobRef, Pool, WorkerSetup};
    let job = JobRef {
        namespace: "renders".into(),
        name: "gallery".into(),
        uid: "u".into(),
        generation: 1,
    };
    let images = ImagePolicy {
        worker_pull_policy: Some("Always".into()),
        redis_pull_policy: Some("Never".into()),
        cli_pull_policy: Some("IfNotPresent".into()),
        pull_secrets: vec!["registry".into()],
    };
    let (sts, _) = shard_objects(&job, 2, "redis:7", &images);
    let pod = &sts["spec"]["template"]["spec"];
    assert_eq!(pod["containers"][0]["imagePullPolicy"], "Never");
    assert_eq!(pod["imagePullSecrets"], json!([{"name": "registry"}]));
    let setup = WorkerSetup {
        orchestrator_url: "http://o:1".into(),
        token: "gallery-token".into(),
        image: "w:1".into(),
        cpu: None,
        memory: None,
        storage_secret: None,
    };
    let d = worker_deployment(&job, &setup, &Pool { replicas: 1 }, &images);
    let pod = &d["spec"]["template"]["spec"];
    assert_eq!(pod["containers"][0]["imagePullPolicy"], "Always");
    assert_eq!(pod["imagePullSecrets"], json!([{"name": "registry"}]));
    // The prepare Job: the CLI image's policy; `rayfarm prepare` of the scene into the
    // prepared URL, spilling into its emptyDir; its pod never restarts in place.
    let prep = rayfarm_operator::platform::PrepareSetup {
        name: "gallery-prepare-0123456789".into(),
        scene: "s3://scenes/in/scene.pbrt".into(),
        out: "s3://scenes/rayfarm-prepared/k".into(),
        treelet_bytes: 1 << 28,
        image: "cli:1".into(),
        cpu: Some("2".into()),
        memory: Some("3Gi".into()),
        storage_secret: Some("s3".into()),
    };
    let j = rayfarm_operator::platform::kubernetes::prepare_job(&job, &prep, &images);
    assert_eq!(j["kind"], "Job");
    assert_eq!(j["metadata"]["ownerReferences"][0]["uid"], "u");
    let pod = &j["spec"]["template"]["spec"];
    assert_eq!(pod["restartPolicy"], "Never");
    let c = &pod["containers"][0];
    assert_eq!(c["imagePullPolicy"], "IfNotPresent");
    assert_eq!(
        c["args"],
        json!([
            "prepare",
            "s3://scenes/in/scene.pbrt",
            "--out",
            "s3://scenes/rayfarm-prepared/k",
            "--treelet-bytes",
            "268435456",
            "--quiet",
            "--stats"
        ])
    );
    assert_eq!(c["resources"]["limits"]["memory"], "3Gi");
    assert_eq!(c["envFrom"][0]["secretRef"]["name"], "s3");
    assert_eq!(c["volumeMounts"][0]["mountPath"], "/scratch");
    assert_eq!(c["securityContext"]["readOnlyRootFilesystem"], true);
    // Unset: the cluster's default, no secrets.
    let (sts, _) = shard_objects(&job, 1, "redis:7", &ImagePolicy::default());
    let pod = &sts["spec"]["template"]["spec"];
    assert!(pod["containers"][0].get("imagePullPolicy").is_none());
    assert!(pod.get("imagePullSecrets").is_none());
}

#[test]
fn event_notes_are_cut_to_the_apis_byte_limit_at_a_character_boundary() {
    use rayfarm_operator::platform::kubernetes::event_note;
    assert_eq!(event_note("short"), "short");
    // 'é' is two bytes: 1000 of them are 2000 bytes, which the Events API refuses.
    let long = "é".repeat(1000);
    let note = event_note(&long);
    assert!(note.len() <= 1024, "{}", note.len());
    assert!(note.ends_with('…'));
    assert!(long.starts_with(note.trim_end_matches('…')));
}

#[test]
fn names_that_would_make_derived_names_invalid_are_refused() {
    use rayfarm_operator::reconcile::valid_name;
    assert!(valid_name("gallery"));
    assert!(valid_name(&"a".repeat(40)));
    assert!(!valid_name(&"a".repeat(41)));
    assert!(!valid_name("1job"));
    assert!(!valid_name("job-"));
    assert!(!valid_name("Job"));
    assert!(!valid_name("a.b"));
    let e_job = RenderJob::new(
        "9lives",
        serde_json::from_value(json!({"scene": "s3://a/b", "output": "s3://c/", "workers": 1}))
            .unwrap(),
    );
    let (field, _) = rayfarm_operator::reconcile::validate(&e_job).unwrap_err();
    assert_eq!(field, "metadata.name");
}

/// Drive a job from creation to Succeeded as the controller would (each reconcile sees
/// the status the API server holds; an error is retried): its orchestrator moves from
/// profiling to rendering to done. Returns the reconcile errors seen.
async fn journey(e: &Env) -> usize {
    let rj = job(e, json!({}));
    let mut errors = 0;
    for step in 0..60 {
        let phase = status_of(e)["phase"]
            .as_str()
            .unwrap_or_default()
            .to_string();
        match phase.as_str() {
            "Profiling" => {
                *e.script.progress.lock().unwrap() = Some(progress("rendering", 400));
                *e.script.allocation.lock().unwrap() = Some(allocation());
            }
            "Rendering" if e.script.result.lock().unwrap().is_none() && step < 40 => {
                *e.script.result.lock().unwrap() = Some(result(e));
                *e.script.progress.lock().unwrap() = Some(progress("succeeded", 1000));
            }
            _ => {}
        }
        match reconcile(&with_status(e, rj.clone()), &e.ctx).await {
            Ok(Next::AwaitChange) => return errors,
            Ok(Next::Requeue(_)) => {}
            Err(_) => errors += 1,
        }
    }
    panic!("the job did not finish: {}", status_of(e));
}

#[tokio::test]
async fn a_transient_api_error_at_any_call_of_a_job_loses_nothing() {
    // The calls of an undisturbed job.
    let e = env();
    assert_eq!(journey(&e).await, 0);
    let calls = e.world.lock().unwrap().served;
    assert!(calls > 10, "{calls} calls");
    // Each call in turn fails once, with each transient error an API server gives.
    for n in 0..calls {
        for code in [409u16, 429, 500, 504] {
            let e = env();
            e.world.lock().unwrap().fail_nth = Some((n, code));
            let errors = journey(&e).await;
            let why = format!("call {n} failing with {code}");
            assert!(errors <= 1, "{why}: {errors} reconcile errors");
            assert_eq!(
                status_of(&e)["phase"],
                "Succeeded",
                "{why}: {}",
                status_of(&e)
            );
            assert_eq!(
                e.script.plans.lock().unwrap().len(),
                1,
                "{why}: the job was started again"
            );
            assert!(
                e.script.stopped.lock().unwrap().is_empty(),
                "{why}: the job was stopped"
            );
            let exr = rayfarm_render::imageio::read_image(
                &e.out.join("gallery.exr"),
                rayfarm_render::imageio::ColorEncoding::Linear,
            )
            .unwrap_or_else(|err| panic!("{why}: no output: {err}"));
            assert_eq!(exr.pixels, vec![0.25, 0.5, 1.0, 2.0, 0.0, 0.125], "{why}");
        }
    }
}

#[tokio::test]
async fn an_unchanged_status_is_not_patched_again() {
    let e = env();
    let rj = start(&e).await;
    let rj = to_rendering(&e, rj).await;
    *e.script.progress.lock().unwrap() = Some(progress("rendering", 500));
    reconcile(&with_status(&e, rj.clone()), &e.ctx)
        .await
        .unwrap();
    assert!(calls(&take_log(&e)).contains(&format!("PATCH {RJ}/status")));
    // The next poll records that nothing moved (0 paths/s)...
    reconcile(&with_status(&e, rj.clone()), &e.ctx)
        .await
        .unwrap();
    assert_eq!(status_of(&e)["progress"]["pathsPerSecond"], 0.0);
    take_log(&e);
    // ...and from then on an unchanged status costs no write.
    for _ in 0..3 {
        reconcile(&with_status(&e, rj.clone()), &e.ctx)
            .await
            .unwrap();
    }
    let log = calls(&take_log(&e));
    assert!(!log.contains(&format!("PATCH {RJ}/status")), "{log:?}");
}
