//! The `RenderJob` custom resource (`rayfarm.dev/v1alpha1`): what a user applies to
//! render a prepared scene on the cluster, and the status the operator reports back.
//! The CRD YAML in `crds/` is generated from these types (`rayfarm-operator crdgen`).

use kube::CustomResource;
use kube::KubeSchema;
use serde::{Deserialize, Serialize};

/// The longest RenderJob name: the objects derived from it (`<job>-orchestrator`,
/// `<job>-redis-<i>` pods, `<job>-trace-<n>` Deployments and their pods, the
/// StatefulSet's `controller-revision-hash` label `<job>-redis-<hash>`) must stay valid
/// DNS-1035 labels and label values of at most 63 characters.
pub const MAX_NAME: usize = 40;

/// The CEL rule on `metadata.name` that keeps derived names valid ([`MAX_NAME`], and a
/// first letter: Service names are DNS-1035 labels).
const NAME_RULE: &str =
    "size(self.metadata.name) <= 40 && self.metadata.name.matches('^[a-z]([-a-z0-9]*[a-z0-9])?$')";
const NAME_MESSAGE: &str = "metadata.name must be at most 40 characters of lower-case letters, digits and '-', starting with a letter and ending with a letter or digit (the job's Services, StatefulSet and pods are named after it)";

/// A render of a prepared scene by a pool of workers sized by a profiling pass.
#[derive(CustomResource, KubeSchema, Deserialize, Serialize, Clone, Debug, PartialEq)]
#[kube(
    group = "rayfarm.dev",
    version = "v1alpha1",
    kind = "RenderJob",
    plural = "renderjobs",
    shortname = "rj",
    namespaced,
    status = "RenderJobStatus",
    printcolumn = r#"{"name":"Phase","type":"string","jsonPath":".status.phase"}"#,
    printcolumn = r#"{"name":"Progress","type":"string","jsonPath":".status.progress.percent"}"#,
    printcolumn = r#"{"name":"Paths/s","type":"number","jsonPath":".status.progress.pathsPerSecond"}"#,
    printcolumn = r#"{"name":"Workers","type":"integer","jsonPath":".spec.workers"}"#,
    printcolumn = r#"{"name":"Age","type":"date","jsonPath":".metadata.creationTimestamp"}"#,
    validation = Rule::new(NAME_RULE).message(NAME_MESSAGE)
)]
#[x_kube(validation = Rule::new("!has(self.profiling) || !has(self.resolution) || (self.profiling.width <= self.resolution.width && self.profiling.height <= self.resolution.height)").message("profiling must not be larger than the resolution").field_path(".profiling"))]
#[serde(rename_all = "camelCase")]
pub struct RenderJobSpec {
    /// The scene: a prepared one (`s3://bucket/prefix` or its `manifest.json`), or a
    /// pbrt-v4 scene file (`s3://bucket/dir/scene.pbrt`, its PLYs and textures beside it),
    /// which the operator prepares first with a Kubernetes Job (see `prepare`) into
    /// `s3://bucket/rayfarm-prepared/<hash of the inputs>`, reused while they are unchanged.
    #[x_kube(validation = Rule::new("self.startsWith('s3://')").message("scene must be an s3:// URL of a prepared scene or of a .pbrt scene file"))]
    pub scene: String,
    /// How a `.pbrt` scene is prepared: the treelet budget and the Job's resources.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub prepare: Option<PrepareSpec>,
    /// Where the EXR and PNG are written: an `s3://bucket/prefix/`.
    #[x_kube(validation = Rule::new("self.startsWith('s3://')").message("output must be an s3:// prefix"))]
    pub output: String,
    /// Film resolution (default: the scene's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub resolution: Option<Resolution>,
    /// Samples per pixel (default: the scene's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(range(min = 1, max = 65536))]
    pub samples_per_pixel: Option<u32>,
    /// Longest path (default: the scene's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(range(min = 1, max = 1024))]
    pub max_depth: Option<u32>,
    /// Total worker budget.
    #[schemars(range(min = 1, max = 10000))]
    pub workers: u32,
    /// CPU and memory of each worker pod.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub worker_resources: Option<WorkerResources>,
    /// The ray-queue shards.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ray_queue: Option<RayQueue>,
    /// The profiling pass that sizes the allocation.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub profiling: Option<Profiling>,
    /// Image overrides.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub images: Option<Images>,
    /// Secret holding `AWS_ACCESS_KEY_ID`, `AWS_SECRET_ACCESS_KEY` and optionally
    /// `AWS_REGION` / `AWS_ENDPOINT_URL` for the scene and output stores.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub storage_secret_ref: Option<SecretRef>,
    /// Scale the job to zero workers (it resumes when unset).
    #[serde(default)]
    pub suspend: bool,
    /// When to stop before every sample is taken: the render goes in chunks of samples
    /// and ends with the image of the samples reached (`status.samplesPerPixel`), equal
    /// to the render with that many.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stop: Option<StopSpec>,
    /// Write the image so far as `preview.png` under `output` while the render goes
    /// (`status.previewUrl`): the render goes in chunks of samples, a preview after each.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub preview: Option<PreviewSpec>,
    /// Plan only: run the profiling pass, then stop (phase `Planned`) with the forecast
    /// of the render in `status.plan` (the allocation, each worker's memory, the wall
    /// time and CPU-hours, ray transfers, wire bytes and Redis bandwidth, for `workers`
    /// and for the count that would be fastest at no more CPU-hours). Nothing is
    /// rendered or written.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub plan: bool,
}

