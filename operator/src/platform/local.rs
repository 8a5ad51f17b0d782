//! The operator without Kubernetes (`rayfarm-operator local`): the reconciler drives a
//! RenderJob on this machine. Shards are `redis-server` children, the worker pool is a
//! set of worker processes restarted when they die (as a Deployment would), the status
//! lives in memory, events go to stderr.
//!
//! With a state file ([`LocalPlatform::with_state_file`]) the job outlives this
//! process: the file holds the job's token and its shards' pids and ports, so the same
//! command started again (after a SIGKILL, an OOM kill) adopts the shards — and the
//! journal on them, from which the orchestrator continues the render — and stops what
//! the dead run left (its workers). The file goes when the job ends.

use super::{JobRef, OutputFiles, Platform, PlatformError, Pool, WorkerFailure, WorkerSetup};
use crate::crd::{RenderJob, RenderJobStatus};
use crate::reconcile::{Ctx, InProcess, Next, OperatorConfig, reconcile};
use rayfarm_orchestrator::cluster::{LocalError, RedisServer, reap_pid, spawn_worker_process};
use rayfarm_orchestrator::cluster::{alive, kill_adopted};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::ffi::OsString;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

struct Pools {
    setup: Option<WorkerSetup>,
    /// Live workers: pid → name.
    procs: BTreeMap<u32, String>,
    next: u32,
}

/// What a running job keeps on disk (see the module's doc).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Saved {
    /// The RenderJob's uid in this run.
    pub uid: String,
    /// The job token (the shards' password).
    pub token: String,
    /// The shards: pid and port of each `redis-server`.
    pub shards: Vec<(u32, u16)>,
    /// Pids of the worker processes.
    pub workers: Vec<u32>,
    /// The RenderJob's status as last patched.
    pub status: Option<RenderJobStatus>,
}

/// This machine as a [`Platform`].
pub struct LocalPlatform {
    state_file: Option<PathBuf>,
    saved: Mutex<Saved>,
    worker_command: Vec<OsString>,
    log_dir: Option<PathBuf>,
    token: Mutex<Option<String>>,
    redis: Mutex<Vec<RedisServer>>,
    pools: Mutex<Pools>,
    status: Mutex<RenderJobStatus>,
    failures: Mutex<Vec<WorkerFailure>>,
    /// Events published, in order.
    pub events: Mutex<Vec<String>>,
}

fn lerr(e: LocalError) -> PlatformError {
    PlatformError::Local(e.to_string())
}

impl LocalPlatform {
    /// A platform starting workers with `worker_command` (logs in `log_dir`).
    pub fn new(worker_command: Vec<OsString>, log_dir: Option<PathBuf>) -> LocalPlatform {
        LocalPlatform {
            state_file: None,
            saved: Mutex::new(Saved::default()),
            worker_command,
            log_dir,
            token: Mutex::new(None),
            redis: Mutex::new(Vec::new()),
            pools: Mutex::new(Pools {
                setup: None,
                procs: BTreeMap::new(),
                next: 0,
            }),
            status: Mutex::new(RenderJobStatus::default()),
            failures: Mutex::new(Vec::new()),
            events: Mutex::new(Vec::new()),
        }
    }

    /// Keep the job's runtime in `path` (and adopt what a previous run left there):
    /// the workers of a dead run are stopped now; its token and shards are taken over
    /// when the reconciler asks for them.
    pub fn with_state_file(mut self, path: PathBuf) -> Result<LocalPlatform, PlatformError> {
        let saved = match std::fs::read(&path) {
            Ok(b) => serde_json::from_slice::<Saved>(&b).map_err(|e| {
                PlatformError::Local(format!(
                    "{}: {e} (delete it to start the job afresh)",
                    path.display()
                ))
            })?,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Saved::default(),
            Err(e) => {
                return Err(PlatformError::Local(format!("{}: {e}", path.display())));
            }
        };
        let exe = self
            .worker_command
            .first()
            .and_then(|c| std::path::Path::new(c).file_name())
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        for &pid in &saved.workers {
            let cmd = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
            if alive(pid) && !exe.is_empty() && String::from_utf8_lossy(&cmd).contains(&exe) {
                tracing::info!(pid, "stopping a worker of the previous run");
                kill_adopted(pid);
            }
        }
        self.status = Mutex::new(saved.status.clone().unwrap_or_default());
        self.saved = Mutex::new(Saved {
            workers: Vec::new(),
            ..saved
        });
        self.state_file = Some(path);
        self.save();
        Ok(self)
    }

