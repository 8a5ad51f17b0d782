//! The local multi-process runner: K `redis-server` shards on free loopback ports (or
//! given URLs), the orchestrator in this process, and N worker processes; runs a job
//! and shuts everything down. `rayfarm render --processes N` and the process tests use it.

use crate::grpc::{Handle, start};
use crate::plan::{JobPlan, JobResult, Progress};
use rayfarm_proto::shards::Shards;
use rayfarm_render::distributed::allocate::CostModel;
use rayfarm_render::prepared::Manifest;
use serde::Serialize;
use std::ffi::OsString;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Why the local runner failed.
#[derive(Debug, thiserror::Error)]
pub enum LocalError {
    /// A Redis server could not be started.
    #[error("starting redis-server: {0}")]
    Redis(String),
    /// A worker process could not be started.
    #[error("starting worker process {cmd}: {msg}")]
    Spawn {
        /// The command.
        cmd: String,
        /// Why.
        msg: String,
    },
    /// The job could not be set up (bad options, no runtime, shards unreachable).
    #[error("{0}")]
    Job(String),
    /// The orchestrator could not start, or the job failed.
    #[error(transparent)]
    Orchestrator(#[from] crate::grpc::OrchestratorError),
}

/// How to run a job locally.
#[derive(Clone, Debug)]
pub struct LocalOptions {
    /// Worker processes.
    pub processes: u32,
    /// Redis shards to start (ignored when `redis_urls` is given).
    pub redis_shards: u32,
    /// Use these Redis servers as shards instead.
    pub redis_urls: Vec<String>,
    /// The worker program and its leading arguments (`rayfarm worker` or `rayfarm-worker`).
    pub worker_command: Vec<OsString>,
    /// Extra environment for the workers (store credentials).
    pub worker_env: Vec<(String, String)>,
    /// Bags are sealed at this many uncompressed bytes.
    pub bag_bytes: u64,
    /// Bag codec name.
    pub codec: String,
    /// Profiling pass, or an even split.
    pub profile: Option<rayfarm_render::distributed::job::ProfilePass>,
    /// Start a new worker when one dies.
    pub replace_dead: bool,
    /// Heartbeat period.
    pub heartbeat: Duration,
    /// A silent worker is dead after this long.
    pub dead_after: Duration,
    /// Fail the job when nothing moves for this long.
    pub stall_after: Duration,
    /// Where the workers' stderr goes (`None`: inherited).
    pub log_dir: Option<PathBuf>,
    /// Memory budget of one worker process in bytes.
    pub worker_memory: Option<u64>,
    /// Render in chunks of samples within a time limit, a preview after each
    /// ([`crate::plan::JobPlan::chunks`]).
    pub chunks: Option<crate::plan::ChunkPlan>,
}

impl Default for LocalOptions {
    fn default() -> Self {
        LocalOptions {
            processes: 4,
            redis_shards: 1,
            redis_urls: Vec::new(),
            worker_command: Vec::new(),
            worker_env: Vec::new(),
            bag_bytes: 1 << 20,
            codec: "lz4".into(),
            profile: Some(rayfarm_render::distributed::job::ProfilePass::new(960, 5)),
            replace_dead: false,
            heartbeat: Duration::from_millis(250),
            dead_after: Duration::from_secs(3),
            stall_after: Duration::from_secs(120),
            log_dir: None,
            worker_memory: None,
            chunks: None,
        }
    }
}

/// A `redis-server` on a loopback port, killed on drop: a child of this process, or one
/// adopted from a process that died (`rayfarm-operator local` started again).
pub struct RedisServer {
    child: Option<Child>,
    pid: u32,
    /// Its URL (with the password).
    pub url: String,
    /// Its port.
    pub port: u16,
}

impl RedisServer {
    /// Start one with `password` on a free loopback port, waiting until it answers.
    pub fn start(password: &str) -> Result<RedisServer, LocalError> {
        let mut last = String::new();
        for _ in 0..5 {
            let port = free_port().map_err(|e| LocalError::Redis(e.to_string()))?;
            let mut child = Command::new("redis-server")
                .args(["--port", &port.to_string(), "--bind", "127.0.0.1"])
                .args([
                    "--save",
                    "",
                    "--appendonly",
                    "no",
                    "--protected-mode",
                    "yes",
                ])
                .args([
                    "--requirepass",
                    password,
                    "--maxmemory-policy",
                    "noeviction",
                ])
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .map_err(|e| {
                    LocalError::Redis(format!(
                        "{e} (is redis-server installed? apt-get install redis-server)"
                    ))
                })?;
            let start = Instant::now();
            while start.elapsed() < Duration::from_secs(5) {
                if let Ok(Some(st)) = child.try_wait() {
                    last = format!("redis-server on port {port} exited: {st}");
                    break;
                }
                if let Ok(conn) = std::net::TcpStream::connect(("127.0.0.1", port)) {
                    // Another test's (or job's) server may have taken the port between
                    // our probe and this one's bind: this one then exits, and the
                    // connection reached the other. Only our child's pid will do.
                    if !serves_as(conn, password, child.id()) {
                        last = format!("port {port} is taken by another redis-server");
                        break;
                    }
                    return Ok(RedisServer {
                        pid: child.id(),
                        child: Some(child),
                        url: format!("redis://:{password}@127.0.0.1:{port}/"),
                        port,
                    });
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = child.kill();
            let _ = child.wait();
            if last.is_empty() {
                last = format!("redis-server on port {port} did not answer");
            }
        }
        Err(LocalError::Redis(last))
    }

    /// Adopt the `redis-server` `pid` listening on loopback `port` with `password` (left
    /// by a process that died): `None` unless that pid is a live `redis-server` and the
    /// port answers.
    pub fn adopt(pid: u32, port: u16, password: &str) -> Option<RedisServer> {
        let cmd = std::fs::read(format!("/proc/{pid}/cmdline")).ok()?;
        let exe = cmd.split(|&b| b == 0).next().unwrap_or_default();
        if !String::from_utf8_lossy(exe).contains("redis-server") || !alive(pid) {
            return None;
        }
        std::net::TcpStream::connect(("127.0.0.1", port)).ok()?;
        Some(RedisServer {
            child: None,
            pid,
            url: format!("redis://:{password}@127.0.0.1:{port}/"),
            port,
        })
    }

    /// Its pid.
    pub fn pid(&self) -> u32 {
        self.pid
    }
}

/// Whether the Redis server on `conn` accepts `password` and is process `pid`.
fn serves_as(mut conn: std::net::TcpStream, password: &str, pid: u32) -> bool {
    use std::io::{Read, Write};
    let cmd = |args: &[&str]| {
        let mut out = format!("*{}\r\n", args.len());
        for a in args {
            out.push_str(&format!("${}\r\n{a}\r\n", a.len()));
        }
        out
    };
    let req = cmd(&["AUTH", password]) + &cmd(&["INFO", "server"]);
    if conn.set_read_timeout(Some(Duration::from_secs(2))).is_err()
        || conn.write_all(req.as_bytes()).is_err()
    {
        return false;
    }
    let mut got = Vec::new();
    let mut buf = [0u8; 4096];
    while let Ok(n) = conn.read(&mut buf) {
        if n == 0 {
            break;
        }
        got.extend_from_slice(&buf[..n]);
        let text = String::from_utf8_lossy(&got);
        if text.starts_with('-') {
            return false; // the password is refused: another job's server
        }
        if let Some((_, rest)) = text.split_once("process_id:")
            && let Some((id, _)) = rest.split_once("\r\n")
        {
            return id.trim() == pid.to_string();
        }
    }
    false
}

/// Whether `pid` runs (exists and is no zombie).
pub fn alive(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        // The state follows the command's closing parenthesis.
        Ok(st) => st
            .rsplit_once(')')
            .and_then(|(_, rest)| rest.split_whitespace().next())
            .is_some_and(|state| state != "Z" && state != "X"),
        Err(_) => false,
    }
}

/// SIGKILL `pid`, which is not a child of this process, and wait (up to 5 s) until it
/// no longer runs.
pub fn kill_adopted(pid: u32) {
    // SAFETY: kill(2) with a plain pid and signal.
    unsafe { libc::kill(pid as i32, libc::SIGKILL) };
    let start = Instant::now();
    while alive(pid) && start.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(10));
    }
}

