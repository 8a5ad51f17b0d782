//! The RenderJob lifecycle: Pending → Profiling → Rendering → Succeeded | Failed (and
//! Suspended), one reconcile step at a time. Platform-neutral: Kubernetes and the local
//! mode drive the same code through [`Platform`]; the orchestrators run in this process.

use crate::crd::{
    AllocationStatus, Condition, ForecastStatus, JobProgress, PlanStatus, RenderJob, RenderJobSpec,
    RenderJobStatus,
};
use crate::platform::{
    JobRef, JobRuntime, Orchestrators, OutputFiles, Platform, PlatformError, Pool, WorkerSetup,
};
use rayfarm_orchestrator::plan::{ChunkPlan, JobPlan, JobResult, Progress};
use rayfarm_render::distributed::allocate::CostModel;
use rayfarm_render::distributed::job::{ProfilePass, RunStats, apply_overrides, services_of};
use rayfarm_render::prepared::{Manifest, parse_manifest};
use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The finalizer that stops a job's orchestrator and workers before the RenderJob goes.
pub const FINALIZER: &str = "rayfarm.dev/cleanup";

/// Operator-wide settings.
#[derive(Clone, Debug)]
pub struct OperatorConfig {
    /// Default worker image.
    pub worker_image: String,
    /// Default Redis image.
    pub redis_image: String,
    /// Default image of the prepare Jobs (the `rayfarm` command).
    pub cli_image: String,
    /// Orchestrators listen on ports from here (one per running job); 0: any free port.
    pub grpc_port_base: u16,
    /// A silent worker is dead after this long.
    pub dead_after: Duration,
    /// Requeue interval while a job runs (the orchestrator is in this process: looking
    /// costs no API call).
    pub poll: Duration,
    /// A running job's progress is written to its status at most this often (phase
    /// changes at once): each write is an API call.
    pub status_every: Duration,
    /// Attempts at writing a finished job's output before it fails.
    pub output_attempts: u32,
    /// Requeue interval of a job waiting for its shards. On Kubernetes the StatefulSet
    /// watch wakes the job when a shard gets ready, so this is only a safety net.
    pub pending_poll: Duration,
    /// The operator's own memory limit: a job whose image cannot be assembled within it
    /// is refused before it starts. `None`: not checked.
    pub memory_limit: Option<u64>,
}

impl Default for OperatorConfig {
    fn default() -> Self {
        OperatorConfig {
            worker_image: "rayfarm/worker:0.1.0".into(),
            redis_image: "redis:7-alpine".into(),
            cli_image: "rayfarm/cli:0.1.0".into(),
            grpc_port_base: 50051,
            dead_after: Duration::from_secs(10),
            poll: Duration::from_secs(1),
            status_every: Duration::from_secs(5),
            output_attempts: 5,
            pending_poll: Duration::from_secs(2),
            memory_limit: None,
        }
    }
}

/// What happens after a reconcile step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Next {
    /// Look again after this long.
    Requeue(Duration),
    /// Nothing to do until the object changes.
    AwaitChange,
}

/// Why a reconcile step failed (it is retried).
#[derive(Debug, thiserror::Error)]
pub enum ReconcileError {
    /// A platform call failed.
    #[error(transparent)]
    Platform(#[from] PlatformError),
}

/// Named files of a job's output (`<name>.exr`, `<name>.png`).
/// A job whose orchestrator runs in this process. It stays in [`Ctx`]'s map until the
/// job is over *and* its end is recorded: a failed API call mid-render leaves it there,
/// and the next reconcile carries on from where it stood.
#[derive(Clone)]
struct Running {
    rt: Arc<dyn JobRuntime>,
    port: u16,
    /// The job's token (its Secret's content).
    token: String,
    /// The job's workers (`spec.workers` of them, in both phases).
    pool: Pool,
    /// `pool` was applied (a failed apply is retried).
    applied: bool,
    /// The render allocation, once profiling chose it.
    allocation: Option<AllocationStatus>,
    /// Paths done at the last status write, and when.
    last: (Instant, u64),
    /// Paths per second between the last two status writes.
    rate: f64,
    /// The finished job's encoded outputs, and the failed attempts at writing them.
    output: Option<Arc<OutputFiles>>,
    output_failures: u32,
    /// Workers gone so far that have an Event.
    departures_reported: usize,
    /// The last preview written (its number), and the failed attempt's error.
    preview_seq: u64,
    /// Samples a pixel reached, why the render stopped and its estimated error, once it
    /// ended.
    outcome: Option<(u32, Option<String>, Option<f64>)>,
}

/// The reconciler's context: the platform, the orchestrators and the running jobs.
pub struct Ctx<P: Platform, O: Orchestrators> {
    /// Where jobs run.
    pub platform: P,
    /// Starts orchestrators.
    pub orchestrators: O,
    /// Settings.
    pub config: OperatorConfig,
    jobs: Mutex<HashMap<String, Running>>,
    /// Jobs this process ended (Succeeded or Failed), by uid: a reconcile of a cached
    /// RenderJob whose status patch the watch has not delivered yet must not start it
    /// again.
    ended: Mutex<std::collections::HashSet<String>>,
    /// The status this process patched last, by uid.
    written: Mutex<HashMap<String, RenderJobStatus>>,
}

impl<P: Platform, O: Orchestrators> Ctx<P, O> {
    /// A context with no running job.
    pub fn new(platform: P, orchestrators: O, config: OperatorConfig) -> Ctx<P, O> {
        Ctx {
            platform,
            orchestrators,
            config,
            jobs: Mutex::new(HashMap::new()),
            ended: Mutex::new(std::collections::HashSet::new()),
            written: Mutex::new(HashMap::new()),
        }
    }

    /// Jobs whose orchestrator runs in this process.
    pub fn running_jobs(&self) -> usize {
        self.jobs.lock().map_or(0, |j| j.len())
    }

    fn job(&self, uid: &str) -> Option<Running> {
        self.jobs.lock().ok()?.get(uid).cloned()
    }

    fn put_job(&self, uid: &str, r: Running) {
        if let Ok(mut j) = self.jobs.lock() {
            j.insert(uid.to_string(), r);
        }
    }

    /// The job stopped (suspended, deleted) and is recorded: its orchestrator goes with
    /// the last handle.
    fn drop_job(&self, uid: &str) {
        if let Ok(mut j) = self.jobs.lock() {
            j.remove(uid);
        }
    }

