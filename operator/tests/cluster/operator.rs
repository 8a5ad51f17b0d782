//! The scenarios of `the_operator_reconciles_renderjobs_under_the_charts_rbac`, in the
//! order it runs them. The chart is installed in namespace `home` (release of the same
//! name), the operator binary runs on this machine with the args and env of the
//! chart's Deployment and the token of the chart's ServiceAccount, and the RenderJobs go
//! to namespaces `a` and `b`. Without a node, a job stops at Pending: its token Secret
//! and Redis shards exist, the shard pods wait to be scheduled.

use crate::support::{
    CHART, Cluster, Operator, free_port, owned_by, selects, tail, wait_until, write_report,
    yaml_docs,
};
use serde_json::{Value, json};
use std::collections::{BTreeMap, BTreeSet};
use std::io::{BufRead, BufReader};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::time::Duration;

const RJ: &str = "renderjobs.rayfarm.dev";
const FINALIZER: &str = "rayfarm.dev/cleanup";
const JOB_LABEL: &str = "rayfarm.dev/job";
/// Every kind of object the operator labels with its job, for "nothing is left".
const JOB_KINDS: &str = "secrets,services,statefulsets,deployments,pods,networkpolicies";
const SECS30: Duration = Duration::from_secs(30);
const SECS60: Duration = Duration::from_secs(60);
/// The chart's `image.redis.pullPolicy` for this test: not the default (IfNotPresent),
/// so that the shards' pull policy tells whether the operator passes it on.
const REDIS_PULL_POLICY: &str = "Always";
/// The pod name the test gives the operator (the Deployment's `metadata.name` field).
const POD_NAME: &str = "rayfarm-operator-test";

/// The chart installed for the operator, and where its RenderJobs go.
pub struct World<'a> {
    pub c: &'a Cluster,
    /// The release and its namespace.
    pub home: String,
    /// The job namespaces.
    pub a: String,
    pub b: String,
    /// `--set` values of the install (and of every `helm template` that must match it).
    sets: Vec<String>,
    /// The chart's ServiceAccount (read from the rendered Deployment).
    pub sa: String,
    dir: PathBuf,
}

impl<'a> World<'a> {
    /// `helm install` of the chart in `rf-op-SUFFIX` (no pod runs: there is no node) and
    /// the job namespaces.
    pub fn install(c: &'a Cluster, s: &str, dir: &Path) -> World<'a> {
        World::install_with(c, s, dir, "op", &[], &[])
    }

    /// `install`, with the release namespace `rf-PREFIX-SUFFIX`, job namespaces
    /// `rj-PREFIX-a-SUFFIX` and `-b-`, and more `--set` values; `watch` lists job
    /// namespaces (`a`, `b`) for `watchNamespaces`.
    pub fn install_with(
        c: &'a Cluster,
        s: &str,
        dir: &Path,
        prefix: &str,
        extra: &[String],
        watch: &[&str],
    ) -> World<'a> {
        let home = format!("rf-{prefix}-{s}");
        let ns = |x: &str| {
            if prefix == "op" {
                format!("rj-{x}-{s}")
            } else {
                format!("rj-{prefix}-{x}-{s}")
            }
        };
        let mut sets = vec![
            format!("metrics.port={}", free_port()),
            format!("image.redis.pullPolicy={REDIS_PULL_POLICY}"),
        ];
        sets.extend(extra.iter().cloned());
        if !watch.is_empty() {
            let names: Vec<String> = watch.iter().map(|x| ns(x)).collect();
            sets.push(format!("watchNamespaces={{{}}}", names.join(",")));
        }
        // The job namespaces first: with watchNamespaces a Role goes into each.
        c.create_namespace(&ns("a"));
        c.create_namespace(&ns("b"));
        // The release is named after its namespace.
        let mut args = vec![
            "install",
            &home,
            CHART,
            "-n",
            &home,
            "--create-namespace",
            "--skip-crds",
            // Helm 4 spells --wait=false so: wait for hooks only (there are no install hooks).
            "--wait=hookOnly",
        ];
        for s in &sets {
            args.extend_from_slice(&["--set", s]);
        }
        c.must_helm(&args);
        let mut w = World {
            c,
            a: ns("a"),
            b: ns("b"),
            home,
            sets,
            sa: String::new(),
            dir: dir.to_path_buf(),
        };
        let dep = w.rendered("templates/deployment.yaml");
        w.sa = dep["spec"]["template"]["spec"]["serviceAccountName"]
            .as_str()
            .expect("the rendered Deployment has a serviceAccountName")
            .to_string();
        w
    }

    /// The one object `helm template` renders from `template` with the install's values.
    fn rendered(&self, template: &str) -> Value {
        let mut args = vec!["template", &self.home, CHART, "-n", &self.home];
        for s in &self.sets {
            args.extend_from_slice(&["--set", s]);
        }
        args.extend_from_slice(&["--show-only", template]);
        let mut docs = yaml_docs(&self.c.must_helm(&args));
        assert_eq!(docs.len(), 1, "helm template --show-only {template}");
        docs.remove(0)
    }

    /// `system:serviceaccount:NS:NAME` of the chart's ServiceAccount.
    pub fn user(&self) -> String {
        format!("system:serviceaccount:{}:{}", self.home, self.sa)
    }

