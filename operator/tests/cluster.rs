//! The chart, the CRD and the operator against a real Kubernetes control plane: etcd,
//! kube-apiserver (TLS, Node and RBAC authorization, an audit log), the
//! controller-manager (garbage collector, namespace, StatefulSet, Deployment
//! controllers) and the scheduler, from `e2e/cluster.sh`. There is no node, so pods
//! stay Pending and a RenderJob stops at phase Pending (its shards never get ready).
//!
//! The mocked-API tests (`reconciler.rs`) check which requests the reconciler sends.
//! These check that a real server accepts them: the chart installs (every object it
//! renders is kept), the CRD's schema and CEL rules accept and reject what they should
//! with a message naming the field, and the real `rayfarm-operator` binary, run with the
//! chart's args and env as the chart's ServiceAccount (not as admin), drives RenderJobs
//! under the chart's ClusterRole: every request it made, read back from the audit log,
//! was allowed. Owner references are checked by the real garbage collector, the
//! finalizer by real deletes of RenderJobs and of a namespace.
//!
//! They are ignored by default (`.ci/run` starts the control plane and runs them):
//!
//! ```text
//! bash e2e/cluster.sh up
//! cargo test -p rayfarm-operator --all-features --test cluster -- --ignored
//! ```
//!
//! Without the control plane they fail, saying how to start it. `RAYFARM_E2E_KUBECONFIG`
//! and `RAYFARM_E2E_BIN` point them at another kubeconfig and kubectl/helm directory.
//! Tests run in parallel, each in namespaces of its own (a unique suffix); only
//! `the_operator_reconciles_renderjobs_under_the_charts_rbac` runs an operator (two
//! would fight over the same RenderJobs, as it watches every namespace) and creates
//! RenderJobs. A test that passes deletes what it created; one that fails leaves it for
//! inspection. The tables of the CRD cases and of the operator's requests are written
//! to `e2e/out/crd-cases.md` and `e2e/out/rbac-used.md`.

#[path = "cluster/operator.rs"]
mod operator;
#[path = "cluster/support.rs"]
mod support;

use operator::World;
use serde_json::{Value, json};
use std::collections::BTreeSet;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::Path;
use std::time::{Duration, Instant};
use support::{
    CHART, Cluster, Operator, cluster, scratch_dir, suffix, tail, wait_until, write_report,
    yaml_docs,
};

/// An object `helm template` renders.
struct Rendered {
    kind: String,
    /// `kind.group`, for kubectl.
    resource: String,
    name: String,
    /// Its namespace, or the release's (cluster-scoped objects ignore it).
    ns: String,
    doc: Value,
}

fn rendered_objects(text: &str, release_ns: &str) -> Vec<Rendered> {
    yaml_docs(text)
        .into_iter()
        .map(|doc| {
            let kind = doc["kind"].as_str().expect("kind").to_string();
            let api = doc["apiVersion"].as_str().expect("apiVersion");
            let resource = match api.split_once('/') {
                Some((group, _)) => format!("{}.{group}", kind.to_lowercase()),
                None => kind.to_lowercase(),
            };
            Rendered {
                name: doc["metadata"]["name"].as_str().expect("name").to_string(),
                ns: doc["metadata"]["namespace"]
                    .as_str()
                    .unwrap_or(release_ns)
                    .to_string(),
                kind,
                resource,
                doc,
            }
        })
        .collect()
}

/// Where `live` lacks or differs from what `want` (rendered) has: the server keeps every
/// field of a valid object (it drops unknown ones, with a warning), and adds defaults.
fn missing_in(want: &Value, live: &Value, path: &str, out: &mut Vec<String>) {
    match (want, live) {
        (Value::Object(w), Value::Object(l)) => {
            for (k, v) in w {
                let p = format!("{path}.{k}");
                match l.get(k) {
                    Some(lv) => missing_in(v, lv, &p, out),
                    // Go's omitempty: the server does not return empty values.
                    None if is_empty(v) => {}
                    None => out.push(format!("{p} is missing")),
                }
            }
        }
        (Value::Array(w), Value::Array(l)) if w.len() == l.len() => {
            for (i, (v, lv)) in w.iter().zip(l).enumerate() {
                missing_in(v, lv, &format!("{path}[{i}]"), out);
            }
        }
        _ if want == live => {}
        _ => out.push(format!("{path}: rendered {want}, the server has {live}")),
    }
}