/// A duration as people write it (`90s`, `10m`, `1h 30m`; humantime's syntax).
const DURATION_RULE: &str = "self.matches('^([0-9]+ *(ms|s|m|h|d) *)+$')";

/// When a render stops before every sample is taken.
#[derive(Deserialize, Serialize, Clone, Debug, PartialEq, KubeSchema)]
#[serde(rename_all = "camelCase")]
pub struct StopSpec {
    /// Stop once the next chunk of samples would not end within this much rendering
    /// (`10m`, `90s`; from the render phase's start: the pods' start and the profiling
    /// pass are not counted). Every pixel gets at least one sample.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[x_kube(validation = Rule::new(DURATION_RULE).message("timeLimit must be a duration such as 90s, 10m or 1h 30m"))]
    pub time_limit: Option<String>,
    /// Stop once the estimated relative RMS error of the image is at most this (e.g.
    /// `0.02`; from the chunks' batch means: a noisier scene takes more samples). The
    /// operator holds 40 bytes a pixel more for the estimate.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[x_kube(validation = Rule::new("self > 0.0 && self < 1000.0").message("noise must be a relative error above 0, e.g. 0.02"))]
    pub noise: Option<f64>,
}

/// How often the preview is written.
#[derive(Deserialize, Serialize, Clone, Debug, PartialEq, KubeSchema)]
#[serde(rename_all = "camelCase")]
pub struct PreviewSpec {
    /// About this often (a duration, default `30s`): each chunk of samples lasts about
    /// this long, and every chunk ends with the workers committing their films (a
    /// moment the pipeline drains).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[x_kube(validation = Rule::new(DURATION_RULE).message("every must be a duration such as 30s or 2m"))]
    pub every: Option<String>,
}

/// Width and height in pixels.
#[derive(Deserialize, Serialize, Clone, Debug, PartialEq, KubeSchema)]
pub struct Resolution {
    /// Pixels across.
    #[schemars(range(min = 1, max = 65536))]
    pub width: u32,
    /// Pixels down.
    #[schemars(range(min = 1, max = 65536))]
    pub height: u32,
}

/// How the operator prepares a `.pbrt` scene.
#[derive(Deserialize, Serialize, Clone, Debug, PartialEq, KubeSchema)]
#[serde(rename_all = "camelCase")]
pub struct PrepareSpec {
    /// Byte budget of one treelet (a quantity, e.g. `256Mi`; default `1Gi`): at most the
    /// workers' memory, less their reserve.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub treelet_bytes: Option<Quantity>,
    /// CPU and memory of the prepare Job's pod (its peak is about the largest object's
    /// build plus a few treelets, not the scene).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub resources: Option<WorkerResources>,
}

/// Resources of a worker pod (Kubernetes quantities).
#[derive(Deserialize, Serialize, Clone, Debug, PartialEq, KubeSchema)]
pub struct WorkerResources {
    /// CPU, e.g. `2` or `"500m"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cpu: Option<Quantity>,
    /// Memory, e.g. `4Gi`; also the worker's memory budget.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub memory: Option<Quantity>,
}