impl Drop for RedisServer {
    fn drop(&mut self) {
        match self.child.as_mut() {
            Some(c) => {
                let _ = c.kill();
                let _ = c.wait();
            }
            None => kill_adopted(self.pid),
        }
    }
}

fn free_port() -> std::io::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

fn random_token() -> String {
    format!(
        "{:016x}{:016x}",
        rand::random::<u64>(),
        rand::random::<u64>()
    )
}

/// One worker process.
struct Proc {
    pid: u32,
    /// How it ended, once reaped.
    ended: Option<Ended>,
}

/// How a worker process ended, from `wait4`.
#[derive(Clone, Debug, Serialize)]
pub struct Ended {
    /// Its pid.
    pub pid: u32,
    /// CPU seconds (user + system).
    pub cpu_seconds: f64,
    /// Peak resident memory in bytes from `wait4` (`ru_maxrss`): an upper bound, as
    /// Linux keeps the parent's high-water mark at fork across exec. The worker's own
    /// figure (`VmHWM`) is in its phase reports (`WorkerReport::peak_rss_bytes`).
    pub max_rss_bound_bytes: u64,
    /// How it ended.
    pub exit: String,
    /// Whether that was a clean exit.
    #[serde(skip)]
    pub ok: bool,
}

/// CPU seconds by process group.
#[derive(Clone, Debug, Default, Serialize)]
pub struct ProcessCpu {
    /// This process (orchestrator and runner) from the start of the cluster.
    pub orchestrator: f64,
    /// Each worker process (including replaced ones).
    pub workers: Vec<f64>,
    /// Each Redis shard.
    pub redis: Vec<f64>,
    /// All of it.
    pub total: f64,
}