/// null, "", 0, false, [] or {}.
fn is_empty(v: &Value) -> bool {
    match v {
        Value::Null => true,
        Value::Bool(b) => !b,
        Value::Number(n) => n.as_f64() == Some(0.0),
        Value::String(s) => s.is_empty(),
        Value::Array(a) => a.is_empty(),
        Value::Object(m) => m.is_empty(),
    }
}

/// `helm install` (a real install, not a dry run) and a check that the cluster holds
/// every object `helm template` renders for the same values, as rendered. Hooks are
/// created only when they run: the server must accept them (a server-side dry run).
fn install_and_check(c: &Cluster, release: &str, values: Option<&Path>) -> Vec<Rendered> {
    let values = values.map(|p| p.display().to_string());
    let mut extra = Vec::new();
    if let Some(v) = &values {
        extra.extend(["-f", v.as_str()]);
    }
    let mut install = vec![
        "install",
        release,
        CHART,
        "-n",
        release,
        "--create-namespace",
        "--skip-crds",
        // Helm 4 spells --wait=false so: wait for hooks only (there are no install hooks).
        "--wait=hookOnly",
    ];
    install.extend(&extra);
    c.must_helm(&install);
    let mut template = vec!["template", release, CHART, "-n", release];
    template.extend(&extra);
    let (hooks, objects): (Vec<Rendered>, Vec<Rendered>) =
        rendered_objects(&c.must_helm(&template), release)
            .into_iter()
            .partition(|o| {
                o.doc["metadata"]["annotations"]
                    .get("helm.sh/hook")
                    .is_some()
            });
    assert!(
        !objects.is_empty(),
        "helm template {release} renders nothing"
    );
    for o in &objects {
        let live = c
            .get_opt(&o.resource, &o.name, &o.ns)
            .unwrap_or_else(|e| panic!("{release}: {e}"))
            .unwrap_or_else(|| {
                panic!(
                    "{release}: helm template renders {} {} (namespace {}), the cluster has none after helm install",
                    o.kind, o.name, o.ns
                )
            });
        let mut diff = Vec::new();
        missing_in(&o.doc, &live, "", &mut diff);
        assert!(
            diff.is_empty(),
            "{release}: {} {} in the cluster is not what the chart renders:\n{}",
            o.kind,
            o.name,
            diff.join("\n")
        );
    }
    for h in &hooks {
        let args = ["create", "--dry-run=server", "-n", &h.ns, "-f", "-"];
        c.kubectl_input(&args, &h.doc.to_string())
            .unwrap_or_else(|e| {
                panic!(
                    "{release}: the server rejects the hook {} {}: {e}",
                    h.kind, h.name
                )
            });
    }
    let names = |v: &[Rendered]| -> Vec<String> {
        v.iter().map(|o| format!("{}/{}", o.kind, o.name)).collect()
    };
    println!(
        "{release}: {} objects, as rendered: {:?}; hooks accepted by a dry run: {:?}",
        objects.len(),
        names(&objects),
        names(&hooks)
    );
    objects
}

/// `helm uninstall`; every object of the release must then go.
fn uninstall(c: &Cluster, release: &str) {
    // --no-hooks: the chart's pre-delete hook is a Job (`rayfarm-operator drain`, which
    // deletes the RenderJobs while the operator runs); without a node its pod never
    // runs, and helm would wait for it until its --timeout.
    c.must_helm(&[
        "uninstall",
        release,
        "-n",
        release,
        "--no-hooks",
        "--wait=hookOnly",
    ]);
}

fn uninstall_and_check(c: &Cluster, release: &str, objects: &[Rendered]) {
    uninstall(c, release);
    for o in objects {
        let what = format!("{} {} to be deleted by helm uninstall", o.kind, o.name);
        wait_until(&what, Duration::from_secs(30), || {
            match c.get_opt(&o.resource, &o.name, &o.ns)? {
                None => Ok(()),
                Some(live) => Err(format!("still there: {}", live["metadata"])),
            }
        });
    }
}