    /// The job ended (Succeeded or Failed, status written): as [`Ctx::drop_job`], and it
    /// is never started again by this process.
    fn end_job(&self, uid: &str) {
        self.drop_job(uid);
        if let Ok(mut e) = self.ended.lock() {
            e.insert(uid.to_string());
        }
    }

    fn has_ended(&self, uid: &str) -> bool {
        self.ended.lock().is_ok_and(|e| e.contains(uid))
    }

    fn forget(&self, uid: &str) {
        self.drop_job(uid);
        if let Ok(mut w) = self.written.lock() {
            w.remove(uid);
        }
        if let Ok(mut e) = self.ended.lock() {
            e.remove(uid);
        }
    }

    fn free_port(&self) -> u16 {
        if self.config.grpc_port_base == 0 {
            return 0;
        }
        let used: Vec<u16> = self
            .jobs
            .lock()
            .map(|j| j.values().map(|r| r.port).collect())
            .unwrap_or_default();
        (self.config.grpc_port_base..u16::MAX)
            .find(|p| !used.contains(p))
            .unwrap_or(0)
    }
}

/// A RenderJob the reconciler cannot run: the field and why. The CRD's schema rejects
/// most of these at the API server; this is the same check for RenderJobs that did
/// not pass through one (`rayfarm-operator local`, an older CRD).
pub fn validate(rj: &RenderJob) -> Result<(), (String, String)> {
    let spec = &rj.spec;
    let bad = |f: &str, m: String| Err((f.to_string(), m));
    let name = rj.metadata.name.as_deref().unwrap_or_default();
    if !valid_name(name) {
        return bad(
            "metadata.name",
            format!(
                "'{name}' must be at most {} characters of lower-case letters, digits and '-', starting with a letter and ending with a letter or digit",
                crate::crd::MAX_NAME
            ),
        );
    }
    if spec.scene.trim().is_empty() {
        return bad("spec.scene", "must name a prepared scene".into());
    }
    if spec.output.trim().is_empty() {
        return bad("spec.output", "must name where the image goes".into());
    }
    if spec.workers == 0 {
        return bad("spec.workers", "must be at least 1".into());
    }
    if let Some(r) = &spec.resolution
        && (r.width == 0 || r.height == 0)
    {
        return bad(
            "spec.resolution",
            format!("{}x{} has no pixels", r.width, r.height),
        );
    }
    if spec.samples_per_pixel == Some(0) {
        return bad("spec.samplesPerPixel", "must be at least 1".into());
    }
    if spec.max_depth == Some(0) {
        return bad("spec.maxDepth", "must be at least 1".into());
    }
    if let Some(q) = &spec.ray_queue
        && q.workers_per_shard == 0
    {
        return bad("spec.rayQueue.workersPerShard", "must be at least 1".into());
    }
    if let (Some(p), Some(r)) = (&spec.profiling, &spec.resolution)
        && (p.width > r.width || p.height > r.height)
    {
        return bad(
            "spec.profiling",
            format!(
                "{}x{} is larger than the resolution {}x{}",
                p.width, p.height, r.width, r.height
            ),
        );
    }
    if let Some(n) = spec.stop.as_ref().and_then(|s| s.noise)
        && !(n.is_finite() && n > 0.0)
    {
        return bad(
            "spec.stop.noise",
            format!("{n}: must be a relative error above 0, e.g. 0.02"),
        );
    }
    for (field, d) in [
        (
            "spec.stop.timeLimit",
            spec.stop.as_ref().and_then(|s| s.time_limit.as_deref()),
        ),
        (
            "spec.preview.every",
            spec.preview.as_ref().and_then(|p| p.every.as_deref()),
        ),
    ] {
        if let Some(d) = d {
            match humantime::parse_duration(d) {
                Ok(t) if field == "spec.preview.every" && t.is_zero() => {
                    return bad(field, "must be longer than 0s".into());
                }
                Ok(_) => {}
                Err(e) => {
                    return bad(
                        field,
                        format!("'{d}' is not a duration such as 90s, 10m or 1h 30m ({e})"),
                    );
                }
            }
        }
    }
    if let Some(m) = spec
        .worker_resources
        .as_ref()
        .and_then(|r| r.memory.as_ref().map(crate::crd::Quantity::as_str))
        && parse_quantity(m).is_none()
    {
        return bad(
            "spec.workerResources.memory",
            format!("'{m}' is not a memory quantity (e.g. 1536Mi, 4Gi)"),
        );
    }
    Ok(())
}

/// A job whose film cannot fit where it is held, refused before anything starts: in the
/// operator, which assembles the image (`memory_limit`, its own limit), and in an Accum
/// worker, which holds the film (`spec.workerResources.memory`). The field named is the
/// one that sets the film's size.
pub fn fits_limits(
    spec: &RenderJobSpec,
    m: &Manifest,
    memory_limit: Option<u64>,
) -> Result<(), (String, rayfarm_render::fits::TooBig)> {
    use rayfarm_render::fits::{ASSEMBLY_PIXEL_BYTES, ORCHESTRATOR_BASE_BYTES, check, gib, pixels};
    let size = m.film.bounds.size();
    let field = if spec.resolution.is_some() {
        "spec.resolution"
    } else {
        "spec.scene"
    };
    let what = format!("a {}x{} film", size.x, size.y);
    let err = |e| (field.to_string(), e);
    // A noise target: the estimate's sums beside the image.
    let noise = spec.stop.as_ref().is_some_and(|s| s.noise.is_some());
    if let Some(limit) = memory_limit {
        check(
            &what,
            &format!(
                "in the operator when its image is assembled ({} bytes per pixel and {})",
                ASSEMBLY_PIXEL_BYTES + if noise { NOISE_PIXEL_BYTES } else { 0 },
                gib(ORCHESTRATOR_BASE_BYTES)
            ),
            pixels(size.x, size.y)
                * (ASSEMBLY_PIXEL_BYTES + if noise { NOISE_PIXEL_BYTES } else { 0 })
                + ORCHESTRATOR_BASE_BYTES,
            limit,
            "the operator's memory limit (the chart's resources.limits.memory)",
        )
        .map_err(err)?;
    }
    if let Some(w) = spec
        .worker_resources
        .as_ref()
        .and_then(|r| r.memory.as_ref().map(crate::crd::Quantity::as_str))
        .and_then(parse_quantity)
    {
        use rayfarm_render::distributed::memory::{RESERVE_BYTES, load_peak_bytes};
        use rayfarm_render::distributed::service::Service;
        check(
            &what,
            "in the Accum worker that holds it (36 bytes per pixel and the worker's reserve)",
            load_peak_bytes(m, &[Service::Accum]) + RESERVE_BYTES,
            w,
            "spec.workerResources.memory",
        )
        .map_err(err)?;
    }
    Ok(())
}

/// Whether `name` keeps every object name and label value derived from it valid (the
/// CRD's rule on `metadata.name`).
pub fn valid_name(name: &str) -> bool {
    let b = name.as_bytes();
    !b.is_empty()
        && b.len() <= crate::crd::MAX_NAME
        && b[0].is_ascii_lowercase()
        && b[b.len() - 1].is_ascii_alphanumeric()
        && b.iter()
            .all(|&c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == b'-')
}

/// Bytes of a Kubernetes memory quantity (`4Gi`, `1536Mi`, `2G`, `500M`, `1e9`); `None`
/// for anything else.
pub fn parse_quantity(q: &str) -> Option<u64> {
    let q = q.trim();
    let units: [(&str, f64); 12] = [
        ("Ki", 1024.0),
        ("Mi", 1024f64.powi(2)),
        ("Gi", 1024f64.powi(3)),
        ("Ti", 1024f64.powi(4)),
        ("Pi", 1024f64.powi(5)),
        ("Ei", 1024f64.powi(6)),
        ("k", 1e3),
        ("M", 1e6),
        ("G", 1e9),
        ("T", 1e12),
        ("P", 1e15),
        ("E", 1e18),
    ];
    let (num, mult) = units
        .iter()
        .find_map(|(u, m)| q.strip_suffix(u).map(|n| (n, *m)))
        .unwrap_or((q, 1.0));
    let v: f64 = num.parse().ok()?;
    let b = v * mult;
    (b.is_finite() && (1.0..1.8e19).contains(&b)).then(|| b.round() as u64)
}

pub(crate) fn now() -> String {
    k8s_openapi::jiff::Timestamp::now().to_string()
}

/// Set condition `type_` (keeping its transition time when the status does not change).
pub fn set_condition(
    st: &mut RenderJobStatus,
    type_: &str,
    status: bool,
    reason: &str,
    message: &str,
    generation: i64,
) {
    let s = if status { "True" } else { "False" };
    let time = match st.conditions.iter().find(|c| c.type_ == type_) {
        Some(c) if c.status == s => c.last_transition_time.clone(),
        _ => now(),
    };
    st.conditions.retain(|c| c.type_ != type_);
    st.conditions.push(Condition {
        type_: type_.into(),
        status: s.into(),
        reason: reason.into(),
        message: message.into(),
        last_transition_time: time,
        observed_generation: Some(generation),
    });
    st.conditions.sort_by(|a, b| a.type_.cmp(&b.type_));
}

/// What the noise estimate of a render in chunks holds per pixel in the operator: the
/// batch sums (three f64) and the last image's Σw·Y and Σw (two f64).
pub const NOISE_PIXEL_BYTES: u64 = 5 * 8;

/// How long a chunk of samples lasts when `spec.preview` does not say.
pub const PREVIEW_EVERY: Duration = Duration::from_secs(30);

/// The chunks a render goes in (`spec.stop`, `spec.preview`; none: one batch of every
/// sample). Durations were validated ([`validate`]).
pub fn chunk_plan(spec: &RenderJobSpec) -> Option<ChunkPlan> {
    let parse = |d: Option<&str>| d.and_then(|d| humantime::parse_duration(d).ok());
    let time_limit = parse(spec.stop.as_ref().and_then(|s| s.time_limit.as_deref()));
    let noise = spec.stop.as_ref().and_then(|s| s.noise);
    let every = spec
        .preview
        .as_ref()
        .map(|p| parse(p.every.as_deref()).unwrap_or(PREVIEW_EVERY));
    if time_limit.is_none() && noise.is_none() && every.is_none() {
        return None;
    }
    Some(ChunkPlan {
        time_limit,
        noise,
        chunk_seconds: every.unwrap_or(PREVIEW_EVERY).as_secs_f64(),
    })
}

/// Number of shards for a job.
pub fn shards_for(spec: &RenderJobSpec) -> u32 {
    let per = spec
        .ray_queue
        .as_ref()
        .map_or(10, |q| q.workers_per_shard.max(1));
    spec.workers.div_ceil(per).max(1)
}

fn manifest_for(
    spec: &RenderJobSpec,
    bytes: &[u8],
    name: &str,
) -> Result<Manifest, rayfarm_render::prepared::LoadError> {
    let mut m = parse_manifest(bytes, name)?;
    apply_overrides(
        &mut m,
        &rayfarm_render::builder::Overrides {
            spp: spec.samples_per_pixel,
            resolution: spec
                .resolution
                .as_ref()
                .map(|r| glam::UVec2::new(r.width, r.height)),
            max_depth: spec.max_depth,
            seed: None,
        },
    );
    Ok(m)
}

pub(crate) async fn set_phase<P: Platform, O: Orchestrators>(
    ctx: &Ctx<P, O>,
    job: &JobRef,
    st: &mut RenderJobStatus,
    phase: &str,
    message: &str,
) -> Result<(), PlatformError> {
    let changed = st.phase.as_deref() != Some(phase);
    st.phase = Some(phase.into());
    st.observed_generation = Some(job.generation);
    let (ready, progressing, failed) = match phase {
        // A plan is the job's end as a render is.
        "Succeeded" | "Planned" => (true, false, false),
        "Failed" => (false, false, true),
        "Suspended" => (false, false, false),
        _ => (false, true, false),
    };
    set_condition(st, "Ready", ready, phase, message, job.generation);
    set_condition(
        st,
        "Progressing",
        progressing,
        phase,
        message,
        job.generation,
    );
    set_condition(st, "Failed", failed, phase, message, job.generation);
    if phase == "Succeeded" || phase == "Planned" || phase == "Failed" {
        st.completion_time.get_or_insert_with(now);
    }
    write_status(ctx, job, st).await?;
    if changed {
        ctx.platform
            .event(job, phase == "Failed", phase, message)
            .await;
    }
    Ok(())
}

/// Patch the job's status unless it is the one this process wrote last (a long render
/// polls its orchestrator every second: an unchanged status costs no API call).
async fn write_status<P: Platform, O: Orchestrators>(
    ctx: &Ctx<P, O>,
    job: &JobRef,
    st: &RenderJobStatus,
) -> Result<(), PlatformError> {
    let same = ctx
        .written
        .lock()
        .is_ok_and(|w| w.get(&job.uid) == Some(st));
    if same {
        return Ok(());
    }
    ctx.platform.patch_status(job, st).await?;
    if let Ok(mut w) = ctx.written.lock() {
        w.insert(job.uid.clone(), st.clone());
    }
    Ok(())
}

/// One reconcile step of `rj`: which phase it is in decides what to do.
pub async fn reconcile<P: Platform, O: Orchestrators>(
    rj: &RenderJob,
    ctx: &Ctx<P, O>,
) -> Result<Next, ReconcileError> {
    let job = JobRef::of(rj);
    if rj.metadata.deletion_timestamp.is_some() {
        return deleted(rj, &job, ctx).await;
    }
    if ctx.platform.add_finalizer(rj).await? {
        return Ok(Next::Requeue(Duration::ZERO));
    }
    let mut st = rj.status.clone().unwrap_or_default();
    let phase = st.phase.clone().unwrap_or_default();
    // A plan, then the render: `spec.plan` unset on a Planned job renders it (the plan
    // stays in the status beside the render's progress).
    let go = phase == "Planned" && !rj.spec.plan && ctx.job(&job.uid).is_none();
    if go {
        ctx.forget(&job.uid);
        st.start_time = None;
        st.completion_time = None;
    } else if phase == "Succeeded"
        || phase == "Planned"
        || phase == "Failed"
        || ctx.has_ended(&job.uid)
    {
        return Ok(Next::AwaitChange);
    }
    if let Err((field, msg)) = validate(rj) {
        return invalid(&job, ctx, &mut st, &format!("{field} {msg}")).await;
    }
    if rj.spec.suspend {
        return suspended(&job, ctx, &mut st).await;
    }
    let Some(mut run) = ctx.job(&job.uid) else {
        return start(rj, &job, ctx, &mut st).await;
    };
    // Running: follow the orchestrator. Workers gone are reported on every path (a worker
    // deleted just before the job ends is reported too).
    let pr = run.rt.progress();
    report_worker_failures(&ctx.platform, &job).await?;
    report_departures(ctx, &job, &mut run).await;
    if let Some(err) = pr.error.clone() {
        return failed(&job, ctx, &mut st, &run, &err).await;
    }
    if pr.phase == "planned" {
        return planned(&job, ctx, &mut st, &run).await;
    }
    if pr.phase == "succeeded" {
        if run.allocation.is_none() && run.rt.allocation().is_some() {
            // A render that ended between two polls still passes through Rendering (its
            // allocation recorded, its Event sent) before Succeeded.
            let rendering = Progress {
                phase: "rendering".into(),
                ..pr.clone()
            };
            running(rj, &job, ctx, &mut st, run, &rendering).await?;
            return Ok(Next::Requeue(Duration::ZERO));
        }
        return succeeded(rj, &job, ctx, &mut st, run).await;
    }
    running(rj, &job, ctx, &mut st, run, &pr).await
}

/// [`reconcile`], with its errors reported where users look: a Warning Event on the
/// RenderJob (`kubectl describe rj`) and the log. The controller retries either way.
pub async fn reconcile_reporting<P: Platform, O: Orchestrators>(
    rj: &RenderJob,
    ctx: &Ctx<P, O>,
) -> Result<Next, ReconcileError> {
    let r = reconcile(rj, ctx).await;
    if let Err(e) = &r {
        let job = JobRef::of(rj);
        tracing::warn!(renderjob = %format!("{}/{}", job.namespace, job.name), error = %e, "reconcile failed; retrying");
        ctx.platform
            .event(&job, true, "ReconcileError", &format!("{e} (retrying)"))
            .await;
    }
    r
}

/// The RenderJob is being deleted: stop its job, clean up, let it go.
async fn deleted<P: Platform, O: Orchestrators>(
    rj: &RenderJob,
    job: &JobRef,
    ctx: &Ctx<P, O>,
) -> Result<Next, ReconcileError> {
    if let Some(r) = ctx.job(&job.uid) {
        r.rt.stop("the RenderJob was deleted");
    }
    ctx.platform.cleanup(job).await?;
    ctx.platform.remove_finalizer(rj).await?;
    ctx.forget(&job.uid);
    Ok(Next::AwaitChange)
}

/// The spec cannot run: Failed, with a condition naming the field.
async fn invalid<P: Platform, O: Orchestrators>(
    job: &JobRef,
    ctx: &Ctx<P, O>,
    st: &mut RenderJobStatus,
    msg: &str,
) -> Result<Next, ReconcileError> {
    set_condition(st, "Failed", true, "InvalidSpec", msg, job.generation);
    set_phase(ctx, job, st, "Failed", msg).await?;
    Ok(Next::AwaitChange)
}

/// Suspended: stop the job and remove its workers and shards.
async fn suspended<P: Platform, O: Orchestrators>(
    job: &JobRef,
    ctx: &Ctx<P, O>,
    st: &mut RenderJobStatus,
) -> Result<Next, ReconcileError> {
    if let Some(r) = ctx.job(&job.uid) {
        r.rt.stop("the RenderJob was suspended");
    }
    ctx.platform.cleanup(job).await?;
    st.progress = None;
    set_phase(ctx, job, st, "Suspended", "suspended: no workers run").await?;
    ctx.drop_job(&job.uid);
    Ok(Next::AwaitChange)
}

/// Pending → Profiling: token, shards, scene, orchestrator, the worker pool.
async fn start<P: Platform, O: Orchestrators>(
    rj: &RenderJob,
    job: &JobRef,
    ctx: &Ctx<P, O>,
    st: &mut RenderJobStatus,
) -> Result<Next, ReconcileError> {
    let p = &ctx.platform;
    let spec = &rj.spec;
    let phase = st.phase.clone().unwrap_or_default();
    // A job running without a runtime here: the operator restarted (or another
    // replica led before). Its shards, token and workers are still there, and its
    // orchestrator continues the render from the journal on the shards.
    let restarted = phase == "Profiling" || phase == "Rendering";
    // A .pbrt scene is prepared first, by a Job (or an earlier prepare of the same
    // inputs is reused), before any shard or worker is made.
    let scene = if crate::prepare::is_scene_file(&spec.scene) {
        match crate::prepare::prepared_scene(job, ctx, spec, st).await? {
            Ok(url) => url,
            Err(next) => return Ok(next),
        }
    } else {
        spec.scene.clone()
    };
    if st.phase.is_none() || phase == "Suspended" || phase == "Preparing" || phase == "Planned" {
        st.start_time.get_or_insert_with(now);
        st.allocation = None;
        set_phase(ctx, job, st, "Pending", "creating the ray-queue shards").await?;
    }
    let token = p.ensure_token(job).await?;
    let redis_image = spec
        .images
        .as_ref()
        .and_then(|i| i.redis.clone())
        .unwrap_or_else(|| ctx.config.redis_image.clone());
    let Some(shards) = p
        .ensure_shards(job, shards_for(spec), &token, &redis_image)
        .await?
    else {
        return Ok(Next::Requeue(ctx.config.pending_poll));
    };
    let (store_url, bytes) = match p.read_manifest(job, &scene, secret(spec)).await {
        Ok(x) => x,
        Err(e) => return scene_failed(ctx, job, st, &e.to_string()).await,
    };
    let m = match manifest_for(spec, &bytes, &scene) {
        Ok(m) => m,
        Err(e) => return scene_failed(ctx, job, st, &e.to_string()).await,
    };
    if !restarted && let Err((field, e)) = fits_limits(spec, &m, ctx.config.memory_limit) {
        set_phase(ctx, job, st, "Failed", &format!("{field}: {e}")).await?;
        p.cleanup(job).await?;
        ctx.end_job(&job.uid);
        return Ok(Next::AwaitChange);
    }
    let services = services_of(&m);
    // The spec's pass as written (paths of 5 bounces, enough to see where rays go), or
    // 960 pixels wide in the film's aspect at 1 spp.
    let profile = Some(match &spec.profiling {
        Some(pr) => ProfilePass {
            width: pr.width,
            height: Some(pr.height),
            spp: pr.samples_per_pixel,
            depth: 5,
        },
        None => ProfilePass::new(960, 5),
    });
    let plan = JobPlan {
        name: format!("{}/{}", job.namespace, job.name),
        token: token.clone(),
        store_url,
        manifest: m,
        manifest_hash: rayfarm_render::prepared::manifest_hash(&bytes),
        shards,
        workers: spec.workers,
        bag_bytes: 1 << 20,
        codec: "lz4".into(),
        profile,
        cost: CostModel::default(),
        heartbeat: Duration::from_millis(500),
        dead_after: ctx.config.dead_after,
        // The pod's memory limit is the worker's budget (validated above).
        worker_memory: spec
            .worker_resources
            .as_ref()
            .and_then(|r| r.memory.as_ref().map(crate::crd::Quantity::as_str))
            .and_then(parse_quantity),
        in_hand: 256,
        stall_after: Duration::from_secs(600),
        adopt: false,
        replicate_root: true,
        durable: true,
        plan_only: spec.plan,
        chunks: chunk_plan(spec),
    };
    let (rt, port) = ctx.orchestrators.start(plan, ctx.free_port()).await?;
    // Continued from a journal, the render phase has its allocation already.
    let resumed = rt.allocation().map(|a| allocation_status(&a));
    // Paths/s counts from what the journal had done, not from zero.
    let done0 = rt.progress().paths_done;
    let mut run = Running {
        rt: Arc::from(rt),
        port,
        token,
        pool: Pool {
            replicas: spec.workers,
        },
        applied: false,
        allocation: resumed.clone(),
        last: (Instant::now(), done0),
        rate: 0.0,
        output: None,
        output_failures: 0,
        departures_reported: 0,
        preview_seq: 0,
        outcome: None,
    };
    // From here the job is running: a failed call below is retried by the next
    // reconcile, with this orchestrator.
    ctx.put_job(&job.uid, run.clone());
    apply_pool(rj, job, ctx, &mut run).await?;
    if restarted {
        let msg = match &resumed {
            Some(a) => format!(
                "the operator restarted: the render continues from the job's journal on its shards ({})",
                a.summary
            ),
            None => "the operator restarted before the render phase was journaled: profiling again"
                .into(),
        };
        ctx.platform.event(job, false, "Resumed", &msg).await;
    }
    if let Some(a) = resumed {
        st.allocation = Some(a);
        set_phase(
            ctx,
            job,
            st,
            "Rendering",
            "rendering (continued after a restart)",
        )
        .await?;
        return Ok(Next::Requeue(ctx.config.poll));
    }
    set_phase(
        ctx,
        job,
        st,
        "Profiling",
        &format!(
            "profiling on {} workers ({} services)",
            spec.workers,
            services.len()
        ),
    )
    .await?;
    Ok(Next::Requeue(ctx.config.poll))
}

/// Expose the job's orchestrator and run its worker pool; records that it runs.
async fn apply_pool<P: Platform, O: Orchestrators>(
    rj: &RenderJob,
    job: &JobRef,
    ctx: &Ctx<P, O>,
    run: &mut Running,
) -> Result<(), ReconcileError> {
    let p = &ctx.platform;
    let url = p.expose_orchestrator(job, run.port).await?;
    p.scale_workers(
        job,
        &worker_setup(&rj.spec, &ctx.config, url, run.token.clone()),
        &run.pool,
    )
    .await?;
    run.applied = true;
    ctx.put_job(&job.uid, run.clone());
    Ok(())
}

/// The scene cannot be read: Failed, and nothing left running.
pub(crate) async fn scene_failed<P: Platform, O: Orchestrators>(
    ctx: &Ctx<P, O>,
    job: &JobRef,
    st: &mut RenderJobStatus,
    e: &str,
) -> Result<Next, ReconcileError> {
    set_phase(ctx, job, st, "Failed", &format!("spec.scene: {e}")).await?;
    ctx.platform.cleanup(job).await?;
    ctx.end_job(&job.uid);
    Ok(Next::AwaitChange)
}

/// Events for the workers gone from the job since the last look, as the orchestrator
/// saw them: a Warning `WorkerLost` for one declared dead (killed, OOM, node or network
/// gone: its bags are redone), a Normal `WorkerLeft` for one that left on SIGTERM (a pod
/// deleted, evicted or scaled away: it committed its work first). A pod deleted leaves
/// no failed container behind for [`report_worker_failures`] to see.
async fn report_departures<P: Platform, O: Orchestrators>(
    ctx: &Ctx<P, O>,
    job: &JobRef,
    run: &mut Running,
) {
    let gone = run.rt.departures(run.departures_reported);
    if gone.is_empty() {
        return;
    }
    run.departures_reported += gone.len();
    ctx.put_job(&job.uid, run.clone());
    for d in gone {
        let (reason, then) = if d.dead {
            ("WorkerLost", "its bags are reassigned")
        } else {
            ("WorkerLeft", "its committed work is kept")
        };
        ctx.platform
            .worker_event(
                job,
                &d.worker,
                d.dead,
                reason,
                &format!("{}; {then}", d.what),
            )
            .await;
    }
}

/// Events for the worker pods that failed since the last look (their bags are redone).
async fn report_worker_failures<P: Platform>(p: &P, job: &JobRef) -> Result<(), PlatformError> {
    for f in p.worker_failures(job).await? {
        p.worker_event(
            job,
            &f.worker,
            true,
            "WorkerFailed",
            &format!("{}; its bags are reassigned", f.what),
        )
        .await;
    }
    Ok(())
}

/// The orchestrator failed the job: stop it, clean up, Failed.
async fn failed<P: Platform, O: Orchestrators>(
    job: &JobRef,
    ctx: &Ctx<P, O>,
    st: &mut RenderJobStatus,
    run: &Running,
    err: &str,
) -> Result<Next, ReconcileError> {
    run.rt.stop("failed");
    ctx.platform.cleanup(job).await?;
    set_phase(ctx, job, st, "Failed", err).await?;
    ctx.end_job(&job.uid);
    Ok(Next::AwaitChange)
}

/// The render is done: write the output, clean up, Succeeded. The encoded image is
/// kept until it is written: a store that fails is tried again
/// ([`OperatorConfig::output_attempts`] times) before the job fails.
async fn succeeded<P: Platform, O: Orchestrators>(
    rj: &RenderJob,
    job: &JobRef,
    ctx: &Ctx<P, O>,
    st: &mut RenderJobStatus,
    mut run: Running,
) -> Result<Next, ReconcileError> {
    let p = &ctx.platform;
    let files = match run.output.clone() {
        Some(f) => f,
        None => {
            let Some(result) = run.rt.take_result() else {
                return Ok(Next::Requeue(ctx.config.poll));
            };
            // Handed over once: the job's own totals are reported now, once.
            p.event(job, false, "Rendered", &rendered_note(&result))
                .await;
            run.outcome = Some((
                result.spp,
                result.stopped.map(|s| format!("{s:?}")),
                result.error,
            ));
            let files =
                Arc::new(encode_outputs(&job.name, &result.image).map_err(PlatformError::from)?);
            run.output = Some(files.clone());
            ctx.put_job(&job.uid, run.clone());
            files
        }
    };
    match p
        .write_output(job, &rj.spec.output, secret(&rj.spec), files)
        .await
    {
        Ok(url) => {
            st.output_url = Some(url.clone());
            if let Some((spp, stopped, error)) = run.outcome.clone() {
                st.samples_per_pixel = Some(spp);
                st.stopped_by = stopped;
                st.estimated_error = error.map(|e| (e * 1e5).round() / 1e5);
            }
            let total = st.progress.as_ref().map_or(0, |x| x.paths_total);
            st.progress = Some(JobProgress {
                paths_done: total,
                paths_total: total,
                percent: "100%".into(),
                paths_per_second: run.rate.round(),
            });
            p.cleanup(job).await?;
            set_phase(ctx, job, st, "Succeeded", &format!("wrote {url}")).await?;
        }
        Err(e) if run.output_failures + 1 < ctx.config.output_attempts => {
            run.output_failures += 1;
            ctx.put_job(&job.uid, run.clone());
            p.event(
                job,
                true,
                "OutputRetry",
                &format!(
                    "spec.output: {e} (attempt {} of {}; trying again)",
                    run.output_failures, ctx.config.output_attempts
                ),
            )
            .await;
            return Ok(Next::Requeue(ctx.config.poll * 5));
        }
        Err(e) => {
            p.cleanup(job).await?;
            set_phase(ctx, job, st, "Failed", &format!("spec.output: {e}")).await?;
        }
    }
    ctx.end_job(&job.uid);
    Ok(Next::AwaitChange)
}

/// A plan-only job profiled: its forecast in the status, nothing left running, Planned.
async fn planned<P: Platform, O: Orchestrators>(
    job: &JobRef,
    ctx: &Ctx<P, O>,
    st: &mut RenderJobStatus,
    run: &Running,
) -> Result<Next, ReconcileError> {
    let Some(plan) = run.rt.forecast() else {
        return Ok(Next::Requeue(ctx.config.poll));
    };
    let status = plan_status(&plan);
    let a = &status.asked;
    let f = &status.fastest_at_same_cost;
    let mut msg = format!(
        "planned: {} workers ({}), {:.1} s, {:.4} CPU-hours, {} a worker, {} ray transfers, {} bytes on the wire",
        a.workers,
        a.allocation,
        a.render_seconds,
        a.cpu_hours,
        a.worker_memory,
        a.ray_transfers,
        a.wire_bytes
    );
    if f.workers != a.workers {
        msg += &format!(
            "; fastest at no more CPU-hours: {} workers, {:.1} s",
            f.workers, f.render_seconds
        );
    }
    st.plan = Some(status);
    st.progress = None;
    ctx.platform.cleanup(job).await?;
    set_phase(ctx, job, st, "Planned", &msg).await?;
    ctx.end_job(&job.uid);
    Ok(Next::AwaitChange)
}

/// A forecast as the status shows it.
fn plan_status(p: &rayfarm_render::distributed::forecast::Plan) -> PlanStatus {
    let one = |f: &rayfarm_render::distributed::forecast::Forecast| {
        let memory = f.worker_memory_bytes.iter().copied().max().unwrap_or(0);
        ForecastStatus {
            workers: f.workers,
            allocation: f.allocation_summary.clone(),
            worker_memory: quantity_mi(memory),
            worker_memory_bytes: memory,
            render_seconds: round3(f.render_seconds),
            load_seconds: round3(f.load_seconds),
            cpu_hours: (f.cpu_hours * 1e6).round() / 1e6,
            ray_transfers: f.ray_transfers.round() as u64,
            wire_bytes: f.wire_bytes.round() as u64,
            redis_bytes_per_second: f.redis_bytes_per_second.round() as u64,
            traffic_from_trial: f.traffic_from_trial,
        }
    };
    PlanStatus {
        paths: p.paths,
        profiled_paths: p.profile.paths,
        profile_seconds: round3(p.profile.seconds),
        asked: one(&p.asked),
        fastest_at_same_cost: one(&p.fastest_at_same_cost),
    }
}

fn round3(x: f64) -> f64 {
    (x * 1e3).round() / 1e3
}

/// `bytes` as a Kubernetes quantity in whole MiB, rounded up (`412Mi`): a memory limit
/// of at least it holds the worker.
pub fn quantity_mi(bytes: u64) -> String {
    format!("{}Mi", bytes.div_ceil(1 << 20))
}

/// The note of the `Rendered` event: the job's own totals over its phases (profiling,
/// then render), as `paths=N seconds=S bytesSent=B bytesReceived=R rays=N
/// rayTransfers=N phases=profiling+render`. The first three are what the dashboard's rate panels
/// integrate to over the job:
///
/// - `paths`: camera paths the workers generated ([`RunStats::paths`]; in a complete
///   phase each finished once), counted by the orchestrator's
///   `rayfarm_paths_completed_total` as the accepted acknowledgements' finished paths;
/// - `bytesSent`: bytes of the bags the workers sealed, headers and compressed payloads
///   ([`RunStats::bytes_compressed`]), the workers' `rayfarm_bytes_sent_total`;
/// - `bytesReceived`: bytes of every bag the scheduler was given, the camera bags and
///   the workers' output (`orchestrator.total.bytes`; each bag is processed once), the
///   workers' `rayfarm_bytes_received_total`;
/// - `seconds`: the phases' wall time; `rays`: closest-hit and shadow rays (as
///   `rayfarm render --stats` counts them; not what `rayfarm_rays_traced_total` counts);
/// - `rayTransfers`: rays the workers sent to another service in bags
///   ([`RunStats::ray_transfers`]), what a plan's `rayTransfers` predicts for the render
///   phase (a one-treelet scene sends none).
///
/// `paths` and `bytesSent` sum the workers' reports: exact when no worker died (a dead
/// worker's report is lost, the counters it was scraped with are not).
fn rendered_note(result: &JobResult) -> String {
    let profile = result.profile.as_ref().map(|(p, _)| &p.run);
    let runs: Vec<_> = profile.into_iter().chain([&result.render.run]).collect();
    let sum = |f: fn(&RunStats) -> u64| runs.iter().copied().map(f).sum::<u64>();
    format!(
        "paths={} seconds={:.2} bytesSent={} bytesReceived={} rays={} rayTransfers={} phases={}",
        sum(|r| r.paths),
        runs.iter().map(|r| r.seconds).sum::<f64>(),
        sum(|r| r.bytes_compressed),
        sum(|r| r.orchestrator.total.bytes),
        sum(|r| r.closest_rays + r.shadow_rays),
        sum(|r| r.ray_transfers),
        if profile.is_some() {
            "profiling+render"
        } else {
            "render"
        },
    )
}

/// Profiling or Rendering: keep the pool running (re-applied when it was deleted),
/// record the allocation once profiling chose it (the orchestrator gives the same pods
/// their render services), and the progress and paths/s (at most every
/// [`OperatorConfig::status_every`]).
async fn running<P: Platform, O: Orchestrators>(
    rj: &RenderJob,
    job: &JobRef,
    ctx: &Ctx<P, O>,
    st: &mut RenderJobStatus,
    mut run: Running,
    pr: &Progress,
) -> Result<Next, ReconcileError> {
    if pr.phase == "rendering"
        && run.allocation.is_none()
        && let Some(a) = run.rt.allocation()
    {
        // Profiling → Rendering: the same workers, their services per the allocation.
        run.allocation = Some(allocation_status(&a));
        ctx.put_job(&job.uid, run.clone());
    }
    if !run.applied || ctx.platform.pool_missing(job, &run.pool) {
        apply_pool(rj, job, ctx, &mut run).await?;
    }
    let previewed = write_preview(rj, job, ctx, st, &mut run).await;
    let phase = if run.allocation.is_some() {
        "Rendering"
    } else {
        "Profiling"
    };
    let changed = st.phase.as_deref() != Some(phase);
    let dt = run.last.0.elapsed();
    if !changed && !previewed && dt < ctx.config.status_every {
        return Ok(Next::Requeue(ctx.config.poll));
    }
    if dt.as_secs_f64() > 0.0 && pr.paths_done >= run.last.1 {
        run.rate = (pr.paths_done - run.last.1) as f64 / dt.as_secs_f64();
    }
    run.last = (Instant::now(), pr.paths_done);
    ctx.put_job(&job.uid, run.clone());
    st.progress = Some(JobProgress {
        paths_done: pr.paths_done,
        paths_total: pr.paths_total,
        percent: format!(
            "{}%",
            (100 * pr.paths_done)
                .checked_div(pr.paths_total)
                .unwrap_or(0)
        ),
        paths_per_second: run.rate.round(),
    });
    st.allocation = run.allocation.clone();
    if changed {
        let msg = match &run.allocation {
            Some(a) => format!("rendering on {}", a.summary),
            None => format!("profiling on {} workers", run.pool.replicas),
        };
        set_phase(ctx, job, st, phase, &msg).await?;
    } else {
        write_status(ctx, job, st).await?;
    }
    Ok(Next::Requeue(ctx.config.poll))
}

/// Write the orchestrator's newest preview as `preview.png` under `spec.output`, and
/// record it in the status (true: a new one was written). A store that fails is reported
/// (a Warning Event) and tried again with the next preview: the render goes on.
async fn write_preview<P: Platform, O: Orchestrators>(
    rj: &RenderJob,
    job: &JobRef,
    ctx: &Ctx<P, O>,
    st: &mut RenderJobStatus,
    run: &mut Running,
) -> bool {
    let Some(pv) = run.rt.preview().filter(|p| p.seq > run.preview_seq) else {
        return false;
    };
    run.preview_seq = pv.seq;
    ctx.put_job(&job.uid, run.clone());
    let img = &pv.image;
    let png = match rayfarm_render::imageio::encode_png_srgb(
        std::path::Path::new(PREVIEW_FILE),
        img.width,
        img.height,
        &img.rgb,
    ) {
        Ok(b) => b,
        Err(e) => {
            let msg = format!("encoding the preview: {e}");
            ctx.platform.event(job, true, "PreviewFailed", &msg).await;
            return false;
        }
    };
    let files = Arc::new(vec![(PREVIEW_FILE.to_string(), png)]);
    match ctx
        .platform
        .write_output(job, &rj.spec.output, secret(&rj.spec), files)
        .await
    {
        Ok(url) => {
            st.preview_url = Some(url);
            st.preview_samples_per_pixel = Some(pv.spp);
            true
        }
        Err(e) => {
            let msg = format!(
                "spec.output: writing {PREVIEW_FILE}: {e} (tried again with the next preview)"
            );
            ctx.platform.event(job, true, "PreviewFailed", &msg).await;
            false
        }
    }
}

/// The preview's name under `spec.output`.
pub const PREVIEW_FILE: &str = "preview.png";

/// An allocation as the status shows it.
fn allocation_status(a: &rayfarm_render::distributed::allocate::Allocation) -> AllocationStatus {
    AllocationStatus {
        summary: a.summary(),
        per_service: a
            .per_service
            .iter()
            .map(|(s, n)| (s.to_string(), *n))
            .collect(),
    }
}

/// The storage credentials Secret of `spec`.
fn secret(spec: &RenderJobSpec) -> Option<&str> {
    spec.storage_secret_ref.as_ref().map(|s| s.name.as_str())
}

/// How the job's workers are started.
fn worker_setup(
    spec: &RenderJobSpec,
    config: &OperatorConfig,
    url: String,
    token: String,
) -> WorkerSetup {
    WorkerSetup {
        orchestrator_url: url,
        token,
        image: spec
            .images
            .as_ref()
            .and_then(|i| i.worker.clone())
            .unwrap_or_else(|| config.worker_image.clone()),
        cpu: spec
            .worker_resources
            .as_ref()
            .and_then(|r| r.cpu.as_ref().map(|q| q.0.clone())),
        memory: spec
            .worker_resources
            .as_ref()
            .and_then(|r| r.memory.as_ref().map(|q| q.0.clone())),
        storage_secret: secret(spec).map(str::to_string),
    }
}

/// Why a finished job's image could not be encoded for its output.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    /// The EXR or PNG encoder failed.
    #[error("encoding the image: {0}")]
    Image(#[from] rayfarm_render::imageio::ImageError),
}

/// The job's EXR and PNG, as named files, encoded in memory: nothing goes through the
/// operator's `/tmp` (a 4K film is about 100 MB of EXR).
pub fn encode_outputs(
    name: &str,
    img: &rayfarm_render::render::Image,
) -> Result<Vec<(String, Vec<u8>)>, OutputError> {
    let exr = format!("{name}.exr");
    let png = format!("{name}.png");
    let e = rayfarm_render::imageio::encode_exr(
        std::path::Path::new(&exr),
        img.width,
        img.height,
        &img.rgb,
    )?;
    let p = rayfarm_render::imageio::encode_png_srgb(
        std::path::Path::new(&png),
        img.width,
        img.height,
        &img.rgb,
    )?;
    Ok(vec![(exr, e), (png, p)])
}

/// The real orchestrators: the gRPC server of [`rayfarm_orchestrator::grpc`] in this process.
pub struct InProcess {
    /// Address to bind (the port comes from the call).
    pub host: std::net::IpAddr,
    /// Count into these (served on the operator's `/metrics`) instead of a port per job.
    pub metrics: Option<(
        Arc<rayfarm_telemetry::metrics::Metrics>,
        std::net::SocketAddr,
    )>,
    /// How long a dropped job's series stay on `/metrics` (its last counts must reach
    /// a scraper that polls less often than the job's last seconds).
    pub metrics_linger: Duration,
}

struct Live(rayfarm_orchestrator::grpc::Handle, Duration);

impl Drop for Live {
    /// The operator dropped the job (finished, failed, deleted, suspended, or lost to an
    /// error): its orchestrator stops serving at once, so the port is free for the next
    /// job; its state and metric series go after the linger (a clone of the handle keeps
    /// them), so that the final counts are scraped.
    fn drop(&mut self) {
        self.0.shutdown();
        if !self.1.is_zero()
            && let Ok(rt) = tokio::runtime::Handle::try_current()
        {
            let (keep, linger) = (self.0.clone(), self.1);
            rt.spawn(async move {
                tokio::time::sleep(linger).await;
                drop(keep);
            });
        }
    }
}

impl JobRuntime for Live {
    fn progress(&self) -> rayfarm_orchestrator::plan::Progress {
        self.0.progress()
    }
    fn allocation(&self) -> Option<rayfarm_render::distributed::allocate::Allocation> {
        self.0.allocation()
    }
    fn take_result(&self) -> Option<rayfarm_orchestrator::plan::JobResult> {
        self.0.take_result()
    }
    fn forecast(&self) -> Option<rayfarm_render::distributed::forecast::Plan> {
        self.0.forecast()
    }
    fn preview(&self) -> Option<rayfarm_orchestrator::plan::Preview> {
        self.0.preview()
    }
    fn stop(&self, why: &str) {
        self.0.fail(why.to_string());
    }
    fn departures(&self, seen: usize) -> Vec<rayfarm_orchestrator::grpc::Departure> {
        self.0.departures(seen)
    }
}

#[tonic::async_trait]
impl Orchestrators for InProcess {
    async fn start(
        &self,
        plan: JobPlan,
        port: u16,
    ) -> Result<(Box<dyn JobRuntime>, u16), PlatformError> {
        let addr = std::net::SocketAddr::new(self.host, port);
        let h = self.start_at(plan.clone(), addr).await;
        let h = match h {
            // `::` on a host without IPv6 (a kernel booted with ipv6.disable=1): IPv4.
            Err(rayfarm_orchestrator::OrchestratorError::Bind { source, .. })
                if self.host == std::net::IpAddr::from(std::net::Ipv6Addr::UNSPECIFIED)
                    && unsupported_family(&source) =>
            {
                let v4 = std::net::SocketAddr::new(std::net::Ipv4Addr::UNSPECIFIED.into(), port);
                tracing::warn!(%addr, %v4, "no IPv6 here: the orchestrator listens on IPv4 only");
                self.start_at(plan, v4).await
            }
            other => other,
        }
        .map_err(PlatformError::Orchestrator)?;
        let port = h.addr.port();
        Ok((Box::new(Live(h, self.metrics_linger)), port))
    }
}

/// Whether a bind failed because the address family is missing (IPv6 disabled).
pub fn unsupported_family(e: &std::io::Error) -> bool {
    e.raw_os_error() == Some(libc::EAFNOSUPPORT) || e.kind() == std::io::ErrorKind::AddrNotAvailable
}

impl InProcess {
    async fn start_at(
        &self,
        plan: JobPlan,
        addr: std::net::SocketAddr,
    ) -> Result<rayfarm_orchestrator::grpc::Handle, rayfarm_orchestrator::OrchestratorError> {
        match &self.metrics {
            Some((m, at)) => {
                rayfarm_orchestrator::grpc::start_with_metrics(plan, addr, m, *at).await
            }
            None => {
                rayfarm_orchestrator::grpc::start(
                    plan,
                    addr,
                    std::net::SocketAddr::new(addr.ip(), 0),
                )
                .await
            }
        }
    }
}

/// Shared handle type for callers that keep the context in an `Arc`.
pub type SharedCtx<P, O> = Arc<Ctx<P, O>>;