/// CPU seconds when the render phase began: this process, each worker (pid), each shard.
type CpuSnapshot = (f64, Vec<(u32, f64)>, Vec<f64>);

impl ProcessCpu {
    fn sum(&self) -> f64 {
        self.orchestrator + self.workers.iter().sum::<f64>() + self.redis.iter().sum::<f64>()
    }
}

/// CPU seconds (user + system) of a live process, from `/proc/PID/stat` (0 if unknown).
fn proc_cpu_seconds(pid: u32) -> f64 {
    let Ok(s) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return 0.0;
    };
    // Fields after the parenthesised command: state is field 3, utime 14, stime 15.
    let Some((_, rest)) = s.rsplit_once(')') else {
        return 0.0;
    };
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| {
        f.get(i - 3)
            .and_then(|v| v.parse::<f64>().ok())
            .unwrap_or(0.0)
    };
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1) as f64;
    (ticks(14) + ticks(15)) / hz
}

/// What a local job produced.
pub struct LocalOutput {
    /// The job's result.
    pub result: JobResult,
    /// CPU seconds of every process.
    pub cpu: ProcessCpu,
    /// CPU seconds of every process during the render phase only (after profiling and
    /// the workers' first load): what a long render costs per ray.
    pub render_cpu: ProcessCpu,
    /// Bytes into and out of all shards during the job.
    pub redis_bytes: u64,
    /// Wall seconds from start to the end of the job.
    pub seconds: f64,
    /// How each worker process ended, with its CPU time and peak memory.
    pub workers: Vec<Ended>,
}

