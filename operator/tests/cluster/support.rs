//! Helpers of `cluster.rs`: where the e2e control plane is, `kubectl` and `helm` as
//! subprocesses, polling, free ports and unique names, reading what the server returns
//! (owner references, label selectors, multi-document YAML), and the guard of the
//! operator process.

use serde_json::Value;
use std::io::Write;
use std::net::TcpListener;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// What to do when the control plane is not there.
pub const UP: &str = "start it with `bash e2e/cluster.sh up` (.ci/run does)";

/// The chart, relative to the workspace root (the working directory of every command).
pub const CHART: &str = "charts/rayfarm";

/// The workspace root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The e2e control plane: its admin kubeconfig and the directory with kubectl and helm.
pub struct Cluster {
    pub root: PathBuf,
    pub kubeconfig: PathBuf,
    bin: PathBuf,
}

/// The running control plane, or a panic that says how to start it: a test that cannot
/// reach it fails, it never passes by skipping its checks.
pub fn cluster() -> Cluster {
    let root = root();
    let out = root.join("e2e/out/cluster");
    let kubeconfig = std::env::var_os("RAYFARM_E2E_KUBECONFIG")
        .map(PathBuf::from)
        .unwrap_or_else(|| out.join("admin.kubeconfig"));
    let bin = match std::env::var_os("RAYFARM_E2E_BIN") {
        Some(b) => PathBuf::from(b),
        None => {
            let f = out.join("run/bin");
            match std::fs::read_to_string(&f) {
                Ok(s) => PathBuf::from(s.trim()),
                Err(e) => panic!(
                    "no e2e control plane: cannot read {} ({e}); {UP}",
                    f.display()
                ),
            }
        }
    };
    assert!(
        kubeconfig.is_file(),
        "no e2e control plane: {} does not exist (RAYFARM_E2E_KUBECONFIG); {UP}",
        kubeconfig.display()
    );
    for tool in ["kubectl", "helm"] {
        assert!(
            bin.join(tool).is_file(),
            "no {tool} in {} (RAYFARM_E2E_BIN, else e2e/out/cluster/run/bin); {UP}",
            bin.display()
        );
    }
    let c = Cluster {
        root,
        kubeconfig,
        bin,
    };
    match c.kubectl(&["get", "--raw", "/readyz", "--request-timeout=10s"]) {
        Ok(s) if s.trim() == "ok" => c,
        Ok(s) => panic!(
            "the e2e control plane of {} is not ready (/readyz: {s:?}); {UP}",
            c.kubeconfig.display()
        ),
        Err(e) => panic!(
            "the e2e control plane of {} does not answer ({e}); {UP}",
            c.kubeconfig.display()
        ),
    }
}