    /// A kubeconfig for the chart's ServiceAccount: the admin kubeconfig's server and CA,
    /// and a token from the TokenRequest API.
    fn sa_kubeconfig(&self) -> PathBuf {
        let c = self.c;
        let token = c.must(&[
            "-n",
            &self.home,
            "create",
            "token",
            &self.sa,
            "--duration",
            "1h",
        ]);
        let text = std::fs::read_to_string(&c.kubeconfig)
            .unwrap_or_else(|e| panic!("{}: {e}", c.kubeconfig.display()));
        let admin: Value = serde_saphyr::from_str(&text)
            .unwrap_or_else(|e| panic!("{}: {e}", c.kubeconfig.display()));
        let context = admin["contexts"]
            .as_array()
            .into_iter()
            .flatten()
            .find(|x| x["name"] == admin["current-context"]);
        let clusters = admin["clusters"].as_array().expect("clusters");
        let entry = context
            .and_then(|x| {
                clusters
                    .iter()
                    .find(|k| k["name"] == x["context"]["cluster"])
            })
            .unwrap_or(&clusters[0]);
        let mut cluster = json!({ "server": entry["cluster"]["server"] });
        if let Some(ca) = entry["cluster"]["certificate-authority"].as_str() {
            let base = c.kubeconfig.parent().unwrap_or(Path::new("."));
            cluster["certificate-authority"] = json!(base.join(ca));
        }
        if let Some(data) = entry["cluster"].get("certificate-authority-data") {
            cluster["certificate-authority-data"] = data.clone();
        }
        let kc = json!({
            "apiVersion": "v1",
            "kind": "Config",
            "clusters": [{ "name": "e2e", "cluster": cluster }],
            "users": [{ "name": self.sa, "user": { "token": token.trim() } }],
            "contexts": [{ "name": "operator", "context": { "cluster": "e2e", "user": self.sa } }],
            "current-context": "operator",
        });
        let path = self.dir.join("operator.kubeconfig");
        std::fs::write(&path, kc.to_string()).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        path
    }

    /// The operator binary with the container args and env of the chart's Deployment
    /// (the downward-API fields resolved), as the chart's ServiceAccount; returns when it
    /// serves /metrics.
    pub fn start_operator(&self) -> Operator {
        let dep = self.rendered("templates/deployment.yaml");
        let containers = dep["spec"]["template"]["spec"]["containers"]
            .as_array()
            .expect("the Deployment's containers");
        let ctr = containers
            .iter()
            .find(|x| x["name"] == "operator")
            .unwrap_or(&containers[0]);
        let strings = |v: &Value| -> Vec<String> {
            v.as_array()
                .into_iter()
                .flatten()
                .map(|a| a.as_str().map_or_else(|| a.to_string(), str::to_string))
                .collect()
        };
        let mut args = strings(&ctr["args"]);
        let grpc = free_port().to_string();
        match args.iter().position(|a| a == "--grpc-port-base") {
            Some(i) if i + 1 < args.len() => args[i + 1] = grpc,
            _ => {
                args.retain(|a| !a.starts_with("--grpc-port-base="));
                args.extend(["--grpc-port-base".to_string(), grpc]);
            }
        }
        let mut env = Vec::new();
        for e in ctr["env"].as_array().into_iter().flatten() {
            let name = e["name"].as_str().expect("env name").to_string();
            let value = match (
                e["value"].as_str(),
                e["valueFrom"]["fieldRef"]["fieldPath"].as_str(),
            ) {
                (Some(v), _) => v.to_string(),
                (None, Some("metadata.namespace")) => self.home.clone(),
                (None, Some("metadata.name")) => POD_NAME.to_string(),
                // As the kubelet resolves it: the container's limit, in bytes.
                _ if e["valueFrom"]["resourceFieldRef"]["resource"] == "limits.memory" => {
                    let q = ctr["resources"]["limits"]["memory"]
                        .as_str()
                        .expect("the operator container has a memory limit");
                    rayfarm_operator::reconcile::parse_quantity(q)
                        .expect("a memory quantity")
                        .to_string()
                }
                _ => panic!("the test cannot resolve the chart's env {e}"),
            };
            env.push((name, value));
        }
        env.push((
            "KUBECONFIG".to_string(),
            self.sa_kubeconfig().display().to_string(),
        ));
        let metrics: u16 = args
            .iter()
            .position(|a| a == "--metrics-addr")
            .and_then(|i| args.get(i + 1))
            .and_then(|a| a.rsplit(':').next())
            .and_then(|p| p.parse().ok())
            .unwrap_or_else(|| panic!("no --metrics-addr HOST:PORT in the chart's args {args:?}"));
        let log = self.dir.join("operator.log");
        println!(
            "operator: rayfarm-operator {} as {}, env {env:?}, log {}",
            args.join(" "),
            self.user(),
            log.display()
        );
        let mut op = Operator::spawn(&args, &env, &log);
        wait_until("the operator to serve /metrics", SECS30, || {
            if let Some(status) = op.exited() {
                panic!(
                    "the operator exited ({status}); its log:\n{}",
                    tail(&log, 40)
                );
            }
            TcpStream::connect(("127.0.0.1", metrics))
                .map(drop)
                .map_err(|e| format!("127.0.0.1:{metrics}: {e}"))
        });
        op
    }

    /// The chart's pre-delete hook, as `helm uninstall` runs it: the operator binary
    /// with the hook Job's args and env, as the chart's ServiceAccount (the Job's pod
    /// cannot run here: there is no node). Returns its exit status and output.
    fn run_uninstall_hook(&self) -> (std::process::ExitStatus, String) {
        let job = self.rendered("templates/uninstall-hook.yaml");
        assert_eq!(
            job["metadata"]["annotations"]["helm.sh/hook"], "pre-delete",
            "the drain Job is a pre-delete hook"
        );
        let spec = &job["spec"]["template"]["spec"];
        assert_eq!(spec["serviceAccountName"], self.sa.as_str());
        let ctr = &spec["containers"][0];
        let args: Vec<String> = ctr["args"]
            .as_array()
            .expect("the hook's args")
            .iter()
            .map(|a| a.as_str().expect("a string arg").to_string())
            .collect();
        let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_rayfarm-operator"));
        cmd.args(&args).env("KUBECONFIG", self.sa_kubeconfig());
        for e in ctr["env"].as_array().into_iter().flatten() {
            if let (Some(n), Some(v)) = (e["name"].as_str(), e["value"].as_str()) {
                cmd.env(n, v);
            }
        }
        let out = cmd.output().expect("running rayfarm-operator drain");
        let text = format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        (out.status, text)
    }