/// A running local job.
pub struct Cluster {
    rt: tokio::runtime::Runtime,
    handle: Handle,
    redis: Vec<RedisServer>,
    shards: Shards,
    procs: Mutex<Vec<Proc>>,
    opts: LocalOptions,
    token: String,
    spawned: Mutex<u32>,
    start: Instant,
    redis_bytes0: u64,
    cpu0: f64,
}

impl Cluster {
    /// Start shards, the orchestrator and the workers for the prepared scene at
    /// `store_url` (`manifest` with the job's overrides; `manifest_hash` of its bytes).
    pub fn start(
        store_url: &str,
        manifest: Manifest,
        manifest_hash: &str,
        opts: LocalOptions,
    ) -> Result<Cluster, LocalError> {
        if opts.processes == 0 {
            return Err(LocalError::Job("--processes must be at least 1".into()));
        }
        if opts.worker_command.is_empty() {
            return Err(LocalError::Job("no worker command".into()));
        }
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .map_err(|e| LocalError::Job(format!("runtime: {e}")))?;
        let token = random_token();
        let mut redis = Vec::new();
        let urls = if opts.redis_urls.is_empty() {
            let password = random_token();
            for _ in 0..opts.redis_shards.max(1) {
                redis.push(RedisServer::start(&password)?);
            }
            redis.iter().map(|r| r.url.clone()).collect()
        } else {
            opts.redis_urls.clone()
        };
        let plan = JobPlan {
            name: String::new(),
            token: token.clone(),
            store_url: store_url.to_string(),
            manifest,
            manifest_hash: manifest_hash.to_string(),
            shards: urls.clone(),
            workers: opts.processes,
            bag_bytes: opts.bag_bytes,
            codec: opts.codec.clone(),
            profile: opts.profile,
            cost: CostModel::default(),
            heartbeat: opts.heartbeat,
            dead_after: opts.dead_after,
            worker_memory: opts.worker_memory,
            in_hand: 256,
            stall_after: opts.stall_after,
            adopt: true,
            replicate_root: true,
            durable: false,
            plan_only: false,
            chunks: opts.chunks,
        };
        let loopback = std::net::SocketAddr::from(([127, 0, 0, 1], 0));
        let (handle, shards) = rt.block_on(async {
            let shards = Shards::connect(&urls, Duration::from_secs(5))
                .await
                .map_err(|e| LocalError::Job(e.to_string()))?;
            let h = start(plan, loopback, loopback).await?;
            Ok::<_, LocalError>((h, shards))
        })?;
        let redis_bytes0 = rt
            .block_on(shards.info())
            .map(|i| {
                i.iter()
                    .map(|i| i.net_input_bytes + i.net_output_bytes)
                    .sum()
            })
            .unwrap_or(0);
        let c = Cluster {
            rt,
            handle,
            redis,
            shards,
            procs: Mutex::new(Vec::new()),
            opts,
            token,
            spawned: Mutex::new(0),
            start: Instant::now(),
            redis_bytes0,
            cpu0: rayfarm_telemetry::cpu::process_cpu_seconds(),
        };
        for _ in 0..c.opts.processes {
            c.spawn_worker()?;
        }
        Ok(c)
    }

    /// The orchestrator.
    pub fn handle(&self) -> &Handle {
        &self.handle
    }

    /// Pids of the worker processes still running.
    pub fn worker_pids(&self) -> Vec<u32> {
        self.procs
            .lock()
            .map(|p| {
                p.iter()
                    .filter(|p| p.ended.is_none())
                    .map(|p| p.pid)
                    .collect()
            })
            .unwrap_or_default()
    }

    /// The job token (for tests that start workers of their own).
    pub fn token(&self) -> &str {
        &self.token
    }

    /// Pids of the Redis shards started here.
    pub fn redis_pids(&self) -> Vec<u32> {
        self.redis.iter().map(|r| r.pid()).collect()
    }

