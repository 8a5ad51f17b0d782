//! The generated CRD matches the Rust types; every YAML file of the chart that is not a
//! template parses; the example RenderJob is a valid RenderJob; the dashboards' PromQL
//! names only metrics the code exports.

use rayfarm_operator::crd::RenderJob;
use serde_json::Value;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

#[test]
fn the_committed_crd_is_the_one_the_types_generate() {
    let want = rayfarm_operator::crd_yaml().unwrap();
    for p in rayfarm_operator::CRD_PATHS {
        let have = std::fs::read_to_string(root().join(p)).unwrap_or_default();
        assert!(
            have == want,
            "{p} is stale: run `cargo run -p rayfarm-operator -- crdgen --root .`"
        );
    }
    // What users see: group, kind, short name, printer columns, CEL rules.
    let crd: Value = serde_saphyr::from_str(&want).unwrap();
    assert_eq!(crd["spec"]["group"], "rayfarm.dev");
    assert_eq!(crd["spec"]["names"]["kind"], "RenderJob");
    assert_eq!(crd["spec"]["names"]["shortNames"][0], "rj");
    let v = &crd["spec"]["versions"][0];
    assert_eq!(v["name"], "v1alpha1");
    let cols: Vec<&str> = v["additionalPrinterColumns"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["name"].as_str().unwrap())
        .collect();
    assert_eq!(cols, ["Phase", "Progress", "Paths/s", "Workers", "Age"]);
    assert!(want.contains("x-kubernetes-validations"));
    assert!(want.contains("self.startsWith('s3://')"));
    assert!(v["subresources"]["status"].is_object());
}

fn yaml_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            if p.file_name().is_some_and(|n| n != "templates") {
                yaml_files(&p, out);
            }
        } else if p.extension().is_some_and(|x| x == "yaml" || x == "yml") {
            out.push(p);
        }
    }
}

#[test]
fn every_chart_yaml_that_is_not_a_template_parses() {
    let mut files = Vec::new();
    yaml_files(&root().join("charts/rayfarm"), &mut files);
    assert!(files.len() >= 3, "{files:?}");
    for f in &files {
        let text = std::fs::read_to_string(f).unwrap();
        let v: Result<Value, _> = serde_saphyr::from_str(&text);
        assert!(v.is_ok(), "{}: {:?}", f.display(), v.err());
    }
    // The values schema is JSON and knows every top-level value.
    let schema: Value = serde_json::from_str(
        &std::fs::read_to_string(root().join("charts/rayfarm/values.schema.json")).unwrap(),
    )
    .unwrap();
    let values: Value = serde_saphyr::from_str(
        &std::fs::read_to_string(root().join("charts/rayfarm/values.yaml")).unwrap(),
    )
    .unwrap();
    for k in values.as_object().unwrap().keys() {
        assert!(
            schema["properties"].get(k).is_some(),
            "values.{k} is not in the schema"
        );
    }
}

#[test]
fn the_example_renderjob_is_a_valid_renderjob() {
    let text = std::fs::read_to_string(root().join("examples/renderjob.yaml")).unwrap();
    let rj: RenderJob = serde_saphyr::from_str(&text).unwrap();
    assert!(rayfarm_operator::reconcile::validate(&rj).is_ok());
    assert!(rj.spec.scene.starts_with("s3://"));
}