    fn create_job(&self, ns: &str, name: &str) -> String {
        let rj = json!({
            "apiVersion": "rayfarm.dev/v1alpha1",
            "kind": "RenderJob",
            "metadata": { "name": name, "namespace": ns },
            "spec": { "scene": "s3://scenes/x/manifest.json", "output": "s3://renders/x/", "workers": 2 },
        });
        self.c
            .kubectl_input(&["create", "-f", "-"], &rj.to_string())
            .unwrap_or_else(|e| panic!("creating RenderJob {ns}/{name}: {e}"));
        let got = self
            .c
            .get_one(RJ, name, ns)
            .unwrap_or_else(|e| panic!("{e}"));
        got["metadata"]["uid"].as_str().expect("uid").to_string()
    }

    fn delete_job(&self, ns: &str, name: &str) {
        self.c
            .kubectl(&["delete", RJ, name, "-n", ns, "--wait=true", "--timeout=30s"])
            .unwrap_or_else(|e| {
                let rj = self.c.get_opt(RJ, name, ns);
                panic!("kubectl delete rj {ns}/{name} did not complete: {e}; the RenderJob: {rj:?}")
            });
    }

    /// Waits for `phase` in a status that describes the current generation.
    fn wait_status(&self, ns: &str, name: &str, phase: &str) -> Value {
        let what = format!("RenderJob {ns}/{name} to report phase {phase} for its generation");
        wait_until(&what, SECS30, || {
            let rj = self.c.get_one(RJ, name, ns)?;
            let st = &rj["status"];
            if st["phase"] == phase && st["observedGeneration"] == rj["metadata"]["generation"] {
                Ok(rj)
            } else {
                Err(format!(
                    "generation {}, status {st}",
                    rj["metadata"]["generation"]
                ))
            }
        })
    }

    /// Waits until `resource` `name` exists, controlled by RenderJob `job` with `uid`.
    fn wait_owned(&self, ns: &str, resource: &str, name: &str, job: &str, uid: &str) -> Value {
        let what = format!("{resource} {ns}/{name} controlled by RenderJob {job} (uid {uid})");
        wait_until(&what, SECS60, || {
            let obj = self.c.get_one(resource, name, ns)?;
            owned_by(&obj, "RenderJob", job, uid)?;
            Ok(obj)
        })
    }

    /// The token Secret, the shards' Service and StatefulSet of a job, owned by `uid`,
    /// and the StatefulSet's first pod.
    fn wait_job_objects(&self, ns: &str, job: &str, uid: &str) -> [Value; 4] {
        let secret = self.wait_owned(ns, "secret", &format!("{job}-token"), job, uid);
        let svc = self.wait_owned(ns, "service", &format!("{job}-redis"), job, uid);
        let sts = self.wait_owned(ns, "statefulset", &format!("{job}-redis"), job, uid);
        let pod_name = format!("{job}-redis-0");
        let sts_uid = sts["metadata"]["uid"].as_str().unwrap_or_default();
        let what = format!("pod {ns}/{pod_name}, Pending, created by StatefulSet {job}-redis");
        let pod = wait_until(&what, SECS30, || {
            let pod = self.c.get_one("pod", &pod_name, ns)?;
            owned_by(&pod, "StatefulSet", &format!("{job}-redis"), sts_uid)?;
            match pod["status"]["phase"].as_str() {
                Some("Pending") => Ok(pod),
                other => Err(format!("phase {other:?}")),
            }
        });
        [secret, svc, sts, pod]
    }

    /// Waits until nothing labelled with the job is left (in its namespace, and the
    /// orchestrator Service in the operator's).
    fn wait_nothing_left(&self, ns: &str, job: &str, why: &str) {
        let what = format!("nothing labelled {JOB_LABEL}={job} left in {ns} ({why})");
        // The token Secret goes by garbage collection, and a garbage collector that
        // started just before the RenderJob CRD was installed learns of RenderJobs only
        // at its next discovery resync (30 s): a CI run on a fresh control plane waited
        // out 30 s with the Secret still there (2026-12-22).
        wait_until(&what, Duration::from_secs(75), || {
            let mut left = self.c.names(JOB_KINDS, ns, &format!("{JOB_LABEL}={job}"))?;
            let elsewhere = format!("{JOB_LABEL}={job},rayfarm.dev/job-namespace={ns}");
            left.extend(self.c.names("services", &self.home, &elsewhere)?);
            if left.is_empty() {
                Ok(())
            } else {
                Err(format!("left: {left:?}"))
            }
        });
    }
}

/// 1. A RenderJob gets the cleanup finalizer, its token Secret, the headless Service and
///    StatefulSet of its Redis shard, all owned by it; the StatefulSet controller
///    creates the shard's pod (Pending: no node).
pub fn a_renderjob_gets_a_finalizer_a_token_secret_and_redis_shards(w: &World) {
    let (ns, job) = (w.a.as_str(), "first");
    let uid = w.create_job(ns, job);
    wait_until(
        "the finalizer rayfarm.dev/cleanup on RenderJob first",
        SECS30,
        || {
            let rj = w.c.get_one(RJ, job, ns)?;
            let f = &rj["metadata"]["finalizers"];
            if f.as_array()
                .is_some_and(|a| a.iter().any(|x| x == FINALIZER))
            {
                Ok(())
            } else {
                Err(format!("finalizers {f}"))
            }
        },
    );
    let [secret, svc, sts, _pod] = w.wait_job_objects(ns, job, &uid);
    assert_eq!(secret["type"], "Opaque", "the token Secret's type");
    assert!(
        secret["data"]["token"]
            .as_str()
            .is_some_and(|t| !t.is_empty()),
        "the token Secret has no key `token`: its keys are {:?}",
        secret["data"]
            .as_object()
            .map(|m| m.keys().collect::<Vec<_>>())
    );
    assert_eq!(
        svc["spec"]["clusterIP"], "None",
        "the shards' Service is headless"
    );
    assert_eq!(sts["spec"]["replicas"], 1, "one shard for 2 workers");
}