/// A Kubernetes resource quantity (`2`, `500m`, `4Gi`, `1e9`), written as a string or,
/// as users write CPU counts, a YAML number: the schema is Kubernetes' own for
/// quantities (`x-kubernetes-int-or-string` and its pattern), so the API server rejects
/// a malformed one naming the field.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Quantity(pub String);

impl Quantity {
    /// The quantity as Kubernetes prints it.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl Serialize for Quantity {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&self.0)
    }
}

impl<'de> Deserialize<'de> for Quantity {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Quantity, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum IntOrString {
            Int(i64),
            Float(f64),
            Str(String),
        }
        Ok(Quantity(match IntOrString::deserialize(d)? {
            IntOrString::Int(i) => i.to_string(),
            IntOrString::Float(f) => f.to_string(),
            IntOrString::Str(s) => s,
        }))
    }
}

/// Kubernetes' pattern for a quantity (`k8s.io/apimachinery`'s `resource.Quantity`).
pub const QUANTITY_PATTERN: &str = r"^(\+|-)?(([0-9]+(\.[0-9]*)?)|(\.[0-9]+))(([KMGTPE]i)|[numkMGTPE]|([eE](\+|-)?(([0-9]+(\.[0-9]*)?)|(\.[0-9]+))))?$";

impl schemars::JsonSchema for Quantity {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "Quantity".into()
    }
    fn inline_schema() -> bool {
        true
    }
    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        schemars::json_schema!({
            "anyOf": [{ "type": "integer" }, { "type": "string" }],
            "x-kubernetes-int-or-string": true,
            "pattern": QUANTITY_PATTERN,
        })
    }
}

/// How many Redis shards hold the rays in flight.
#[derive(Deserialize, Serialize, Clone, Debug, PartialEq, KubeSchema)]
#[serde(rename_all = "camelCase")]
pub struct RayQueue {
    /// One shard per this many workers.
    #[schemars(range(min = 1, max = 1000))]
    pub workers_per_shard: u32,
}

/// The profiling pass.
#[derive(Deserialize, Serialize, Clone, Debug, PartialEq, KubeSchema)]
#[serde(rename_all = "camelCase")]
pub struct Profiling {
    /// Film width of the pass.
    #[schemars(range(min = 1, max = 65536))]
    pub width: u32,
    /// Film height of the pass.
    #[schemars(range(min = 1, max = 65536))]
    pub height: u32,
    /// Samples per pixel of the pass.
    #[serde(default = "one")]
    #[schemars(range(min = 1, max = 64))]
    pub samples_per_pixel: u32,
}

fn one() -> u32 {
    1
}

/// Container images to use instead of the operator's defaults.
#[derive(Deserialize, Serialize, Clone, Debug, PartialEq, KubeSchema)]
pub struct Images {
    /// The worker image.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub worker: Option<String>,
    /// The Redis image of the shards.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub redis: Option<String>,
    /// The image with the `rayfarm` command that prepare Jobs run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cli: Option<String>,
}

/// A Secret in the job's namespace.
#[derive(Deserialize, Serialize, Clone, Debug, PartialEq, KubeSchema)]
pub struct SecretRef {
    /// Its name.
    pub name: String,
}

/// Where a job stands.
#[derive(Deserialize, Serialize, Clone, Debug, Default, PartialEq, KubeSchema)]
#[serde(rename_all = "camelCase")]
pub struct RenderJobStatus {
    /// Preparing, Pending, Profiling, Rendering, Succeeded, Planned (`spec.plan`),
    /// Failed or Suspended.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub phase: Option<String>,
    /// Conditions (Ready, Progressing, Failed).
    #[serde(default)]
    pub conditions: Vec<Condition>,
    /// The spec generation this status describes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub observed_generation: Option<i64>,
    /// Paths done.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub progress: Option<JobProgress>,
    /// Workers per service.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub allocation: Option<AllocationStatus>,
    /// When the job started (RFC 3339).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start_time: Option<String>,
    /// When it ended.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub completion_time: Option<String>,
    /// The EXR written.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub output_url: Option<String>,
    /// The prepared scene rendered, when `spec.scene` is a `.pbrt` file.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub prepared_scene: Option<String>,
    /// Samples every pixel got (fewer than asked where `spec.stop` stopped the render).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub samples_per_pixel: Option<u32>,
    /// Why a render in chunks stopped: `Samples` (every one taken), `TimeLimit` or
    /// `Noise`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stopped_by: Option<String>,
    /// The estimated relative RMS error of the image at the end (`spec.stop.noise`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub estimated_error: Option<f64>,
    /// The latest preview (`spec.preview`): `preview.png` under `spec.output`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub preview_url: Option<String>,
    /// Samples a pixel in that preview.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub preview_samples_per_pixel: Option<u32>,
    /// The forecast of the render, when `spec.plan` is set.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plan: Option<PlanStatus>,
}

