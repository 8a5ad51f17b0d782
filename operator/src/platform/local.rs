//! The operator without Kubernetes (`rayfarm-operator local`): the reconciler drives a
//! RenderJob on this machine. Shards are `redis-server` children, the worker pool is a
//! set of worker processes restarted when they die (as a Deployment would), the status
//! lives in memory, events go to stderr.

use super::{JobRef, Platform, PlatformError, Pool, WorkerFailure, WorkerSetup};
use crate::crd::{RenderJob, RenderJobStatus};
use crate::reconcile::{Ctx, InProcess, Next, OperatorConfig, reconcile};
use rayfarm_orchestrator::cluster::{LocalError, RedisServer, reap_pid, spawn_worker_process};
use std::collections::BTreeMap;
use std::ffi::OsString;
use std::path::PathBuf;
use std::sync::Mutex;
use std::time::Duration;

struct Pools {
    setup: Option<WorkerSetup>,
    /// Live workers: pid → name.
    procs: BTreeMap<u32, String>,
    next: u32,
}

/// This machine as a [`Platform`].
pub struct LocalPlatform {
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
    }
}

#[tonic::async_trait]
impl Platform for LocalPlatform {
    async fn ensure_token(&self, _job: &JobRef) -> Result<String, PlatformError> {
        let mut t = self
            .token
            .lock()
            .map_err(|_| PlatformError::Local("lock".into()))?;
        Ok(t.get_or_insert_with(|| {
            format!(
                "{:016x}{:016x}",
                rand::random::<u64>(),
                rand::random::<u64>()
            )
        })
        .clone())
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
        while r.len() < n as usize {
            r.push(RedisServer::start(password).map_err(lerr)?);
        }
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

    async fn write_output(
        &self,
        _job: &JobRef,
        output: &str,
        _secret: Option<&str>,
        files: Vec<(String, Vec<u8>)>,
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
    mut rj: RenderJob,
    worker_command: Vec<OsString>,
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
    if rj.metadata.uid.is_none() {
        rj.metadata.uid = Some(format!("local-{:x}", rand::random::<u64>()));
    }
    rj.metadata.namespace.get_or_insert_with(|| "local".into());
    rj.metadata.generation.get_or_insert(1);
    let ctx = Ctx::new(
        LocalPlatform::new(worker_command, log_dir),
        InProcess {
            host: std::net::IpAddr::from([127, 0, 0, 1]),
            metrics: None,
            metrics_linger: Duration::ZERO,
        },
        OperatorConfig {
            grpc_port_base: 0,
            dead_after: Duration::from_secs(3),
            poll: Duration::from_millis(200),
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