    /// The saved runtime (the uid a previous run gave the job, its token and shards).
    pub fn saved(&self) -> Saved {
        self.saved.lock().map(|s| s.clone()).unwrap_or_default()
    }

    /// Change the saved runtime and write it (atomically: a kill mid-write leaves the
    /// previous file).
    fn update(&self, f: impl FnOnce(&mut Saved)) {
        if let Ok(mut s) = self.saved.lock() {
            f(&mut s);
        }
        self.save();
    }

    fn save(&self) {
        let Some(path) = &self.state_file else { return };
        let Ok(s) = self.saved.lock().map(|s| s.clone()) else {
            return;
        };
        let tmp = path.with_extension("tmp");
        let write = || -> std::io::Result<()> {
            if let Some(d) = path.parent() {
                std::fs::create_dir_all(d)?;
            }
            std::fs::write(&tmp, serde_json::to_vec_pretty(&s).unwrap_or_default())?;
            std::fs::rename(&tmp, path)
        };
        if let Err(e) = write() {
            tracing::warn!(file = %path.display(), error = %e, "cannot save the job's state");
        }
    }

    /// The job's status as last patched.
    pub fn status(&self) -> RenderJobStatus {
        self.status.lock().map(|s| s.clone()).unwrap_or_default()
    }

    fn spawn(&self, p: &mut Pools) -> Result<(), PlatformError> {
        let Some(setup) = p.setup.clone() else {
            return Ok(());
        };
        p.next += 1;
        let name = format!("worker-{}", p.next);
        let pid = spawn_worker_process(
            &self.worker_command,
            &setup.orchestrator_url,
            &setup.token,
            &name,
            &[],
            &[],
            self.log_dir.as_deref(),
        )
        .map_err(lerr)?;
        p.procs.insert(pid, name);
        let pids: Vec<u32> = p.procs.keys().copied().collect();
        self.update(|s| s.workers = pids);
        Ok(())
    }

    /// Reap dead workers and restart them, as a Deployment restarts its pods.
    fn supervise(&self) -> Result<(), PlatformError> {
        let mut p = self
            .pools
            .lock()
            .map_err(|_| PlatformError::Local("lock".into()))?;
        let mut restart = Vec::new();
        p.procs.retain(|&pid, name| match reap_pid(pid) {
            Some((_, how, ok)) => {
                if !ok {
                    restart.push((name.clone(), how));
                }
                false
            }
            None => true,
        });
        for (name, how) in restart {
            if let Ok(mut f) = self.failures.lock() {
                f.push(WorkerFailure {
                    what: format!("worker {name} failed ({how})"),
                    worker: name,
                });
            }
            self.spawn(&mut p)?;
        }
        Ok(())
    }

    fn stop_all(&self) {
        if let Ok(mut p) = self.pools.lock() {
            for &pid in p.procs.keys() {
                // SAFETY: kill(2) on our own child.
                unsafe { libc::kill(pid as i32, libc::SIGTERM) };
            }
            let all: Vec<u32> = p.procs.keys().copied().collect();
            let deadline = std::time::Instant::now() + Duration::from_secs(10);
            let mut left = all;
            while !left.is_empty() && std::time::Instant::now() < deadline {
                left.retain(|&pid| reap_pid(pid).is_none());
                std::thread::sleep(Duration::from_millis(20));
            }
            for pid in left {
                // SAFETY: as above.
                unsafe { libc::kill(pid as i32, libc::SIGKILL) };
                let _ = rayfarm_orchestrator::cluster::reap_pid(pid);
            }
            p.procs.clear();
        }
        if let Ok(mut r) = self.redis.lock() {
            r.clear();
        }
        // Shards of a previous run that were never adopted (it ended before this one
        // needed them).
        for (pid, port) in self.saved().shards {
            drop(RedisServer::adopt(pid, port, ""));
        }
        // The job is over here: nothing is left to adopt.
        if let Some(path) = &self.state_file {
            let _ = std::fs::remove_file(path);
        }
    }
}