/// The chart's ClusterRole grants every verb the operator calls (`API_VERBS`, kept next
/// to the calls). Without `deletecollection` on deployments and statefulsets, `cleanup`
/// got 403: no job reached Succeeded or Suspended and `kubectl delete rj` hung on the
/// finalizer.
#[test]
fn the_cluster_role_grants_every_verb_the_operator_uses() {
    // The ClusterRole and the per-namespace Roles share the rules of "rayfarm.rules".
    let text =
        std::fs::read_to_string(root().join("charts/rayfarm/templates/_helpers.tpl")).unwrap();
    let start = text
        .find(r#"{{- define "rayfarm.rules" -}}"#)
        .expect("the rayfarm.rules template");
    let body = &text[start..];
    let body = &body[body.find('\n').unwrap() + 1..body.find("{{- end }}").unwrap()];
    let plain = format!(
        "rules:\n{}",
        body.lines().map(|l| format!("  {l}\n")).collect::<String>()
    );
    let role: Value = serde_saphyr::from_str(&plain).unwrap();
    let rules = role["rules"].as_array().expect("rules");
    let grants = |group: &str, resource: &str, verb: &str| {
        rules.iter().any(|r| {
            let has = |k: &str, v: &str| {
                r[k].as_array()
                    .is_some_and(|a| a.iter().any(|x| x.as_str() == Some(v)))
            };
            has("apiGroups", group) && has("resources", resource) && has("verbs", verb)
        })
    };
    let mut missing = Vec::new();
    for (group, resource, verbs) in rayfarm_operator::platform::kubernetes::API_VERBS {
        for verb in *verbs {
            if !grants(group, resource, verb) {
                missing.push(format!("{verb} {resource} (group '{group}')"));
            }
        }
    }
    assert!(missing.is_empty(), "the ClusterRole lacks: {missing:?}");
    // ...and nothing more: least privilege.
    let mut extra = Vec::new();
    for r in rules {
        let strs = |k: &str| -> Vec<String> {
            r[k].as_array()
                .into_iter()
                .flatten()
                .filter_map(|x| x.as_str().map(str::to_string))
                .collect()
        };
        for group in strs("apiGroups") {
            for resource in strs("resources") {
                for verb in strs("verbs") {
                    let used = rayfarm_operator::platform::kubernetes::API_VERBS
                        .iter()
                        .any(|(g, res, vs)| {
                            *g == group && *res == resource && vs.contains(&verb.as_str())
                        });
                    if !used {
                        extra.push(format!("{verb} {resource} (group '{group}')"));
                    }
                }
            }
        }
    }
    assert!(
        extra.is_empty(),
        "the ClusterRole grants what the operator never calls: {extra:?}"
    );
    assert!(grants("apps", "deployments", "deletecollection"));
}

/// Metric names `/metrics` exposes (with the `_total` of counters).
fn exported() -> BTreeSet<String> {
    use rayfarm_telemetry::metrics::Metrics;
    let m = std::sync::Arc::new(Metrics::new());
    // Families appear in the text once they have a series: touch every one.
    let s = m.scope(&[("renderjob", "ns/job")]);
    s.paths_completed().inc();
    s.rays_traced("trace[0]").inc();
    s.bytes_sent().inc();
    s.bytes_received().inc();
    s.bags_enqueued().inc();
    s.bags_processed().inc();
    s.busy_seconds().inc();
    s.queue_bags("trace[0]").set(1);
    s.workers("accum", "idle").set(1);
    s.paths_total().set(1);
    let text = m.render();
    let mut out = BTreeSet::new();
    for line in text.lines() {
        if let Some(rest) = line.strip_prefix("# TYPE ") {
            let mut it = rest.split_whitespace();
            let (name, kind) = (it.next().unwrap(), it.next().unwrap());
            out.insert(if kind == "counter" {
                format!("{name}_total")
            } else {
                name.to_string()
            });
        }
    }
    out
}

fn exprs(v: &Value, out: &mut Vec<String>) {
    match v {
        Value::Object(m) => {
            for (k, x) in m {
                if k == "expr"
                    && let Some(s) = x.as_str()
                {
                    out.push(s.to_string());
                }
                exprs(x, out);
            }
        }
        Value::Array(a) => a.iter().for_each(|x| exprs(x, out)),
        _ => {}
    }
}

#[test]
fn dashboards_query_only_metrics_the_code_exports() {
    let names = exported();
    assert!(names.contains("rayfarm_paths_completed_total"), "{names:?}");
    let dir = root().join("charts/rayfarm/dashboards");
    let mut n = 0;
    for e in std::fs::read_dir(&dir).unwrap().flatten() {
        let text = std::fs::read_to_string(e.path()).unwrap();
        let dash: Value = serde_json::from_str(&text)
            .unwrap_or_else(|err| panic!("{}: {err}", e.path().display()));
        let mut ex = Vec::new();
        exprs(&dash, &mut ex);
        assert!(!ex.is_empty(), "{} has no queries", e.path().display());
        for q in ex {
            let used: Vec<&str> = q
                .split(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
                .filter(|w| w.starts_with("rayfarm_"))
                .collect();
            assert!(!used.is_empty(), "{q} names no rayfarm metric");
            for m in used {
                assert!(
                    names.contains(m),
                    "{}: {m} is not exported ({q})",
                    e.path().display()
                );
            }
            n += 1;
        }
    }
    assert!(n >= 5, "{n} queries");
}

#[test]
fn the_operators_default_memory_holds_an_8k_and_two_4k_jobs_finishing_at_once() {
    use rayfarm_operator::reconcile::parse_quantity;
    use rayfarm_render::fits::{ASSEMBLY_PIXEL_BYTES, ORCHESTRATOR_BASE_BYTES};
    let values: Value = serde_saphyr::from_str(
        &std::fs::read_to_string(root().join("charts/rayfarm/values.yaml")).unwrap(),
    )
    .unwrap();
    let limit = values["resources"]["limits"]["memory"].as_str().unwrap();
    let limit = parse_quantity(limit).unwrap();
    // What the values' comment promises, at the cost the operator checks jobs against.
    let need = ORCHESTRATOR_BASE_BYTES + (7680 * 4320 + 2 * 3840 * 2160) * ASSEMBLY_PIXEL_BYTES;
    assert!(limit >= need, "limit {limit} < {need}");
    // Outputs are encoded in memory: /tmp needs no room for them.
    let d =
        std::fs::read_to_string(root().join("charts/rayfarm/templates/deployment.yaml")).unwrap();
    assert!(d.contains("sizeLimit: 64Mi"), "the /tmp emptyDir is small");
    // The operator checks jobs against its own limit, which the downward API gives it.
    let env = d
        .split("- name: RAYFARM_MEMORY_LIMIT")
        .nth(1)
        .expect("RAYFARM_MEMORY_LIMIT");
    let env: String = env.lines().take(5).collect::<Vec<_>>().join("\n");
    assert!(
        env.contains("resourceFieldRef:") && env.contains("resource: limits.memory"),
        "{env}"
    );
}

#[test]
fn a_4k_image_encodes_without_a_file_system() {
    // Encoded in memory: the bytes of both files, with no scratch file (the operator's
    // /tmp is small and its root file system read-only).
    let img = rayfarm_render::render::Image {
        width: 3840,
        height: 2160,
        rgb: vec![0.5; 3840 * 2160 * 3],
    };
    let files = rayfarm_operator::reconcile::encode_outputs("big", &img).unwrap();
    assert_eq!(files[0].0, "big.exr");
    assert_eq!(&files[0].1[..4], &[0x76, 0x2f, 0x31, 0x01], "EXR magic");
    assert_eq!(files[1].0, "big.png");
    assert_eq!(&files[1].1[1..4], b"PNG");
}