    /// Start one more worker process.
    pub fn spawn_worker(&self) -> Result<u32, LocalError> {
        let n = {
            let mut s = self
                .spawned
                .lock()
                .map_err(|_| LocalError::Job("lock".into()))?;
            *s += 1;
            *s
        };
        let pid = spawn_worker_process(
            &self.opts.worker_command,
            &format!("http://{}", self.handle.addr),
            &self.token,
            &format!("local-{n}"),
            &[],
            &self.opts.worker_env,
            self.opts.log_dir.as_deref(),
        )?;
        if let Ok(mut p) = self.procs.lock() {
            p.push(Proc { pid, ended: None });
        }
        Ok(pid)
    }

    /// Reap exited workers; start replacements for the ones that died if asked.
    fn reap(&self, running: bool) {
        let mut died = 0;
        if let Ok(mut procs) = self.procs.lock() {
            for p in procs.iter_mut().filter(|p| p.ended.is_none()) {
                if let Some(e) = wait4(p.pid, false) {
                    if !e.ok {
                        died += 1;
                    }
                    p.ended = Some(e);
                }
            }
        }
        if running && self.opts.replace_dead {
            for _ in 0..died {
                if let Err(e) = self.spawn_worker() {
                    self.handle.fail(e.to_string());
                }
            }
        }
    }

    /// Wait for the job to end, calling `tick` with its progress; then stop everything.
    pub fn wait(self, mut tick: impl FnMut(&Progress)) -> Result<LocalOutput, LocalError> {
        let mut at_render: Option<CpuSnapshot> = None;
        let result = self.rt.block_on(self.handle.wait(|p| {
            self.reap(p.error.is_none() && p.phase != "succeeded");
            if p.phase == "rendering" && at_render.is_none() {
                at_render = Some((
                    rayfarm_telemetry::cpu::process_cpu_seconds(),
                    self.worker_pids()
                        .into_iter()
                        .map(|pid| (pid, proc_cpu_seconds(pid)))
                        .collect(),
                    self.redis
                        .iter()
                        .map(|r| proc_cpu_seconds(r.pid()))
                        .collect(),
                ));
            }
            tick(p);
        }));
        let seconds = self.start.elapsed().as_secs_f64();
        let job = self.handle.job_id();
        // Workers got Stop; give them a moment, then make sure.
        let deadline = Instant::now() + Duration::from_secs(10);
        while !self.worker_pids().is_empty() && Instant::now() < deadline {
            self.reap(false);
            std::thread::sleep(Duration::from_millis(20));
        }
        for pid in self.worker_pids() {
            // SAFETY: kill(2) on a child pid we have not reaped yet.
            unsafe { libc::kill(pid as i32, libc::SIGKILL) };
        }
        std::thread::sleep(Duration::from_millis(50));
        self.reap(false);
        self.handle.shutdown();
        let info = self.rt.block_on(self.shards.info()).unwrap_or_default();
        let redis_bytes = info
            .iter()
            .map(|i| i.net_input_bytes + i.net_output_bytes)
            .sum::<u64>()
            .saturating_sub(self.redis_bytes0);
        if job != 0 {
            let _ = self.rt.block_on(self.shards.delete_job(job));
        }
        let procs: Vec<Ended> = self
            .procs
            .lock()
            .map(|p| p.iter().filter_map(|p| p.ended.clone()).collect())
            .unwrap_or_default();
        let now = rayfarm_telemetry::cpu::process_cpu_seconds();
        let mut cpu = ProcessCpu {
            orchestrator: now - self.cpu0,
            workers: procs.iter().map(|p| p.cpu_seconds).collect(),
            redis: info.iter().map(|i| i.cpu_seconds).collect(),
            total: 0.0,
        };
        cpu.total = cpu.sum();
        // The render phase: what each process used after the phase began (workers
        // started later count in full).
        let (o0, w0, r0) = at_render.unwrap_or((self.cpu0, Vec::new(), Vec::new()));
        let mut render_cpu = ProcessCpu {
            orchestrator: now - o0,
            workers: procs
                .iter()
                .map(|e| e.cpu_seconds - w0.iter().find(|w| w.0 == e.pid).map_or(0.0, |w| w.1))
                .collect(),
            redis: cpu
                .redis
                .iter()
                .enumerate()
                .map(|(i, c)| c - r0.get(i).copied().unwrap_or(0.0))
                .collect(),
            total: 0.0,
        };
        render_cpu.total = render_cpu.sum();
        let result = result?;
        Ok(LocalOutput {
            result,
            cpu,
            render_cpu,
            redis_bytes,
            seconds,
            workers: procs,
        })
    }
}