/// The shards' container pulls with the chart's `image.redis.pullPolicy`, and a
/// NetworkPolicy lets only the job's own pods reach them.
pub fn the_shards_get_the_pull_policy_and_a_network_policy(w: &World) {
    let (ns, job) = (w.a.as_str(), "first");
    let uid = w.c.get_one(RJ, job, ns).unwrap_or_else(|e| panic!("{e}"))["metadata"]["uid"]
        .as_str()
        .unwrap_or_default()
        .to_string();
    let sts =
        w.c.get_one("statefulset", "first-redis", ns)
            .unwrap_or_else(|e| panic!("{e}"));
    let containers = &sts["spec"]["template"]["spec"]["containers"];
    let redis = containers
        .as_array()
        .and_then(|a| a.iter().find(|x| x["name"] == "redis").or(a.first()))
        .expect("the StatefulSet has a container");
    assert_eq!(
        redis["imagePullPolicy"], REDIS_PULL_POLICY,
        "the shards' imagePullPolicy: the chart is installed with \
         image.redis.pullPolicy={REDIS_PULL_POLICY} (RAYFARM_REDIS_IMAGE_PULL_POLICY)"
    );
    let np = w.wait_owned(ns, "networkpolicy", "first-redis", job, &uid);
    let spec = &np["spec"];
    let pods = &sts["spec"]["template"]["metadata"]["labels"];
    let sel = &spec["podSelector"];
    let non_empty = |k: &str| {
        sel[k].as_object().is_some_and(|m| !m.is_empty())
            || sel[k].as_array().is_some_and(|a| !a.is_empty())
    };
    assert!(
        non_empty("matchLabels") || non_empty("matchExpressions"),
        "the NetworkPolicy's podSelector {sel} is empty: it would apply to every pod of {ns}"
    );
    selects(sel, pods).unwrap_or_else(|e| {
        panic!("the NetworkPolicy's podSelector does not select the shard pods: {e}")
    });
    assert!(
        spec["policyTypes"]
            .as_array()
            .is_some_and(|t| t.iter().any(|x| x == "Ingress")),
        "policyTypes {} lack Ingress",
        spec["policyTypes"]
    );
    let rules = spec["ingress"].as_array().cloned().unwrap_or_default();
    assert!(
        !rules.is_empty(),
        "the NetworkPolicy has no ingress rule: {spec}"
    );
    // Each peer: pods of the job (its namespace, the job's label), or the operator's
    // pods (the orchestrators connect to the shards) pinned to the operator's
    // namespace: a selector on labels alone admits any pod that a tenant labels so.
    let job_only = |p: &Value| {
        p["matchLabels"][JOB_LABEL] == job
            || p["matchExpressions"].as_array().is_some_and(|a| {
                a.iter().any(|e| {
                    e["key"] == JOB_LABEL && e["operator"] == "In" && e["values"] == json!([job])
                })
            })
    };
    // A namespaceSelector that selects only namespace `name`.
    let pinned = |n: &Value, name: &str| {
        n["matchLabels"]["kubernetes.io/metadata.name"] == name
            || n["matchExpressions"].as_array().is_some_and(|a| {
                a.iter().any(|e| {
                    e["key"] == "kubernetes.io/metadata.name"
                        && e["operator"] == "In"
                        && e["values"] == json!([name])
                })
            })
    };
    let operator_pods = json!({
        "app.kubernetes.io/part-of": "rayfarm",
        "app.kubernetes.io/component": "operator",
    });
    let mut job_peer = false;
    for rule in &rules {
        let from = rule["from"].as_array().cloned().unwrap_or_default();
        assert!(
            !from.is_empty(),
            "ingress rule {rule} has no `from`: it allows every source"
        );
        for peer in &from {
            assert!(
                peer.get("ipBlock").is_none(),
                "ingress peer {peer} admits an ipBlock"
            );
            let pods = &peer["podSelector"];
            match peer.get("namespaceSelector") {
                None => assert!(
                    job_only(pods),
                    "ingress peer {peer} admits pods of {ns} without the label {JOB_LABEL}: {job}"
                ),
                Some(nsel) if job_only(pods) => assert!(
                    pinned(nsel, ns),
                    "ingress peer {peer} admits pods labelled {JOB_LABEL}: {job} of other namespaces"
                ),
                Some(nsel) => {
                    let non_empty = pods.as_object().is_some_and(|m| !m.is_empty());
                    assert!(
                        non_empty && selects(pods, &operator_pods).is_ok(),
                        "ingress peer {peer} admits pods other than the job's and the operator's"
                    );
                    assert!(
                        pinned(nsel, &w.home),
                        "ingress peer {peer} admits pods labelled as the operator in every \
                         namespace (namespaceSelector {nsel}): any tenant can label a pod so; \
                         pin it to the operator's namespace (namespaceSelector matchLabels \
                         kubernetes.io/metadata.name: {})",
                        w.home
                    );
                }
            }
            job_peer |= peer.get("namespaceSelector").is_none() && job_only(pods);
        }
    }
    assert!(
        job_peer,
        "no ingress peer admits the job's own pods (its workers): {spec}"
    );
}