/// What a render would cost, forecast from its profiling pass before any render runs
/// (`spec.plan`; the same forecast as `rayfarm plan`, for a cluster with a core for every
/// worker: the traffic and work at `spec.workers` measured on a trial of the render's
/// allocation, the other count's from the model of the profile's hops).
#[derive(Deserialize, Serialize, Clone, Debug, Default, PartialEq, KubeSchema)]
#[serde(rename_all = "camelCase")]
pub struct PlanStatus {
    /// Paths the render traces (pixels × samples per pixel).
    pub paths: u64,
    /// Paths the profiling pass traced.
    pub profiled_paths: u64,
    /// Wall seconds of the profiling pass.
    pub profile_seconds: f64,
    /// At `spec.workers`.
    pub asked: ForecastStatus,
    /// The fewest seconds among 1 to 4× `spec.workers` at no more CPU-hours than `asked`
    /// (`asked` itself when no other count is).
    pub fastest_at_same_cost: ForecastStatus,
}

/// The forecast of the render on one worker count.
#[derive(Deserialize, Serialize, Clone, Debug, Default, PartialEq, KubeSchema)]
#[serde(rename_all = "camelCase")]
pub struct ForecastStatus {
    /// Workers.
    pub workers: u32,
    /// The allocation the render would make (`trace[0]×3 … on N workers`).
    pub allocation: String,
    /// The most memory any worker needs (its scene data while loading and the runtime's
    /// reserve), as a quantity: what `workerResources.memory` should be at least.
    pub worker_memory: String,
    /// The same in bytes.
    pub worker_memory_bytes: u64,
    /// Wall seconds of the render phase, loading the treelets included.
    pub render_seconds: f64,
    /// The part of it loading treelets.
    pub load_seconds: f64,
    /// CPU-hours the workers are held for (a core each).
    pub cpu_hours: f64,
    /// Rays sent from one worker to another.
    pub ray_transfers: u64,
    /// Bytes of bags sent, as sent.
    pub wire_bytes: u64,
    /// Bytes a second through the Redis shards (each bag written and read once).
    pub redis_bytes_per_second: u64,
    /// Whether the traffic and work were measured on a trial of this allocation (else
    /// they are the model's).
    #[serde(default)]
    pub traffic_from_trial: bool,
}

/// A status condition, as Kubernetes conventions define it.
#[derive(Deserialize, Serialize, Clone, Debug, PartialEq, KubeSchema)]
#[serde(rename_all = "camelCase")]
pub struct Condition {
    /// Ready, Progressing or Failed.
    #[serde(rename = "type")]
    pub type_: String,
    /// True, False or Unknown.
    pub status: String,
    /// A CamelCase reason.
    pub reason: String,
    /// What happened, for humans.
    pub message: String,
    /// When the status last changed (RFC 3339).
    pub last_transition_time: String,
    /// The generation it was set for.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub observed_generation: Option<i64>,
}

/// Paths done of the current phase.
#[derive(Deserialize, Serialize, Clone, Debug, Default, PartialEq, KubeSchema)]
#[serde(rename_all = "camelCase")]
pub struct JobProgress {
    /// Paths completed.
    pub paths_done: u64,
    /// Paths of the phase.
    pub paths_total: u64,
    /// `"42%"`.
    pub percent: String,
    /// Paths per second over the last interval.
    pub paths_per_second: f64,
}

/// The allocation the profiling pass chose.
#[derive(Deserialize, Serialize, Clone, Debug, Default, PartialEq, KubeSchema)]
#[serde(rename_all = "camelCase")]
pub struct AllocationStatus {
    /// `trace[0]×3 trace[1]×2 … on N workers`.
    pub summary: String,
    /// Workers per service.
    pub per_service: std::collections::BTreeMap<String, u32>,
}