/// Start a worker process of `cmd` for the orchestrator at `url`; its stderr goes to
/// `log_dir/NAME.log` (or is inherited). The caller reaps it (with [`reap_pid`]).
pub fn spawn_worker_process(
    cmd: &[OsString],
    url: &str,
    token: &str,
    name: &str,
    services: &[String],
    env: &[(String, String)],
    log_dir: Option<&std::path::Path>,
) -> Result<u32, LocalError> {
    let Some(program) = cmd.first() else {
        return Err(LocalError::Job("no worker command".into()));
    };
    let mut c = Command::new(program);
    c.args(&cmd[1..])
        .arg("--orchestrator")
        .arg(url)
        .arg("--name")
        .arg(name)
        .env("RAYFARM_TOKEN", token)
        .envs(env.iter().map(|(k, v)| (k, v)))
        .stdin(Stdio::null())
        .stdout(Stdio::null());
    if !services.is_empty() {
        c.arg("--services").arg(services.join(","));
    }
    let spawn_err = |msg: String| LocalError::Spawn {
        cmd: format!("{program:?}"),
        msg,
    };
    match log_dir {
        Some(d) => {
            let f = std::fs::File::create(d.join(format!("{name}.log")))
                .map_err(|e| spawn_err(format!("log file in {}: {e}", d.display())))?;
            c.stderr(f);
        }
        None => {
            c.stderr(Stdio::inherit());
        }
    }
    let child = c.spawn().map_err(|e| spawn_err(e.to_string()))?;
    let pid = child.id();
    // Reaped with wait4 (for its CPU time), not through `Child`.
    std::mem::forget(child);
    Ok(pid)
}

/// Reap `pid` if it exited: its CPU seconds, how it ended, and whether cleanly.
pub fn reap_pid(pid: u32) -> Option<(f64, String, bool)> {
    wait4(pid, false).map(|e| (e.cpu_seconds, e.exit, e.ok))
}

/// Reap `pid` if it exited (or wait for it when `block`).
fn wait4(pid: u32, block: bool) -> Option<Ended> {
    let mut status = 0i32;
    let mut ru = std::mem::MaybeUninit::<libc::rusage>::zeroed();
    let flags = if block { 0 } else { libc::WNOHANG };
    // SAFETY: wait4 on our own child writes status and rusage into the buffers given.
    let r = unsafe { libc::wait4(pid as i32, &mut status, flags, ru.as_mut_ptr()) };
    if r != pid as i32 {
        return None;
    }
    // SAFETY: filled by the successful call.
    let ru = unsafe { ru.assume_init() };
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    let cpu = tv(ru.ru_utime) + tv(ru.ru_stime);
    let (exit, ok) = if libc::WIFEXITED(status) {
        let code = libc::WEXITSTATUS(status);
        (format!("pid {pid} exited with {code}"), code == 0)
    } else if libc::WIFSIGNALED(status) {
        let sig = libc::WTERMSIG(status);
        (format!("pid {pid} killed by signal {sig}"), false)
    } else {
        (format!("pid {pid} ended ({status})"), false)
    };
    Some(Ended {
        pid,
        cpu_seconds: cpu,
        // Linux reports kilobytes.
        max_rss_bound_bytes: (ru.ru_maxrss.max(0) as u64) * 1024,
        exit,
        ok,
    })
}