/// Values that switch on, or change from its default, every value of values.yaml.
fn all_options(s: &str, dashboards_ns: &str, watch_ns: &str) -> Value {
    let image = |repo: &str, policy: &str| json!({ "repository": format!("registry.example.com/{repo}"), "tag": "e2e", "pullPolicy": policy });
    json!({
        "nameOverride": "farm",
        "fullnameOverride": format!("rayfarm-all-{s}"),
        "image": {
            "operator": image("rayfarm/operator", "Always"),
            "worker": image("rayfarm/worker", "Never"),
            "redis": image("redis", "Always"),
            "cli": image("rayfarm/cli", "Always"),
        },
        "imagePullSecrets": [{ "name": "registry-credentials" }],
        "watchNamespaces": [watch_ns],
        "cleanupOnUninstall": true,
        "networkPolicy": { "enabled": true },
        "logLevel": "debug,rayfarm_operator=trace",
        "logFormat": "json",
        "resources": {
            "requests": { "cpu": "250m", "memory": "256Mi" },
            "limits": { "cpu": "2", "memory": "2Gi" },
        },
        "serviceAccount": {
            "create": true,
            "name": format!("rayfarm-all-{s}-sa"),
            "annotations": { "eks.amazonaws.com/role-arn": "arn:aws:iam::123456789012:role/rayfarm" },
        },
        "rbac": { "create": true },
        "metrics": { "port": 9191 },
        "grpcPortBase": 50100,
        "replicas": 2,
        "serviceMonitor": {
            "enabled": true,
            "interval": "30s",
            "labels": { "release": "prometheus" },
        },
        "dashboards": {
            "enabled": true,
            "labels": { "grafana_dashboard": "1", "team": "render" },
            "namespace": dashboards_ns,
        },
        "podAnnotations": { "example.com/owner": "render-team" },
        "podSecurityContext": {
            "runAsNonRoot": true,
            "runAsUser": 65532,
            "runAsGroup": 65532,
            "fsGroup": 65532,
            "seccompProfile": { "type": "RuntimeDefault" },
            "supplementalGroups": [1000],
        },
        "securityContext": {
            "runAsNonRoot": true,
            "runAsUser": 65532,
            "runAsGroup": 65532,
            "readOnlyRootFilesystem": true,
            "allowPrivilegeEscalation": false,
            "capabilities": { "drop": ["ALL"] },
            "seccompProfile": { "type": "RuntimeDefault" },
        },
        "nodeSelector": { "kubernetes.io/os": "linux" },
        "tolerations": [{
            "key": "rayfarm.dev/dedicated",
            "operator": "Equal",
            "value": "operator",
            "effect": "NoSchedule",
        }],
        "affinity": { "nodeAffinity": { "requiredDuringSchedulingIgnoredDuringExecution": {
            "nodeSelectorTerms": [{ "matchExpressions": [{
                "key": "kubernetes.io/arch", "operator": "In", "values": ["amd64", "arm64"],
            }] }],
        } } },
    })
}

/// Keys of `defaults` (values.yaml) that `set` lacks, at any depth.
fn unset_keys(defaults: &Value, set: &Value, path: &str, out: &mut Vec<String>) {
    if let Value::Object(m) = defaults {
        for (k, v) in m {
            let p = if path.is_empty() {
                k.clone()
            } else {
                format!("{path}.{k}")
            };
            match set.get(k) {
                None => out.push(p),
                Some(s) => unset_keys(v, s, &p, out),
            }
        }
    }
}

/// Minimal monitoring.coreos.com/v1 CRDs (any content), for the chart's ServiceMonitor
/// and PodMonitor; applied only when absent, so a cluster with the Prometheus
/// Operator's own CRDs keeps them.
fn ensure_monitoring_crds(c: &Cluster, dir: &Path) {
    let crd = |kind: &str, plural: &str| {
        json!({
            "apiVersion": "apiextensions.k8s.io/v1",
            "kind": "CustomResourceDefinition",
            "metadata": { "name": format!("{plural}.monitoring.coreos.com") },
            "spec": {
                "group": "monitoring.coreos.com",
                "scope": "Namespaced",
                "names": {
                    "kind": kind,
                    "listKind": format!("{kind}List"),
                    "plural": plural,
                    "singular": kind.to_lowercase(),
                },
                "versions": [{
                    "name": "v1",
                    "served": true,
                    "storage": true,
                    "schema": { "openAPIV3Schema": {
                        "type": "object",
                        "x-kubernetes-preserve-unknown-fields": true,
                    } },
                }],
            },
        })
    };
    for (kind, plural) in [
        ("ServiceMonitor", "servicemonitors"),
        ("PodMonitor", "podmonitors"),
    ] {
        let name = format!("{plural}.monitoring.coreos.com");
        let there = c
            .kubectl(&["get", "crd", &name, "--ignore-not-found", "-o", "name"])
            .unwrap_or_else(|e| panic!("{e}"));
        if there.trim().is_empty() {
            let file = dir.join(format!("{plural}.crd.json"));
            std::fs::write(&file, crd(kind, plural).to_string())
                .unwrap_or_else(|e| panic!("{}: {e}", file.display()));
            c.must(&["apply", "--server-side", "-f", &file.display().to_string()]);
        }
        c.wait_established(&name);
    }
}