/// 2. The status: Pending for the current generation, with the three conditions; and
///    `kubectl get rj` shows the phase and the workers.
pub fn the_status_is_pending_with_conditions_and_kubectl_get_shows_it(w: &World) {
    let (ns, job) = (w.a.as_str(), "first");
    let rj = w.wait_status(ns, job, "Pending");
    let generation = &rj["metadata"]["generation"];
    let conditions = rj["status"]["conditions"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    for (t, status) in [
        ("Ready", "False"),
        ("Progressing", "True"),
        ("Failed", "False"),
    ] {
        let cond = conditions
            .iter()
            .find(|x| x["type"] == t)
            .unwrap_or_else(|| panic!("no condition {t} in {conditions:?}"));
        assert_eq!(
            &cond["observedGeneration"], generation,
            "condition {t}: {cond}"
        );
        assert_eq!(
            cond["status"], status,
            "condition {t} of a Pending job: {cond}"
        );
    }
    wait_until(
        "a row `first ... Pending ... 2` in `kubectl get rj`",
        SECS30,
        || {
            let table = w.c.kubectl(&["get", "rj", "-n", ns])?;
            let row = table_row(&table, job).ok_or_else(|| format!("no row {job}:\n{table}"))?;
            let cell = |k: &str| row.get(k).map_or("", String::as_str);
            if cell("PHASE") == "Pending" && cell("WORKERS") == "2" {
                Ok(())
            } else {
                Err(format!("row {row:?} of:\n{table}"))
            }
        },
    );
}

/// The cells of the row whose NAME is `name`, by column header (a column starts where
/// its header does).
fn table_row(table: &str, name: &str) -> Option<BTreeMap<String, String>> {
    let mut lines = table.lines();
    let header = lines.next()?;
    let mut starts = Vec::new();
    let mut prev = ' ';
    for (i, ch) in header.char_indices() {
        if ch != ' ' && prev == ' ' {
            starts.push(i);
        }
        prev = ch;
    }
    let titles: Vec<&str> = header.split_whitespace().collect();
    lines.find_map(|line| {
        let row: BTreeMap<String, String> = titles
            .iter()
            .enumerate()
            .map(|(k, t)| {
                let end = starts
                    .get(k + 1)
                    .copied()
                    .unwrap_or(line.len())
                    .min(line.len());
                let cell = line.get(starts[k].min(end)..end).unwrap_or("").trim();
                (t.to_string(), cell.to_string())
            })
            .collect();
        (row.get("NAME").map(String::as_str) == Some(name)).then_some(row)
    })
}

/// 3. The phase change is recorded as a Normal Event `Pending` on the RenderJob.
pub fn a_pending_event_is_recorded(w: &World) {
    let (ns, job) = (w.a.as_str(), "first");
    let rj = w.c.get_one(RJ, job, ns).unwrap_or_else(|e| panic!("{e}"));
    let uid = &rj["metadata"]["uid"];
    wait_until(
        "a Normal Event `Pending` on RenderJob first",
        SECS30,
        || {
            let selector = format!("involvedObject.name={job}");
            let ev =
                w.c.get(&["events", "-n", ns, "--field-selector", &selector])?;
            let items = ev["items"].as_array().cloned().unwrap_or_default();
            let found = items.iter().any(|e| {
                e["reason"] == "Pending"
                    && e["type"] == "Normal"
                    && e["involvedObject"]["kind"] == "RenderJob"
                    && &e["involvedObject"]["uid"] == uid
            });
            if found {
                return Ok(());
            }
            let seen: Vec<String> = items
                .iter()
                .map(|e| {
                    format!(
                        "{} {} on {}",
                        e["type"], e["reason"], e["involvedObject"]["kind"]
                    )
                })
                .collect();
            Err(format!("events: {seen:?}"))
        },
    );
}

/// 4. `suspend: true` → Suspended, the shards' StatefulSet and Service deleted;
///    `suspend: false` → Pending again, with the shards again.
pub fn suspend_removes_the_shards_and_resume_brings_them_back(w: &World) {
    let (ns, job) = (w.a.as_str(), "first");
    let patch = |on: bool| {
        let p = json!({ "spec": { "suspend": on } }).to_string();
        w.c.must(&["patch", RJ, job, "-n", ns, "--type", "merge", "-p", &p]);
    };
    patch(true);
    w.wait_status(ns, job, "Suspended");
    wait_until(
        "the StatefulSet and Service first-redis to be deleted",
        SECS30,
        || {
            let sts = w.c.get_opt("statefulset", "first-redis", ns)?;
            let svc = w.c.get_opt("service", "first-redis", ns)?;
            if sts.is_none() && svc.is_none() {
                Ok(())
            } else {
                Err(format!(
                    "StatefulSet there: {}, Service there: {}",
                    sts.is_some(),
                    svc.is_some()
                ))
            }
        },
    );
    patch(false);
    let rj = w.wait_status(ns, job, "Pending");
    let uid = rj["metadata"]["uid"].as_str().unwrap_or_default();
    w.wait_owned(ns, "statefulset", "first-redis", job, uid);
    w.wait_owned(ns, "service", "first-redis", job, uid);
}

/// 5. `kubectl delete rj` completes (the finalizer is handled) and nothing of the job is
///    left: the operator deletes the shards, the garbage collector the token Secret.
pub fn deleting_a_renderjob_completes_and_leaves_nothing(w: &World) {
    let (ns, job) = (w.a.as_str(), "first");
    w.delete_job(ns, job);
    assert!(
        w.c.get_opt(RJ, job, ns)
            .unwrap_or_else(|e| panic!("{e}"))
            .is_none(),
        "RenderJob first is still there after kubectl delete --wait"
    );
    w.wait_nothing_left(ns, job, "the token Secret goes by garbage collection");
}

/// 6. Two RenderJobs of the same name in two namespaces run side by side, each with its
///    own objects; deleting one leaves the other's alone.
pub fn two_renderjobs_in_two_namespaces_each_get_their_own_shards(w: &World) {
    let job = "two";
    let ua = w.create_job(&w.a, job);
    let ub = w.create_job(&w.b, job);
    for (ns, uid) in [(&w.a, &ua), (&w.b, &ub)] {
        w.wait_status(ns, job, "Pending");
        w.wait_job_objects(ns, job, uid);
    }
    w.delete_job(&w.a, job);
    w.wait_nothing_left(&w.a, job, "the other RenderJob two was deleted");
    let sts =
        w.c.get_one("statefulset", "two-redis", &w.b)
            .unwrap_or_else(|e| panic!("{e}"));
    owned_by(&sts, "RenderJob", job, &ub).unwrap_or_else(|e| panic!("{e}"));
    let rj = w.c.get_one(RJ, job, &w.b).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(rj["status"]["phase"], "Pending", "RenderJob {}/two", w.b);
}

/// 7. A RenderJob deleted and created again under the same name: the new object (a new
///    uid) gets objects of its own, none left over from the old one.
pub fn a_renderjob_created_again_under_its_name_gets_fresh_objects(w: &World) {
    let (ns, job) = (w.a.as_str(), "again");
    let old = w.create_job(ns, job);
    w.wait_owned(ns, "statefulset", "again-redis", job, &old);
    w.delete_job(ns, job);
    let new = w.create_job(ns, job);
    assert_ne!(old, new, "the new RenderJob has the old one's uid");
    w.wait_status(ns, job, "Pending");
    // The old token Secret may still await the garbage collector when the new job
    // starts: the wait covers its replacement.
    w.wait_job_objects(ns, job, &new);
    w.delete_job(ns, job);
    w.wait_nothing_left(ns, job, "after the second delete");
}

/// 9b. `helm uninstall`'s pre-delete hook (`rayfarm-operator drain`) deletes every
///    RenderJob and returns once the running operator has let each go, so none is left
///    behind its finalizer when the operator is uninstalled.
pub fn the_uninstall_hook_deletes_every_renderjob(w: &World) {
    let ua = w.create_job(&w.a, "drained");
    let ub = w.create_job(&w.b, "drained");
    for (ns, uid) in [(&w.a, &ua), (&w.b, &ub)] {
        w.wait_status(ns, "drained", "Pending");
        w.wait_owned(ns, "statefulset", "drained-redis", "drained", uid);
    }
    let (status, out) = w.run_uninstall_hook();
    assert!(
        status.success(),
        "rayfarm-operator drain failed ({status}):\n{out}"
    );
    for ns in [&w.a, &w.b] {
        assert!(
            w.c.get_opt(RJ, "drained", ns)
                .unwrap_or_else(|e| panic!("{e}"))
                .is_none(),
            "RenderJob {ns}/drained is still there after the drain returned:\n{out}"
        );
        w.wait_nothing_left(ns, "drained", "after the drain");
    }
}

/// 1c. A StatefulSet deleted by hand is back within seconds: the operator watches what
///    it owns (`owns`), and the deletion wakes the RenderJob (its periodic look while
///    Pending is 30 s away).
pub fn a_statefulset_deleted_by_hand_comes_back(w: &World) {
    let (ns, job) = (w.a.as_str(), "repaired");
    let uid = w.create_job(ns, job);
    w.wait_status(ns, job, "Pending");
    let old = w.wait_owned(ns, "statefulset", "repaired-redis", job, &uid);
    let old_uid = old["metadata"]["uid"]
        .as_str()
        .unwrap_or_default()
        .to_string();
    w.c.must(&[
        "-n",
        ns,
        "delete",
        "statefulset",
        "repaired-redis",
        "--wait=true",
    ]);
    wait_until(
        "the deleted StatefulSet repaired-redis to be created again",
        Duration::from_secs(15),
        || match w.c.get_opt("statefulset", "repaired-redis", ns)? {
            Some(sts) if sts["metadata"]["uid"] != old_uid.as_str() => Ok(()),
            Some(_) => Err("still the old one".to_string()),
            None => Err("not there".to_string()),
        },
    );
    w.delete_job(ns, job);
    w.wait_nothing_left(ns, job, "after its delete");
}

/// 12. An operator installed with `watchNamespaces: [a]` (Roles in `a` and its own
///     namespace, no ClusterRole) reconciles RenderJobs in `a` under those Roles and leaves
///     those of `b` alone; the API server denies none of its requests.
pub fn an_operator_with_watch_namespaces_works_under_its_roles(c: &Cluster, s: &str, dir: &Path) {
    let w = World::install_with(c, s, dir, "ns", &[], &["a"]);
    let roles = w.c.must(&["-n", &w.a, "get", "role", "-o", "name"]);
    assert!(
        roles.contains("role.rbac.authorization.k8s.io/"),
        "no Role in {}: {roles}",
        w.a
    );
    let op = w.start_operator();
    let uid = w.create_job(&w.a, "watched");
    w.create_job(&w.b, "unwatched");
    w.wait_status(&w.a, "watched", "Pending");
    w.wait_job_objects(&w.a, "watched", &uid);
    // Another namespace's RenderJob gets nothing: no finalizer, no status, no shards.
    std::thread::sleep(Duration::from_secs(3));
    let other =
        w.c.get_one(RJ, "unwatched", &w.b)
            .unwrap_or_else(|e| panic!("{e}"));
    assert!(other["metadata"]["finalizers"].is_null(), "{other}");
    assert!(other["status"].is_null(), "{other}");
    assert!(
        w.c.get_opt("statefulset", "unwatched-redis", &w.b)
            .unwrap_or_else(|e| panic!("{e}"))
            .is_none()
    );
    w.delete_job(&w.a, "watched");
    w.wait_nothing_left(&w.a, "watched", "after its delete");
    drop(op);
    w.c.must(&["-n", &w.b, "delete", RJ, "unwatched", "--wait=true"]);
    // RBAC by use: nothing of this operator was denied.
    let path =
        w.c.kubeconfig
            .parent()
            .map(|d| d.join("audit.log"))
            .unwrap_or_default();
    let user = w.user();
    let needle = format!("\"username\":\"{user}\"");
    let text = std::fs::read_to_string(&path).unwrap_or_default();
    let mut n = 0;
    let mut denied = Vec::new();
    for line in text.lines().filter(|l| l.contains(&needle)) {
        let Ok(e) = serde_json::from_str::<Value>(line) else {
            continue;
        };
        n += 1;
        if e["responseStatus"]["code"] == 403
            && e["annotations"]["authorization.k8s.io/decision"] != "allow"
        {
            denied.push(format!("{} {}", e["verb"], e["requestURI"]));
        }
    }
    assert!(n > 0, "no request of {user} in {}", path.display());
    assert!(denied.is_empty(), "{user} was denied: {denied:#?}");
    println!("watchNamespaces operator: {n} requests, none denied");
    for ns in [&w.a, &w.b] {
        let _ = w.c.kubectl(&["delete", "namespace", ns, "--wait=false"]);
    }
    let _ =
        w.c.helm(&["uninstall", &w.home, "-n", &w.home, "--no-hooks"]);
    let _ =
        w.c.kubectl(&["delete", "namespace", &w.home, "--wait=false"]);
}

/// The longest name the CRD allows.
pub fn forty_character_name() -> String {
    let name = format!("name-of-forty-characters-{}", "x".repeat(15));
    assert_eq!(name.len(), 40);
    name
}

/// 8. A RenderJob with a name of 40 characters (the CRD's limit) reaches Pending with
///    every object: the names the operator derives from it are valid.
pub fn a_forty_character_name_gets_all_its_objects(w: &World) {
    let (ns, job) = (w.a.as_str(), forty_character_name());
    let uid = w.create_job(ns, &job);
    w.wait_status(ns, &job, "Pending");
    w.wait_job_objects(ns, &job, &uid);
    w.delete_job(ns, &job);
    w.wait_nothing_left(ns, &job, "after its delete");
}

/// 9. Deleting a namespace that holds a RenderJob completes (the operator handles the
///    finalizer of a job whose namespace is going).
pub fn deleting_a_namespace_with_a_renderjob_completes(w: &World) {
    let ns = w.b.as_str();
    if w.c
        .get_opt(RJ, "two", ns)
        .unwrap_or_else(|e| panic!("{e}"))
        .is_none()
    {
        // Scenario 6 failed before creating it.
        w.create_job(ns, "two");
        w.wait_status(ns, "two", "Pending");
    }
    if let Err(e) =
        w.c.kubectl(&["delete", "namespace", ns, "--wait=true", "--timeout=60s"])
    {
        let left = w.c.get(&["namespace", ns]).map(|n| n["status"].clone());
        let rj = w.c.get_opt(RJ, "two", ns);
        panic!(
            "namespace {ns} was not deleted within 60 s: {e}; its status {left:?}; RenderJob two: {rj:?}"
        );
    }
}

/// 10. Garbage collection: with the operator stopped, a RenderJob whose finalizer is
///     removed by hand is deleted, and the controller-manager's garbage collector
///     deletes what it owned (through the owner references alone).
pub fn the_garbage_collector_deletes_what_a_renderjob_owned(w: &World, op: Option<Operator>) {
    let (ns, job) = (w.a.as_str(), "orphaned");
    let uid = w.create_job(ns, job);
    w.wait_status(ns, job, "Pending");
    w.wait_job_objects(ns, job, &uid);
    drop(op);
    let remove = r#"[{"op":"remove","path":"/metadata/finalizers"}]"#;
    w.c.must(&["patch", RJ, job, "-n", ns, "--type", "json", "-p", remove]);
    w.c.must(&["delete", RJ, job, "-n", ns, "--wait=true", "--timeout=30s"]);
    let what = format!("the garbage collector to delete what RenderJob {job} owned");
    wait_until(&what, SECS60, || {
        let left = w.c.names(JOB_KINDS, ns, &format!("{JOB_LABEL}={job}"))?;
        if left.is_empty() {
            Ok(())
        } else {
            Err(format!("left: {left:?}"))
        }
    });
}

/// 11. RBAC by use: the operator's requests in the audit log (as the chart's
///     ServiceAccount) were never forbidden, and each verb it used is one the chart's
///     ClusterRole grants. Writes the table to e2e/out/rbac-used.md.
pub fn every_request_of_the_operator_was_allowed_by_the_cluster_role(w: &World) {
    let user = w.user();
    let path =
        w.c.kubeconfig
            .parent()
            .map_or_else(|| PathBuf::from("audit.log"), |d| d.join("audit.log"));
    let file = std::fs::File::open(&path)
        .unwrap_or_else(|e| panic!("the audit log {}: {e}", path.display()));
    let needle = format!("\"username\":\"{user}\"");
    let (a, b) = (format!("\"{}\"", w.a), format!("\"{}\"", w.b));
    let mut entries = Vec::new();
    // Writes to this test's RenderJobs by another service account: another operator.
    let mut others = BTreeSet::new();
    for line in BufReader::new(file).lines().map_while(Result::ok) {
        if !(line.contains(&needle) || line.contains(&a) || line.contains(&b)) {
            continue;
        }
        let Ok(e) = serde_json::from_str::<Value>(&line) else {
            continue;
        };
        let name = e["user"]["username"].as_str().unwrap_or_default();
        if name == user {
            entries.push(e);
        } else if e["objectRef"]["resource"] == "renderjobs"
            && ["patch", "update"].contains(&e["verb"].as_str().unwrap_or_default())
            && [&w.a, &w.b]
                .iter()
                .any(|n| e["objectRef"]["namespace"] == n.as_str())
            && !name.starts_with("system:serviceaccount:kube-system:")
        {
            others.insert(name.to_string());
        }
    }
    assert!(
        !entries.is_empty(),
        "no request of {user} in the audit log {}",
        path.display()
    );
    let scope = |e: &Value| match e["objectRef"]["namespace"].as_str() {
        None => "cluster-wide".to_string(),
        Some(n) if n == w.a || n == w.b => "job namespaces".to_string(),
        Some(n) if n == w.home => "operator's namespace".to_string(),
        Some(n) => format!("namespace {n}"),
    };
    // Denied by RBAC, and refused otherwise (admission: namespace terminating).
    let mut denied = Vec::new();
    let mut refused = Vec::new();
    // (group, resource) → verb → (where, response codes)
    type Use = BTreeMap<String, (BTreeSet<String>, BTreeSet<i64>)>;
    let mut used: BTreeMap<(String, String), Use> = BTreeMap::new();
    let mut non_resource = BTreeSet::new();
    for e in &entries {
        let verb = e["verb"].as_str().unwrap_or("?").to_string();
        let code = e["responseStatus"]["code"].as_i64().unwrap_or(0);
        let o = &e["objectRef"];
        if code == 403 {
            let line = format!(
                "{verb} {} (group {:?}) in {}: {} ({})",
                o["resource"],
                o["apiGroup"],
                scope(e),
                e["responseStatus"]["message"],
                e["requestURI"]
            );
            let authorized = e["annotations"]["authorization.k8s.io/decision"] == "allow";
            let terminating = e["responseStatus"]["message"]
                .as_str()
                .is_some_and(|m| m.contains("because it is being terminated"));
            if authorized && terminating {
                refused.push(line);
            } else {
                denied.push(line);
            }
        }
        let Some(resource) = o["resource"].as_str() else {
            non_resource.insert(format!("{verb} {}", e["requestURI"]));
            continue;
        };
        let resource = match o["subresource"].as_str() {
            Some(sub) => format!("{resource}/{sub}"),
            None => resource.to_string(),
        };
        let group = o["apiGroup"].as_str().unwrap_or_default().to_string();
        let slot = used
            .entry((group, resource))
            .or_default()
            .entry(verb)
            .or_default();
        slot.0.insert(scope(e));
        slot.1.insert(code);
    }
    let role = w.rendered("templates/clusterrole.yaml");
    let rules = role["rules"].as_array().cloned().unwrap_or_default();
    let has = |r: &Value, k: &str, v: &str| {
        r[k].as_array()
            .is_some_and(|a| a.iter().any(|x| x == v || x == "*"))
    };
    let granted = |group: &str, resource: &str| -> BTreeSet<String> {
        rules
            .iter()
            .filter(|r| has(r, "apiGroups", group) && has(r, "resources", resource))
            .flat_map(|r| r["verbs"].as_array().cloned().unwrap_or_default())
            .filter_map(|v| v.as_str().map(str::to_string))
            .collect()
    };
    let mut table = String::from(
        "| resource | verbs used (where) | response codes | verbs granted |\n|---|---|---|---|\n",
    );
    let mut ungranted = Vec::new();
    for ((group, resource), verbs) in &used {
        let grants = granted(group, resource);
        let mut cells = Vec::new();
        let mut codes = BTreeSet::new();
        for (verb, (wheres, cs)) in verbs {
            let ok = grants.contains(verb) || grants.contains("*");
            if !ok {
                ungranted.push(format!("{verb} {resource} (group {group:?})"));
            }
            let mark = if ok { "" } else { " **NOT GRANTED**" };
            let wheres: Vec<&str> = wheres.iter().map(String::as_str).collect();
            cells.push(format!("{verb} ({}){mark}", wheres.join(", ")));
            codes.extend(cs);
        }
        let name = if group.is_empty() {
            resource.clone()
        } else {
            format!("{group}/{resource}")
        };
        let codes: Vec<String> = codes.iter().map(i64::to_string).collect();
        let grants: Vec<&str> = grants.iter().map(String::as_str).collect();
        table.push_str(&format!(
            "| {name} | {} | {} | {} |\n",
            cells.join(", "),
            codes.join(", "),
            grants.join(", ")
        ));
    }
    for r in &non_resource {
        table.push_str(&format!("| (non-resource) {r} | | | |\n"));
    }
    let mut report = format!(
        "# Requests of the operator, as `{user}`\n\nFrom the API server's audit log \
         ({} requests), compared with the chart's ClusterRole (`helm template \
         --show-only templates/clusterrole.yaml`).\n\n{table}",
        entries.len()
    );
    if !refused.is_empty() {
        report.push_str(
            "\nAllowed by RBAC, refused with 403 by admission (writes into a namespace \
             being deleted):\n\n",
        );
        for r in &refused {
            report.push_str(&format!("- {r}\n"));
        }
    }
    println!("{report}");
    write_report("rbac-used.md", &report);
    assert!(
        others.is_empty(),
        "another operator reconciled this test's RenderJobs, as {others:?}: stop it \
         (the results above are not the operator's under test alone)"
    );
    assert!(
        denied.is_empty(),
        "{user} was denied (403):\n{}",
        denied.join("\n")
    );
    assert!(
        ungranted.is_empty(),
        "verbs the ClusterRole does not grant: {ungranted:?}"
    );
}