impl Cluster {
    fn run(&self, tool: &str, args: &[&str], input: Option<&str>) -> Result<String, String> {
        let program = self.bin.join(tool);
        let mut child = Command::new(&program)
            .args(args)
            .env("KUBECONFIG", &self.kubeconfig)
            .current_dir(&self.root)
            .stdin(if input.is_some() {
                Stdio::piped()
            } else {
                Stdio::null()
            })
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| format!("cannot run {}: {e}", program.display()))?;
        if let Some(text) = input {
            // Dropped at the end of the block: the tool sees the end of its input.
            let mut stdin = child.stdin.take().ok_or("no stdin")?;
            stdin
                .write_all(text.as_bytes())
                .map_err(|e| format!("writing to {tool}: {e}"))?;
        }
        let out = child
            .wait_with_output()
            .map_err(|e| format!("waiting for {tool}: {e}"))?;
        let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
        if out.status.success() {
            return Ok(stdout);
        }
        let stderr = String::from_utf8_lossy(&out.stderr).trim().to_string();
        Err(if stderr.is_empty() {
            format!("{} ({})", stdout.trim(), out.status)
        } else {
            stderr
        })
    }

    /// `kubectl ARGS` as admin: stdout, or stderr when it fails.
    pub fn kubectl(&self, args: &[&str]) -> Result<String, String> {
        self.run("kubectl", args, None)
    }

    /// `kubectl ARGS` with `input` on stdin (for `-f -`).
    pub fn kubectl_input(&self, args: &[&str], input: &str) -> Result<String, String> {
        self.run("kubectl", args, Some(input))
    }

    /// `helm ARGS`.
    pub fn helm(&self, args: &[&str]) -> Result<String, String> {
        self.run("helm", args, None)
    }

    /// `kubectl ARGS`, which must succeed.
    pub fn must(&self, args: &[&str]) -> String {
        self.kubectl(args)
            .unwrap_or_else(|e| panic!("kubectl {}: {e}", args.join(" ")))
    }

    /// `helm ARGS`, which must succeed.
    pub fn must_helm(&self, args: &[&str]) -> String {
        self.helm(args)
            .unwrap_or_else(|e| panic!("helm {}: {e}", args.join(" ")))
    }

    /// `kubectl get ARGS -o json`, parsed.
    pub fn get(&self, args: &[&str]) -> Result<Value, String> {
        let mut a = vec!["get"];
        a.extend_from_slice(args);
        a.extend_from_slice(&["-o", "json"]);
        let out = self.kubectl(&a)?;
        serde_json::from_str(&out).map_err(|e| format!("kubectl {}: {e}: {out}", a.join(" ")))
    }

    /// One object, or `None` when there is no such object.
    pub fn get_opt(&self, resource: &str, name: &str, ns: &str) -> Result<Option<Value>, String> {
        let a = [
            "get",
            resource,
            name,
            "-n",
            ns,
            "--ignore-not-found",
            "-o",
            "json",
        ];
        let out = self.kubectl(&a)?;
        if out.trim().is_empty() {
            return Ok(None);
        }
        serde_json::from_str(&out)
            .map(Some)
            .map_err(|e| format!("kubectl {}: {e}: {out}", a.join(" ")))
    }

    /// One object that must exist now (else the error says which).
    pub fn get_one(&self, resource: &str, name: &str, ns: &str) -> Result<Value, String> {
        self.get_opt(resource, name, ns)?
            .ok_or_else(|| format!("there is no {resource} {name} in namespace {ns}"))
    }

    /// `kind/name` of the objects of `resources` (comma-separated) matching `selector`.
    pub fn names(&self, resources: &str, ns: &str, selector: &str) -> Result<Vec<String>, String> {
        let out = self.kubectl(&["get", resources, "-n", ns, "-l", selector, "-o", "name"])?;
        Ok(out.lines().map(str::to_string).collect())
    }

    /// Waits for a CustomResourceDefinition's Established condition.
    pub fn wait_established(&self, crd: &str) {
        self.must(&[
            "wait",
            "--for",
            "condition=Established",
            &format!("crd/{crd}"),
            "--timeout",
            "60s",
        ]);
    }

    /// The RenderJob CRD of the chart, applied (idempotent) and established.
    pub fn apply_renderjob_crd(&self) {
        self.must(&[
            "apply",
            "--server-side",
            "--force-conflicts",
            "-f",
            "charts/rayfarm/crds/renderjob.yaml",
        ]);
        self.wait_established("renderjobs.rayfarm.dev");
    }

    pub fn create_namespace(&self, ns: &str) {
        self.must(&["create", "namespace", ns]);
    }

    /// Deletes a namespace and waits until it is gone.
    pub fn delete_namespace(&self, ns: &str) {
        self.must(&[
            "delete",
            "namespace",
            ns,
            "--ignore-not-found",
            "--wait=true",
            "--timeout=60s",
        ]);
    }
}

/// Polls `probe` every 200 ms until it returns `Ok`; after `timeout`, panics with `what`
/// and the probe's last observation (its `Err`).
pub fn wait_until<T>(
    what: &str,
    timeout: Duration,
    mut probe: impl FnMut() -> Result<T, String>,
) -> T {
    let start = Instant::now();
    loop {
        match probe() {
            Ok(v) => return v,
            Err(last) if start.elapsed() >= timeout => {
                panic!("timed out after {timeout:?} waiting for {what}; last observation: {last}")
            }
            Err(_) => std::thread::sleep(Duration::from_millis(200)),
        }
    }
}

/// A TCP port that nothing listens on now.
pub fn free_port() -> u16 {
    let l = TcpListener::bind("127.0.0.1:0").expect("binding 127.0.0.1:0");
    l.local_addr().expect("local address").port()
}

/// A suffix for names that no other test (of this or another run) uses: lower-case hex,
/// valid in every Kubernetes name.
pub fn suffix() -> String {
    static N: AtomicU32 = AtomicU32::new(0);
    let nanos = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    let n = N.fetch_add(1, Ordering::SeqCst);
    let pid = std::process::id() & 0xfff;
    format!("{pid:03x}{:04x}{n}", (nanos >> 12) & 0xffff)
}

/// A fresh scratch directory of one test (under the target directory).
pub fn scratch_dir(suffix: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("cluster-{suffix}"));
    std::fs::create_dir_all(&d).unwrap_or_else(|e| panic!("{}: {e}", d.display()));
    d
}