#[test]
#[ignore = "needs the e2e control plane: bash e2e/cluster.sh up (run by .ci/run)"]
fn helm_lint_and_install_with_default_and_all_options() {
    let c = cluster();
    let s = suffix();
    let dir = scratch_dir(&s);
    println!("{}", c.must_helm(&["lint", "--strict", CHART]));

    // Every value of values.yaml set; a value added to it must be added here.
    let dashboards_ns = format!("rf-dash-{s}");
    let watch_ns = format!("rf-watch-{s}");
    let all = all_options(&s, &dashboards_ns, &watch_ns);
    let path = c.root.join("charts/rayfarm/values.yaml");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let defaults: Value = serde_saphyr::from_str(&text).expect("values.yaml");
    let mut unset = Vec::new();
    unset_keys(&defaults, &all, "", &mut unset);
    assert!(
        unset.is_empty(),
        "values.yaml has values the all-options install does not set (add them to all_options): {unset:?}"
    );
    let values = dir.join("all-options.json");
    std::fs::write(&values, all.to_string()).expect("writing the values");
    let v = values.display().to_string();
    println!("{}", c.must_helm(&["lint", "--strict", CHART, "-f", &v]));

    ensure_monitoring_crds(&c, &dir);
    let default = format!("rf-def-{s}");
    let default_objects = install_and_check(&c, &default, None);
    let has = |objects: &[Rendered], kind: &str, ns: &str| {
        objects.iter().any(|o| o.kind == kind && o.ns == ns)
    };
    for kind in ["ClusterRole", "ClusterRoleBinding"] {
        assert!(
            has(&default_objects, kind, &default),
            "the default install has no {kind}"
        );
    }
    // The namespaces the all-options values name must exist before the install.
    c.create_namespace(&dashboards_ns);
    c.create_namespace(&watch_ns);
    let everything = format!("rf-all-{s}");
    let all_objects = install_and_check(&c, &everything, Some(&values));
    // What the options switch on.
    for (kind, ns, option) in [
        ("ServiceMonitor", &everything, "serviceMonitor.enabled"),
        ("PodMonitor", &everything, "serviceMonitor.enabled"),
        ("ConfigMap", &dashboards_ns, "dashboards.namespace"),
        ("Role", &watch_ns, "watchNamespaces"),
        ("RoleBinding", &watch_ns, "watchNamespaces"),
        (
            "Role",
            &everything,
            "watchNamespaces (the release namespace)",
        ),
        ("NetworkPolicy", &everything, "networkPolicy.enabled"),
    ] {
        assert!(
            has(&all_objects, kind, ns),
            "the all-options install has no {kind} in {ns} ({option})"
        );
    }
    assert!(
        !has(&all_objects, "ClusterRole", &everything),
        "with watchNamespaces set the chart should render Roles, not a ClusterRole"
    );

    uninstall_and_check(&c, &default, &default_objects);
    uninstall_and_check(&c, &everything, &all_objects);
    for ns in [&default, &everything, &dashboards_ns, &watch_ns] {
        c.delete_namespace(ns);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// A RenderJob manifest (YAML, as a user writes it) with `spec` indented below `spec:`.
fn renderjob_yaml(name: &str, spec: &str) -> String {
    let spec: String = spec.lines().map(|l| format!("  {l}\n")).collect();
    format!(
        "apiVersion: rayfarm.dev/v1alpha1\nkind: RenderJob\nmetadata:\n  name: {name}\nspec:\n{spec}"
    )
}

const VALID: &str = "scene: s3://scenes/x/manifest.json\noutput: s3://renders/x/\nworkers: 2";

#[test]
#[ignore = "needs the e2e control plane: bash e2e/cluster.sh up (run by .ci/run)"]
fn the_crd_accepts_valid_renderjobs_and_rejects_invalid_ones_naming_the_field() {
    let c = cluster();
    c.apply_renderjob_crd();
    let s = suffix();
    let ns = format!("rf-crd-{s}");
    c.create_namespace(&ns);
    let example_path = c.root.join("examples/renderjob.yaml");
    let example = std::fs::read_to_string(&example_path)
        .unwrap_or_else(|e| panic!("{}: {e}", example_path.display()));
    let forty = operator::forty_character_name();
    let forty_one = format!("{forty}x");
    let with = |extra: &str| format!("{VALID}\n{extra}");
    // (case, manifest, None: accepted | Some(field the rejection must name))
    let cases: Vec<(&str, String, Option<&str>)> = vec![
        ("examples/renderjob.yaml", example, None),
        (
            "minimal: scene, output, workers",
            renderjob_yaml("minimal", VALID),
            None,
        ),
        (
            "workerResources {cpu: 1 (an integer), memory: 1Gi}",
            renderjob_yaml(
                "cpu-integer",
                &with("workerResources:\n  cpu: 1\n  memory: 1Gi"),
            ),
            None,
        ),
        (
            "a name of 40 characters",
            renderjob_yaml(&forty, VALID),
            None,
        ),
        (
            "plan: true, stop {timeLimit: 1h 30m, noise: 0.02}, preview {every: 30s}",
            renderjob_yaml(
                "budgeted",
                &with("plan: true\nstop: {timeLimit: 1h 30m, noise: 0.02}\npreview: {every: 30s}"),
            ),
            None,
        ),
        (
            "stop {timeLimit: ten minutes}",
            renderjob_yaml("bad", &with("stop: {timeLimit: ten minutes}")),
            Some("spec.stop.timeLimit"),
        ),
        (
            "stop {noise: 0}",
            renderjob_yaml("bad", &with("stop: {noise: 0}")),
            Some("spec.stop.noise"),
        ),
        (
            "preview {every: 30}",
            renderjob_yaml("bad", &with("preview: {every: \"30\"}")),
            Some("spec.preview.every"),
        ),
        (
            "scene http://…",
            renderjob_yaml(
                "bad",
                "scene: http://scenes/x/manifest.json\noutput: s3://renders/x/\nworkers: 2",
            ),
            Some("spec.scene"),
        ),
        (
            "output /renders/x/",
            renderjob_yaml(
                "bad",
                "scene: s3://scenes/x/manifest.json\noutput: /renders/x/\nworkers: 2",
            ),
            Some("spec.output"),
        ),
        (
            "profiling 640x100 > resolution 320x200",
            renderjob_yaml(
                "bad",
                &with(
                    "resolution: {width: 320, height: 200}\nprofiling: {width: 640, height: 100}",
                ),
            ),
            Some("spec.profiling"),
        ),
        (
            "samplesPerPixel 0",
            renderjob_yaml("bad", &with("samplesPerPixel: 0")),
            Some("spec.samplesPerPixel"),
        ),
        (
            "samplesPerPixel -1",
            renderjob_yaml("bad", &with("samplesPerPixel: -1")),
            Some("spec.samplesPerPixel"),
        ),
        (
            "workers 0",
            renderjob_yaml(
                "bad",
                "scene: s3://scenes/x/manifest.json\noutput: s3://renders/x/\nworkers: 0",
            ),
            Some("spec.workers"),
        ),
        (
            "memory \"4 GB\"",
            renderjob_yaml("bad", &with("workerResources:\n  memory: 4 GB")),
            Some("spec.workerResources.memory"),
        ),
        (
            "memory lots",
            renderjob_yaml("bad", &with("workerResources:\n  memory: lots")),
            Some("spec.workerResources.memory"),
        ),
        (
            "a name of 41 characters",
            renderjob_yaml(&forty_one, VALID),
            Some("metadata.name"),
        ),
        (
            "a name starting with a digit (1job)",
            renderjob_yaml("1job", VALID),
            Some("metadata.name"),
        ),
    ];
    let mut rows =
        String::from("| case | expected | outcome | server message |\n|---|---|---|---|\n");
    let mut wrong = Vec::new();
    let mut warnings = BTreeSet::new();
    for (case, manifest, reject) in &cases {
        // A CRD that just changed may take a moment to validate with its new schema.
        let deadline = Instant::now() + Duration::from_secs(3);
        let (good, accepted, text) = loop {
            let r = c.kubectl_input(
                &["apply", "--dry-run=server", "-n", &ns, "-f", "-"],
                manifest,
            );
            let (accepted, text) = match r {
                Ok(out) => (true, out),
                Err(e) => (false, e),
            };
            let good = match reject {
                None => accepted,
                Some(field) => !accepted && text.contains(field),
            };
            if good || Instant::now() >= deadline {
                break (good, accepted, text);
            }
            std::thread::sleep(Duration::from_millis(500));
        };
        let mut message = Vec::new();
        for line in text.lines().map(str::trim).filter(|l| !l.is_empty()) {
            if line.starts_with("Warning:") {
                warnings.insert(line.to_string());
            } else {
                message.push(line);
            }
        }
        let message = message.join(" ");
        let expected = match reject {
            None => "accepted".to_string(),
            Some(f) => format!("rejected naming `{f}`"),
        };
        let outcome = match (accepted, good) {
            (true, true) => "accepted",
            (false, true) => "rejected",
            (true, false) => "**accepted** (not as intended)",
            (false, false) => "**rejected** (not as intended)",
        };
        rows.push_str(&format!(
            "| {case} | {expected} | {outcome} | {} |\n",
            message.replace('|', "\\|")
        ));
        if !good {
            wrong.push(format!(
                "{case}: expected {expected}; the server said: {message}"
            ));
        }
    }
    let version = c
        .kubectl(&["version", "-o", "json"])
        .ok()
        .and_then(|v| serde_json::from_str::<Value>(&v).ok())
        .and_then(|v| {
            v["serverVersion"]["gitVersion"]
                .as_str()
                .map(str::to_string)
        })
        .unwrap_or_default();
    let mut report = format!(
        "# RenderJob CRD cases\n\n`kubectl apply --dry-run=server` of each manifest against \
         kube-apiserver {version} with charts/rayfarm/crds/renderjob.yaml.\n\n{rows}"
    );
    if !warnings.is_empty() {
        report.push_str("\nWarnings the server returned:\n\n");
        for w in &warnings {
            report.push_str(&format!("- {w}\n"));
        }
    }
    println!("{report}");
    write_report("crd-cases.md", &report);
    c.delete_namespace(&ns);
    assert!(
        wrong.is_empty(),
        "{} of {} cases are not as intended:\n{}",
        wrong.len(),
        cases.len(),
        wrong.join("\n")
    );
}

/// The message of a caught panic.
fn panic_text(p: &(dyn std::any::Any + Send)) -> String {
    p.downcast_ref::<String>()
        .cloned()
        .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
        .unwrap_or_else(|| "(a panic without a message)".to_string())
}

/// Runs the scenarios one after the other; a failed one is recorded (with its name) and
/// the next ones still run, so that one run reports every failure.
struct Scenarios {
    op: Option<Operator>,
    failures: Vec<String>,
    n: usize,
}

impl Scenarios {
    fn run(&mut self, name: &str, f: impl FnOnce(&mut Option<Operator>)) {
        self.n += 1;
        if let Some(status) = self.op.as_mut().and_then(Operator::exited) {
            self.failures
                .push(format!("{name}: not run: the operator exited ({status})"));
            return;
        }
        println!("== scenario {name}");
        let t = Instant::now();
        match catch_unwind(AssertUnwindSafe(|| f(&mut self.op))) {
            Ok(()) => println!("   ok ({:.1} s)", t.elapsed().as_secs_f64()),
            Err(p) => {
                let msg = panic_text(&*p);
                println!("   FAILED: {msg}");
                self.failures.push(format!("{name}: {msg}"));
            }
        }
    }
}

#[test]
#[ignore = "needs the e2e control plane: bash e2e/cluster.sh up (run by .ci/run)"]
fn the_operator_reconciles_renderjobs_under_the_charts_rbac() {
    let c = cluster();
    c.apply_renderjob_crd();
    let s = suffix();
    let dir = scratch_dir(&s);
    let w = World::install(&c, &s, &dir);
    let op = w.start_operator();
    let log = op.log.clone();
    let mut run = Scenarios {
        op: Some(op),
        failures: Vec::new(),
        n: 0,
    };
    run.run(
        "1 a RenderJob gets a finalizer, a token Secret and Redis shards",
        |_| operator::a_renderjob_gets_a_finalizer_a_token_secret_and_redis_shards(&w),
    );
    run.run(
        "1b the shards get the pull policy and a network policy",
        |_| operator::the_shards_get_the_pull_policy_and_a_network_policy(&w),
    );
    run.run("1c a StatefulSet deleted by hand comes back", |_| {
        operator::a_statefulset_deleted_by_hand_comes_back(&w)
    });
    run.run(
        "2 the status is Pending with conditions, and kubectl get shows it",
        |_| operator::the_status_is_pending_with_conditions_and_kubectl_get_shows_it(&w),
    );
    run.run("3 a Pending event is recorded", |_| {
        operator::a_pending_event_is_recorded(&w)
    });
    run.run(
        "4 suspend removes the shards, resume brings them back",
        |_| operator::suspend_removes_the_shards_and_resume_brings_them_back(&w),
    );
    run.run(
        "5 deleting a RenderJob completes and leaves nothing",
        |_| operator::deleting_a_renderjob_completes_and_leaves_nothing(&w),
    );
    run.run(
        "6 two RenderJobs in two namespaces each get their own shards",
        |_| operator::two_renderjobs_in_two_namespaces_each_get_their_own_shards(&w),
    );
    run.run(
        "7 a RenderJob created again under its name gets fresh objects",
        |_| operator::a_renderjob_created_again_under_its_name_gets_fresh_objects(&w),
    );
    run.run("8 a name of 40 characters gets all its objects", |_| {
        operator::a_forty_character_name_gets_all_its_objects(&w)
    });
    run.run(
        "9b the uninstall hook deletes every RenderJob and waits for them",
        |_| operator::the_uninstall_hook_deletes_every_renderjob(&w),
    );
    run.run("9 deleting a namespace with a RenderJob completes", |_| {
        operator::deleting_a_namespace_with_a_renderjob_completes(&w)
    });
    run.run("the operator is still running", |op| {
        let status = op.as_mut().and_then(Operator::exited);
        assert!(
            status.is_none(),
            "the operator exited on its own: {status:?}"
        );
    });
    run.run(
        "10 the garbage collector deletes what a RenderJob owned (operator stopped)",
        |op| operator::the_garbage_collector_deletes_what_a_renderjob_owned(&w, op.take()),
    );
    run.run(
        "11 every request of the operator was allowed by the chart's ClusterRole",
        |_| operator::every_request_of_the_operator_was_allowed_by_the_cluster_role(&w),
    );
    drop(run.op.take());
    // Only now that the cluster-wide operator is gone can another one run without both
    // reconciling the same RenderJobs.
    run.run(
        "12 an operator with watchNamespaces works under its Roles",
        |_| operator::an_operator_with_watch_namespaces_works_under_its_roles(&c, &s, &dir),
    );

    let text = std::fs::read_to_string(&log).unwrap_or_default();
    let errors: Vec<&str> = text.lines().filter(|l| l.contains("ERROR")).collect();
    let warnings: Vec<&str> = text.lines().filter(|l| l.contains("WARN")).collect();
    println!(
        "the operator's log ({}): {} ERROR lines, {} WARN lines",
        log.display(),
        errors.len(),
        warnings.len()
    );
    for l in errors.iter().chain(&warnings) {
        println!("  {l}");
    }
    if !run.failures.is_empty() {
        println!(
            "the operator's log ({}), last 40 lines:\n{}",
            log.display(),
            tail(&log, 40)
        );
        println!(
            "left for inspection: namespaces {}, {}, {}; release {} (helm uninstall {} -n {})",
            w.home, w.a, w.b, w.home, w.home, w.home
        );
        panic!(
            "{} of {} scenarios failed:\n{}",
            run.failures.len(),
            run.n,
            run.failures.join("\n")
        );
    }
    uninstall(&c, &w.home);
    for ns in [&w.a, &w.b, &w.home] {
        c.delete_namespace(ns);
    }
    let _ = std::fs::remove_dir_all(&dir);
}