#[tonic::async_trait]
impl Platform for LocalPlatform {
    async fn ensure_token(&self, _job: &JobRef) -> Result<String, PlatformError> {
        let mut t = self
            .token
            .lock()
            .map_err(|_| PlatformError::Local("lock".into()))?;
        let saved = self.saved().token;
        let token = t
            .get_or_insert_with(|| {
                if !saved.is_empty() {
                    return saved;
                }
                format!(
                    "{:016x}{:016x}",
                    rand::random::<u64>(),
                    rand::random::<u64>()
                )
            })
            .clone();
        let tk = token.clone();
        self.update(|s| s.token = tk);
        Ok(token)
    }

    async fn ensure_shards(
        &self,
        _job: &JobRef,
        n: u32,
        password: &str,
        _image: &str,
    ) -> Result<Option<Vec<String>>, PlatformError> {
        let mut r = self
            .redis
            .lock()
            .map_err(|_| PlatformError::Local("lock".into()))?;
        let left = self.saved().shards;
        if r.is_empty() && !left.is_empty() {
            // A previous run's shards: adopted whole, or not at all (a journal and bags
            // spread over shards of which one is gone cannot be continued).
            let adopted: Vec<RedisServer> = left
                .iter()
                .filter_map(|&(pid, port)| RedisServer::adopt(pid, port, password))
                .collect();
            if adopted.len() == left.len() {
                tracing::info!(
                    shards = adopted.len(),
                    "adopted the ray-queue shards of the previous run"
                );
                r.extend(adopted);
            } else {
                tracing::warn!(
                    "{} of the previous run's {} shards are gone: the job starts over",
                    left.len() - adopted.len(),
                    left.len()
                );
                drop(adopted);
            }
        }
        while r.len() < n as usize {
            r.push(RedisServer::start(password).map_err(lerr)?);
        }
        let shards: Vec<(u32, u16)> = r.iter().map(|s| (s.pid(), s.port)).collect();
        self.update(|s| s.shards = shards);
        Ok(Some(r.iter().map(|s| s.url.clone()).collect()))
    }

    async fn expose_orchestrator(&self, _job: &JobRef, port: u16) -> Result<String, PlatformError> {
        Ok(format!("http://127.0.0.1:{port}"))
    }

    async fn scale_workers(
        &self,
        _job: &JobRef,
        setup: &WorkerSetup,
        pool: &Pool,
    ) -> Result<(), PlatformError> {
        let mut p = self
            .pools
            .lock()
            .map_err(|_| PlatformError::Local("lock".into()))?;
        p.setup = Some(setup.clone());
        let have = p.procs.len() as u32;
        for _ in have..pool.replicas {
            self.spawn(&mut p)?;
        }
        let extra: Vec<u32> = p
            .procs
            .keys()
            .copied()
            .skip(pool.replicas as usize)
            .collect();
        for pid in extra {
            p.procs.remove(&pid);
            // SAFETY: kill(2) on our own child; it drains and leaves.
            unsafe { libc::kill(pid as i32, libc::SIGTERM) };
        }
        Ok(())
    }

    async fn worker_failures(&self, _job: &JobRef) -> Result<Vec<WorkerFailure>, PlatformError> {
        self.supervise()?;
        Ok(self
            .failures
            .lock()
            .map(|mut f| std::mem::take(&mut *f))
            .unwrap_or_default())
    }

    async fn read_manifest(
        &self,
        _job: &JobRef,
        scene: &str,
        _secret: Option<&str>,
    ) -> Result<(String, Vec<u8>), PlatformError> {
        super::blobs::read_manifest(scene, Box::new(rayfarm_store::open_store)).await
    }

    async fn scene_inputs(
        &self,
        _job: &JobRef,
        scene: &str,
        _secret: Option<&str>,
    ) -> Result<Vec<rayfarm_store::Listed>, PlatformError> {
        super::blobs::scene_inputs(scene, Box::new(rayfarm_store::open_store)).await
    }

    async fn write_output(
        &self,
        _job: &JobRef,
        output: &str,
        _secret: Option<&str>,
        files: Arc<OutputFiles>,
    ) -> Result<String, PlatformError> {
        super::blobs::write_output(output, files, Box::new(rayfarm_store::open_store)).await
    }

    async fn cleanup(&self, _job: &JobRef) -> Result<(), PlatformError> {
        self.stop_all();
        Ok(())
    }