/// Writes one of the reports (`e2e/out/NAME`), for quoting.
pub fn write_report(name: &str, text: &str) {
    let dir = root().join("e2e/out");
    let path = dir.join(name);
    std::fs::create_dir_all(&dir)
        .and_then(|()| std::fs::write(&path, text))
        .unwrap_or_else(|e| panic!("writing {}: {e}", path.display()));
    println!("(written to {})", path.display());
}

/// The documents of a multi-document YAML stream (`helm template`), without empty ones.
pub fn yaml_docs(text: &str) -> Vec<Value> {
    let docs: Vec<Value> =
        serde_saphyr::from_multiple(text).unwrap_or_else(|e| panic!("parsing YAML: {e}\n{text}"));
    docs.into_iter().filter(|d| !d.is_null()).collect()
}

/// `Ok` when `obj` has a controller owner reference to `kind` `name` with `uid`.
pub fn owned_by(obj: &Value, kind: &str, name: &str, uid: &str) -> Result<(), String> {
    let refs = &obj["metadata"]["ownerReferences"];
    let found = refs.as_array().is_some_and(|a| {
        a.iter().any(|r| {
            r["kind"] == kind && r["name"] == name && r["uid"] == uid && r["controller"] == true
        })
    });
    if found {
        Ok(())
    } else {
        Err(format!(
            "{} {} is not controlled by {kind} {name} (uid {uid}): ownerReferences {refs}",
            obj["kind"], obj["metadata"]["name"]
        ))
    }
}

/// `Ok` when the label selector `sel` (matchLabels, matchExpressions) selects `labels`.
pub fn selects(sel: &Value, labels: &Value) -> Result<(), String> {
    let label = |k: &str| labels.get(k).and_then(Value::as_str);
    if let Some(m) = sel["matchLabels"].as_object() {
        for (k, v) in m {
            if label(k) != v.as_str() {
                return Err(format!(
                    "matchLabels {k}={v} does not match labels {labels}"
                ));
            }
        }
    }
    for e in sel["matchExpressions"].as_array().into_iter().flatten() {
        let key = e["key"].as_str().unwrap_or_default();
        let values: Vec<&str> = e["values"]
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(Value::as_str)
            .collect();
        let have = label(key);
        let ok = match e["operator"].as_str().unwrap_or_default() {
            "In" => have.is_some_and(|h| values.contains(&h)),
            "NotIn" => !have.is_some_and(|h| values.contains(&h)),
            "Exists" => have.is_some(),
            "DoesNotExist" => have.is_none(),
            other => return Err(format!("unknown selector operator {other:?}")),
        };
        if !ok {
            return Err(format!(
                "matchExpression {e} does not match labels {labels}"
            ));
        }
    }
    Ok(())
}

/// The last `n` lines of a file.
pub fn tail(path: &Path, n: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}

/// A `rayfarm-operator` process; killed when dropped (also when a test panics, and then
/// the end of its log is printed).
pub struct Operator {
    child: Child,
    pub log: PathBuf,
}

impl Operator {
    /// Starts the binary under test with exactly `env` (nothing of the test's own
    /// environment), its stdout and stderr going to `log`.
    pub fn spawn(args: &[String], env: &[(String, String)], log: &Path) -> Operator {
        let open = || {
            std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(log)
                .unwrap_or_else(|e| panic!("{}: {e}", log.display()))
        };
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_rayfarm-operator"));
        // SAFETY: the closure runs in the child between fork and exec and only makes
        // one async-signal-safe system call.
        unsafe {
            cmd.pre_exec(|| {
                // Killed with the test's thread even when the test process is killed
                // (no Drop): a stray operator would reconcile the next run's RenderJobs.
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) == 0 {
                    Ok(())
                } else {
                    Err(std::io::Error::last_os_error())
                }
            });
        }
        let child = cmd
            .args(args)
            .env_clear()
            .envs(env.iter().map(|(k, v)| (k, v)))
            .stdin(Stdio::null())
            .stdout(open())
            .stderr(open())
            .spawn()
            .unwrap_or_else(|e| panic!("starting rayfarm-operator: {e}"));
        Operator {
            child,
            log: log.to_path_buf(),
        }
    }

    /// How it exited, if it did.
    pub fn exited(&mut self) -> Option<String> {
        match self.child.try_wait() {
            Ok(None) => None,
            Ok(Some(status)) => Some(status.to_string()),
            Err(e) => Some(format!("cannot tell ({e})")),
        }
    }
}

impl Drop for Operator {
    fn drop(&mut self) {
        if std::thread::panicking() {
            eprintln!(
                "the operator's log ({}), last 40 lines:\n{}",
                self.log.display(),
                tail(&self.log, 40)
            );
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