    async fn patch_status(
        &self,
        _job: &JobRef,
        status: &RenderJobStatus,
    ) -> Result<(), PlatformError> {
        if let Ok(mut s) = self.status.lock() {
            *s = status.clone();
        }
        if self.state_file.is_some() {
            let st = status.clone();
            self.update(|s| s.status = Some(st));
        }
        Ok(())
    }

    async fn add_finalizer(&self, _rj: &RenderJob) -> Result<bool, PlatformError> {
        Ok(false)
    }

    async fn remove_finalizer(&self, _rj: &RenderJob) -> Result<(), PlatformError> {
        Ok(())
    }

    async fn event(&self, job: &JobRef, warning: bool, reason: &str, message: &str) {
        let line = format!(
            "{} {} {}: {message}",
            if warning { "Warning" } else { "Normal" },
            reason,
            job.name
        );
        if warning {
            tracing::warn!(job = %job.name, reason, "{message}");
        } else {
            tracing::info!(job = %job.name, reason, "{message}");
        }
        if let Ok(mut e) = self.events.lock() {
            e.push(line);
        }
    }
}

impl Drop for LocalPlatform {
    fn drop(&mut self) {
        self.stop_all();
    }
}

/// Run `rj` to completion on this machine with the reconciler; returns its final status.
pub async fn run_local(
    rj: RenderJob,
    worker_command: Vec<OsString>,
    log_dir: Option<PathBuf>,
) -> Result<(RenderJobStatus, Vec<String>), PlatformError> {
    run_local_with(
        rj,
        LocalPlatform::new(worker_command, log_dir.clone()),
        log_dir,
    )
    .await
}

/// As [`run_local`] on `platform` (one with a state file continues the job a killed run
/// left: see the module's doc).
pub async fn run_local_with(
    mut rj: RenderJob,
    platform: LocalPlatform,
    log_dir: Option<PathBuf>,
) -> Result<(RenderJobStatus, Vec<String>), PlatformError> {
    // The workers' log files go there: a folder that cannot be made fails now, not as
    // workers that never start.
    if let Some(d) = &log_dir {
        std::fs::create_dir_all(d).map_err(|e| {
            PlatformError::Local(format!(
                "cannot create the log directory {}: {e}",
                d.display()
            ))
        })?;
    }
    let saved = platform.saved();
    if rj.metadata.uid.is_none() {
        rj.metadata.uid = Some(if saved.uid.is_empty() {
            format!("local-{:x}", rand::random::<u64>())
        } else {
            saved.uid.clone()
        });
    }
    let uid = rj.metadata.uid.clone().unwrap_or_default();
    platform.update(|s| s.uid = uid);
    rj.metadata.namespace.get_or_insert_with(|| "local".into());
    rj.metadata.generation.get_or_insert(1);
    let ctx = Ctx::new(
        platform,
        InProcess {
            host: std::net::IpAddr::from([127, 0, 0, 1]),
            metrics: None,
            metrics_linger: Duration::ZERO,
        },
        OperatorConfig {
            grpc_port_base: 0,
            dead_after: Duration::from_secs(3),
            poll: Duration::from_millis(200),
            // The status is a file here: progress every second costs nothing.
            status_every: Duration::from_secs(1),
            // This machine's memory left (or its cgroup's) is the operator's limit here.
            memory_limit: rayfarm_render::fits::available_bytes(),
            ..Default::default()
        },
    );
    let mut last = String::new();
    loop {
        rj.status = Some(ctx.platform.status());
        let next = match reconcile(&rj, &ctx).await {
            Ok(n) => n,
            Err(e) => {
                tracing::warn!(error = %e, "reconcile failed (retrying)");
                Next::Requeue(Duration::from_secs(1))
            }
        };
        let st = ctx.platform.status();
        let phase = st.phase.clone().unwrap_or_default();
        if let Some(p) = &st.progress
            && phase != last
        {
            tracing::info!(job = %rj.metadata.name.as_deref().unwrap_or(""), "{phase} {}/{}", p.paths_done, p.paths_total);
        }
        last = phase.clone();
        match next {
            Next::AwaitChange if phase == "Succeeded" || phase == "Failed" => {
                let events = ctx
                    .platform
                    .events
                    .lock()
                    .map(|e| e.clone())
                    .unwrap_or_default();
                return Ok((st, events));
            }
            Next::AwaitChange => return Ok((st, Vec::new())),
            Next::Requeue(d) => tokio::time::sleep(d).await,
        }
    }
}
