#!/usr/bin/python3
"""Prometheus checks of the end-to-end run (e2e/local.sh): Debian's Prometheus scraping the
cluster as prometheus-operator would for the chart's monitors, and the dashboards' queries
read back through its HTTP API. Needs only Debian's python3 and python3-yaml.

    promcheck.py config --chart-manifests FILE --out prometheus.yml [--scrape-interval 5s]
                        (--api-server URL --ca CA --cert CERT --key KEY
                         | --sd http [--sd-url http://127.0.0.1:9099] [--sd-refresh 5s])
    promcheck.py sd     --api-server URL --ca CA --cert CERT --key KEY
                        [--listen 127.0.0.1:9099]
    promcheck.py check  --prometheus URL --dashboard JSON --renderjob NS/NAME
                        [--wait SECONDS] [--rates-nonzero] [--var NAME=VALUE ...]
    promcheck.py agree  --prometheus URL --dashboard JSON --renderjob NS/NAME
                        --start UNIX --end UNIX
                        (--rendered-note NOTE | --paths N --bytes-sent B --bytes-received R)
                        [--tolerance 0.10] [--step 5] [--settle 20] [--var NAME=VALUE ...]

`config` translates every monitoring.coreos.com/v1 PodMonitor and ServiceMonitor in the
output of `helm template ... --set serviceMonitor.enabled=true` into a scrape config with
`kubernetes_sd_configs` against the given API server, with the relabelling
prometheus-operator generates for them (see `pod_monitor` and `service_monitor`).
Debian's prometheus is built without the kubernetes SD: with `--sd http` the same
scrape configs take their targets from `http_sd_configs` instead, served by `sd`, which
lists pods, Services and Endpoints from the API server and gives them the kubernetes
SD's `__meta_kubernetes_*` labels, so the relabelling is the same.

`check` runs every query of every panel of a Grafana dashboard (rows included) for one
RenderJob and fails naming the queries whose answer is empty.

`agree` compares what the throughput panels show over the job with the job's own totals
(the operator's `Rendered` event); see `agree`'s docstring for why the panel is
integrated.

Exit status: 0 when everything holds, 1 when a check fails, 2 on bad input.
"""

import argparse
import http.server
import json
import math
import re
import ssl
import sys
import time
import urllib.error
import urllib.parse
import urllib.request

import yaml

MONITORING_API = "monitoring.coreos.com/v1"


class NoAliases(yaml.SafeDumper):
    """A dumper that writes repeated lists out (Prometheus' YAML has no use for anchors)."""

    def ignore_aliases(self, data):
        return True


class Bad(Exception):
    """Bad input: a clear message and exit status 2."""


# ---------------------------------------------------------------------------------------
# config: PodMonitor / ServiceMonitor -> Prometheus scrape_configs
# ---------------------------------------------------------------------------------------


def sanitize(name):
    """A Kubernetes label name as the kubernetes SD meta label suffix
    (`app.kubernetes.io/name` -> `app_kubernetes_io_name`)."""
    return re.sub(r"[^a-zA-Z0-9_]", "_", name)


def selector_relabels(selector, kind, where):
    """Keep/drop rules for a label selector on `kind` (`pod` or `service`) labels, in
    prometheus-operator's order: matchLabels by key, then matchExpressions. (The values go
    into the regex as they are, as prometheus-operator writes them.)"""
    selector = selector or {}
    label = f"__meta_kubernetes_{kind}_label_"
    present = f"__meta_kubernetes_{kind}_labelpresent_"
    out = []
    for key, value in sorted((selector.get("matchLabels") or {}).items()):
        n = sanitize(key)
        out.append({"action": "keep", "source_labels": [label + n, present + n], "regex": f"({value});true"})
    for e in selector.get("matchExpressions") or []:
        n = sanitize(e.get("key", ""))
        op = e.get("operator")
        values = "|".join(str(v) for v in e.get("values") or [])
        if op in ("In", "NotIn"):
            action = "keep" if op == "In" else "drop"
            out.append({"action": action, "source_labels": [label + n, present + n], "regex": f"({values});true"})
        elif op in ("Exists", "DoesNotExist"):
            action = "keep" if op == "Exists" else "drop"
            out.append({"action": action, "source_labels": [present + n], "regex": "true"})
        else:
            raise Bad(f"{where}: selector operator {op!r} is not one of In, NotIn, Exists, DoesNotExist")
    return out


# Endpoint fields that map one to one onto scrape_config fields.
ENDPOINT_FIELDS = {
    "interval": "scrape_interval",
    "scrapeTimeout": "scrape_timeout",
    "path": "metrics_path",
    "params": "params",
    "scheme": "scheme",
    "followRedirects": "follow_redirects",
    "enableHttp2": "enable_http2",
    "proxyUrl": "proxy_url",
}
ENDPOINT_HANDLED = set(ENDPOINT_FIELDS) | {
    "port",
    "targetPort",
    "portNumber",
    "relabelings",
    "metricRelabelings",
    "filterRunning",
    "honorLabels",
    "honorTimestamps",
}
SPEC_FIELDS = {"sampleLimit": "sample_limit", "targetLimit": "target_limit", "labelLimit": "label_limit"}
SPEC_HANDLED = set(SPEC_FIELDS) | {
    "selector",
    "namespaceSelector",
    "podMetricsEndpoints",
    "endpoints",
    "jobLabel",
    "podTargetLabels",
    "targetLabels",
}

RELABEL_KEYS = ("sourceLabels", "separator", "targetLabel", "regex", "modulus", "replacement", "action")


def relabel(r, where):
    """A monitor's RelabelConfig as Prometheus' relabel_config (prometheus-operator's
    generateRelabelConfig): the fields given, the action lowercased; Prometheus' defaults
    (separator `;`, regex `(.*)`, replacement `$1`, action replace) fill in the rest."""
    unknown = set(r) - set(RELABEL_KEYS)
    if unknown:
        raise Bad(f"{where}: relabeling fields {sorted(unknown)} are not understood")
    out = {}
    if r.get("sourceLabels"):
        out["source_labels"] = list(r["sourceLabels"])
    if r.get("separator") is not None:
        out["separator"] = r["separator"]
    if r.get("targetLabel"):
        out["target_label"] = r["targetLabel"]
    if r.get("regex"):
        out["regex"] = r["regex"]
    if r.get("modulus"):
        out["modulus"] = r["modulus"]
    if r.get("replacement") is not None:
        out["replacement"] = r["replacement"]
    if r.get("action"):
        out["action"] = str(r["action"]).lower()
    return out


def replace(target, source=None, replacement=None, regex=None, separator=None):
    r = {}
    if source is not None:
        r["source_labels"] = list(source)
    if separator is not None:
        r["separator"] = separator
    if regex is not None:
        r["regex"] = regex
    if replacement is not None:
        r["replacement"] = replacement
    r["target_label"] = target
    return r


def sd_config(role, namespaces, args):
    """Where the targets come from: `kubernetes_sd_configs` against the API server, or
    (`--sd http`) the `sd` bridge, which serves the kubernetes SD's targets and meta labels
    over HTTP SD for a Prometheus built without it (Debian's)."""
    if args.sd == "http":
        query = urllib.parse.urlencode([("role", role)] + [("namespace", n) for n in namespaces])
        return "http_sd_configs", {"url": f"{args.sd_url.rstrip('/')}/targets?{query}", "refresh_interval": args.sd_refresh}
    sd = {"role": role}
    if namespaces:
        sd["namespaces"] = {"names": namespaces}
    sd["api_server"] = args.api_server
    sd["tls_config"] = {"ca_file": args.ca, "cert_file": args.cert, "key_file": args.key}
    return "kubernetes_sd_configs", sd


def namespaces_of(monitor):
    """namespaceSelector: `any: true` is every namespace (no list); `matchNames` those;
    neither, the monitor's own namespace."""
    sel = monitor["spec"].get("namespaceSelector") or {}
    if sel.get("any"):
        return []
    if sel.get("matchNames"):
        return list(sel["matchNames"])
    return [monitor["metadata"].get("namespace") or "default"]


def check_fields(obj, handled, where):
    unknown = set(obj) - handled
    if unknown:
        raise Bad(
            f"{where}: fields {sorted(unknown)} have no translation here "
            "(extend promcheck.py rather than scrape differently from prometheus-operator)"
        )


def scrape_config(kind, m, i, ep, role, args, relabelings):
    """One endpoint's scrape_config, in prometheus-operator's field order. Left out:
    sharding's hashmod/keep pair (one shard keeps every target)."""
    ns, name, spec = m["metadata"].get("namespace") or "default", m["metadata"]["name"], m["spec"]
    where = f"{m['kind']} {ns}/{name} endpoint {i}"
    sc = {"job_name": f"{kind}/{ns}/{name}/{i}", "honor_labels": bool(ep.get("honorLabels", False))}
    if "honorTimestamps" in ep:
        sc["honor_timestamps"] = bool(ep["honorTimestamps"])
    key, sd = sd_config(role, namespaces_of(m), args)
    sc[key] = [sd]
    for k, v in ENDPOINT_FIELDS.items():
        if ep.get(k) not in (None, ""):
            sc[v] = ep[k]
    sc["relabel_configs"] = relabelings + [relabel(r, where) for r in ep.get("relabelings") or []]
    for k, v in SPEC_FIELDS.items():
        if spec.get(k):
            sc[v] = spec[k]
    if ep.get("metricRelabelings"):
        sc["metric_relabel_configs"] = [relabel(r, where) for r in ep["metricRelabelings"]]
    return sc


INIT = [{"source_labels": ["job"], "target_label": "__tmp_prometheus_job_name"}]
RUNNING = {"action": "drop", "source_labels": ["__meta_kubernetes_pod_phase"], "regex": "(Failed|Succeeded)"}


def target_labels(meta, names):
    """Labels copied from the pod's (service's) labels onto the target."""
    return [
        replace(sanitize(l), source=[f"{meta}_{sanitize(l)}"], regex="(.+)", replacement="${1}") for l in names or []
    ]


def job_and_endpoint(default_job, spec, meta, ep):
    out = [default_job]
    if spec.get("jobLabel"):
        out.append(replace("job", source=[f"{meta}_{sanitize(spec['jobLabel'])}"], regex="(.+)", replacement="${1}"))
    if ep.get("port"):
        out.append(replace("endpoint", replacement=str(ep["port"])))
    elif ep.get("targetPort") not in (None, ""):
        out.append(replace("endpoint", replacement=str(ep["targetPort"])))
    return out


def target_port(ep):
    """A deprecated `targetPort`: the pod's container port by name or number."""
    tp = ep["targetPort"]
    if isinstance(tp, int):
        return [{"action": "keep", "source_labels": ["__meta_kubernetes_pod_container_port_number"], "regex": tp}]
    return [{"action": "keep", "source_labels": ["__meta_kubernetes_pod_container_port_name"], "regex": tp}]


def pod_monitor(m, args):
    """prometheus-operator's (v0.93, promcfg.go generatePodMonitorConfig) scrape config of
    each PodMonitor endpoint: role pod; drop finished pods; keep the selected pods' port;
    labels namespace, container, pod; job `<namespace>/<name>` (or the pod label
    `jobLabel`); endpoint = the port name; then the endpoint's relabelings verbatim."""
    ns, name, spec = m["metadata"].get("namespace") or "default", m["metadata"]["name"], m["spec"]
    check_fields(spec, SPEC_HANDLED, f"PodMonitor {ns}/{name}")
    out = []
    for i, ep in enumerate(spec.get("podMetricsEndpoints") or []):
        where = f"PodMonitor {ns}/{name} podMetricsEndpoints[{i}]"
        check_fields(ep, ENDPOINT_HANDLED, where)
        r = list(INIT)
        if ep.get("filterRunning", True):
            r.append(RUNNING)
        r += selector_relabels(spec.get("selector"), "pod", where)
        if ep.get("port"):
            r.append({"action": "keep", "source_labels": ["__meta_kubernetes_pod_container_port_name"], "regex": ep["port"]})
        elif ep.get("portNumber"):
            r.append(
                {"action": "keep", "source_labels": ["__meta_kubernetes_pod_container_port_number"], "regex": ep["portNumber"]}
            )
        elif ep.get("targetPort") not in (None, ""):
            r += target_port(ep)
        r += [
            replace("namespace", source=["__meta_kubernetes_namespace"]),
            replace("container", source=["__meta_kubernetes_pod_container_name"]),
            replace("pod", source=["__meta_kubernetes_pod_name"]),
        ]
        r += target_labels("__meta_kubernetes_pod_label", spec.get("podTargetLabels"))
        r += job_and_endpoint(replace("job", replacement=f"{ns}/{name}"), spec, "__meta_kubernetes_pod_label", ep)
        out.append(scrape_config("podMonitor", m, i, ep, "pod", args, r))
    return out


def service_monitor(m, args):
    """prometheus-operator's (v0.93, promcfg.go generateServiceMonitorConfig) scrape config
    of each ServiceMonitor endpoint: role endpoints (its default); keep the selected
    Services' endpoint port; labels node/pod (from the address' target), namespace,
    service, pod, container; drop finished pods; job = the Service's name (or its label
    `jobLabel`); endpoint = the port name; then the endpoint's relabelings verbatim."""
    ns, name, spec = m["metadata"].get("namespace") or "default", m["metadata"]["name"], m["spec"]
    check_fields(spec, SPEC_HANDLED, f"ServiceMonitor {ns}/{name}")
    target = ["__meta_kubernetes_endpoint_address_target_kind", "__meta_kubernetes_endpoint_address_target_name"]
    out = []
    for i, ep in enumerate(spec.get("endpoints") or []):
        where = f"ServiceMonitor {ns}/{name} endpoints[{i}]"
        check_fields(ep, ENDPOINT_HANDLED - {"portNumber"}, where)
        r = list(INIT)
        r += selector_relabels(spec.get("selector"), "service", where)
        if ep.get("port"):
            r.append({"action": "keep", "source_labels": ["__meta_kubernetes_endpoint_port_name"], "regex": ep["port"]})
        elif ep.get("targetPort") not in (None, ""):
            r += target_port(ep)
        r += [
            replace("node", source=target, separator=";", regex="Node;(.*)", replacement="${1}"),
            replace("pod", source=target, separator=";", regex="Pod;(.*)", replacement="${1}"),
            replace("namespace", source=["__meta_kubernetes_namespace"]),
            replace("service", source=["__meta_kubernetes_service_name"]),
            replace("pod", source=["__meta_kubernetes_pod_name"]),
            replace("container", source=["__meta_kubernetes_pod_container_name"]),
        ]
        if ep.get("filterRunning", True):
            r.append(RUNNING)
        r += target_labels("__meta_kubernetes_service_label", spec.get("targetLabels"))
        r += target_labels("__meta_kubernetes_pod_label", spec.get("podTargetLabels"))
        default_job = replace("job", source=["__meta_kubernetes_service_name"], replacement="${1}")
        r += job_and_endpoint(default_job, spec, "__meta_kubernetes_service_label", ep)
        out.append(scrape_config("serviceMonitor", m, i, ep, "endpoints", args, r))
    return out


def cmd_config(args):
    if args.sd == "kubernetes":
        missing = [f"--{a.replace('_', '-')}" for a in ("api_server", "ca", "cert", "key") if not getattr(args, a)]
        if missing:
            raise Bad(f"--sd kubernetes needs {' '.join(missing)}")
    try:
        with open(args.chart_manifests) as f:
            docs = [d for d in yaml.safe_load_all(f) if isinstance(d, dict)]
    except (OSError, yaml.YAMLError) as e:
        raise Bad(f"{args.chart_manifests}: {e}")
    monitors = [
        d for d in docs if d.get("apiVersion") == MONITORING_API and d.get("kind") in ("PodMonitor", "ServiceMonitor")
    ]
    if not monitors:
        raise Bad(
            f"{args.chart_manifests}: no {MONITORING_API} PodMonitor or ServiceMonitor "
            "(render the chart with --set serviceMonitor.enabled=true)"
        )
    scrape = []
    for m in monitors:
        scrape += (pod_monitor if m["kind"] == "PodMonitor" else service_monitor)(m, args)
    if not scrape:
        raise Bad(f"{args.chart_manifests}: the monitors have no endpoints")
    config = {
        "global": {"scrape_interval": args.scrape_interval, "evaluation_interval": args.scrape_interval},
        "scrape_configs": scrape,
    }
    header = (
        f"# Generated by e2e/local/promcheck.py from {args.chart_manifests}: the chart's\n"
        "# monitors as prometheus-operator translates them, discovered through the API server.\n"
    )
    with open(args.out, "w") as f:
        f.write(header + yaml.dump(config, Dumper=NoAliases, sort_keys=False, default_flow_style=False))
    for sc in scrape:
        if "kubernetes_sd_configs" in sc:
            sd = sc["kubernetes_sd_configs"][0]
            where = f"role {sd['role']} in " + (",".join(sd.get("namespaces", {}).get("names", [])) or "all namespaces")
        else:
            where = sc["http_sd_configs"][0]["url"]
        print(f"{sc['job_name']}: {where}, every {sc.get('scrape_interval', args.scrape_interval)}", file=sys.stderr)
    print(f"wrote {args.out} ({len(scrape)} scrape configs)", file=sys.stderr)
    return 0


# ---------------------------------------------------------------------------------------
# sd: the kubernetes SD's targets over HTTP SD (for a Prometheus built without it)
# ---------------------------------------------------------------------------------------
#
# Debian's prometheus is built without the kubernetes SD ("Kubernetes support has been
# completely removed", /usr/share/doc/prometheus/NEWS.Debian.gz): `kubernetes_sd_configs`
# is an unknown field to it. `sd` lists the objects from the API server and serves the
# targets the kubernetes SD of Prometheus 2.42 makes of them, with the same `__meta_*`
# labels (discovery/kubernetes/pod.go and endpoints.go), so the relabel_configs above
# apply unchanged.


class Kube:
    """GETs on the API server with the admin's client certificate."""

    def __init__(self, server, ca, cert, key):
        self.server = server.rstrip("/")
        self.ctx = None
        if self.server.startswith("https:"):
            self.ctx = ssl.create_default_context(cafile=ca)
            self.ctx.load_cert_chain(cert, key)

    def items(self, resource, namespace=None):
        where = f"/namespaces/{urllib.parse.quote(namespace)}" if namespace else ""
        url = f"{self.server}/api/v1{where}/{resource}"
        with urllib.request.urlopen(url, context=self.ctx, timeout=10) as r:
            return json.load(r).get("items") or []


def meta_labels(prefix, obj, kinds=("label", "annotation")):
    """`<prefix>_label_<l>`, `_labelpresent_`, `_annotation_`, `_annotationpresent_`."""
    out = {}
    for kind in kinds:
        for k, v in (obj.get("metadata", {}).get(kind + "s") or {}).items():
            n = sanitize(k)
            out[f"{prefix}_{kind}_{n}"] = v
            out[f"{prefix}_{kind}present_{n}"] = "true"
    return out


def pod_labels(pod):
    """discovery/kubernetes/pod.go podLabels."""
    md, st = pod["metadata"], pod.get("status") or {}
    ready = next((c["status"].lower() for c in st.get("conditions") or [] if c.get("type") == "Ready"), "unknown")
    ls = {
        "__meta_kubernetes_pod_name": md["name"],
        "__meta_kubernetes_pod_ip": st.get("podIP", ""),
        "__meta_kubernetes_pod_ready": ready,
        "__meta_kubernetes_pod_phase": st.get("phase", ""),
        "__meta_kubernetes_pod_node_name": (pod.get("spec") or {}).get("nodeName", ""),
        "__meta_kubernetes_pod_host_ip": st.get("hostIP", ""),
        "__meta_kubernetes_pod_uid": md.get("uid", ""),
    }
    owner = next((o for o in md.get("ownerReferences") or [] if o.get("controller")), None)
    if owner:
        if owner.get("kind"):
            ls["__meta_kubernetes_pod_controller_kind"] = owner["kind"]
        if owner.get("name"):
            ls["__meta_kubernetes_pod_controller_name"] = owner["name"]
    ls.update(meta_labels("__meta_kubernetes_pod", pod))
    return ls


def join_host_port(ip, port):
    return f"[{ip}]:{port}" if ":" in ip else f"{ip}:{port}"


def pod_targets(pod):
    """discovery/kubernetes/pod.go buildPod: a target per container port (per container
    without ports), none before the pod has an IP."""
    ip = (pod.get("status") or {}).get("podIP")
    if not ip:
        return []
    group = pod_labels(pod)
    group["__meta_kubernetes_namespace"] = pod["metadata"]["namespace"]
    spec, status = pod.get("spec") or {}, pod.get("status") or {}
    containers = [(c, False) for c in spec.get("containers") or []]
    containers += [(c, True) for c in spec.get("initContainers") or []]
    out = []
    for c, init in containers:
        statuses = status.get("initContainerStatuses" if init else "containerStatuses") or []
        base = {
            "__meta_kubernetes_pod_container_name": c["name"],
            "__meta_kubernetes_pod_container_id": next(
                (cs.get("containerID", "") for cs in statuses if cs.get("name") == c["name"]), ""
            ),
            "__meta_kubernetes_pod_container_image": c.get("image", ""),
            "__meta_kubernetes_pod_container_init": "true" if init else "false",
        }
        if not c.get("ports"):
            out.append((ip, {**group, **base}))
            continue
        for p in c["ports"]:
            port = str(p["containerPort"])
            out.append(
                (
                    join_host_port(ip, port),
                    {
                        **group,
                        **base,
                        "__meta_kubernetes_pod_container_port_number": port,
                        "__meta_kubernetes_pod_container_port_name": p.get("name", ""),
                        "__meta_kubernetes_pod_container_port_protocol": p.get("protocol", "TCP"),
                    },
                )
            )
    return out


def endpoints_targets(eps, services, pods):
    """discovery/kubernetes/endpoints.go buildEndpoints: a target per address and port
    (not-ready addresses too, `_ready` false), with the Service's labels and, for an
    address that is a pod, the pod's and the matching container port's; then the pods'
    container ports that no endpoint port covers."""
    ns, name = eps["metadata"]["namespace"], eps["metadata"]["name"]
    group = {"__meta_kubernetes_namespace": ns, "__meta_kubernetes_endpoints_name": name}
    group.update(meta_labels("__meta_kubernetes_endpoints", eps, kinds=("label",)))
    svc = services.get((ns, name))
    if svc:
        group["__meta_kubernetes_service_name"] = name
        group.update(meta_labels("__meta_kubernetes_service", svc))
    out, seen = [], {}  # seen: pod name -> (pod, endpoint ports)

    def add(addr, port, ready):
        t = {
            "__meta_kubernetes_endpoint_port_name": port.get("name", ""),
            "__meta_kubernetes_endpoint_port_protocol": port.get("protocol", "TCP"),
            "__meta_kubernetes_endpoint_ready": ready,
        }
        ref = addr.get("targetRef")
        if ref:
            t["__meta_kubernetes_endpoint_address_target_kind"] = ref.get("kind", "")
            t["__meta_kubernetes_endpoint_address_target_name"] = ref.get("name", "")
        if addr.get("nodeName"):
            t["__meta_kubernetes_endpoint_node_name"] = addr["nodeName"]
        if addr.get("hostname"):
            t["__meta_kubernetes_endpoint_hostname"] = addr["hostname"]
        target = join_host_port(addr["ip"], port["port"])
        pod = pods.get((ref.get("namespace") or ns, ref["name"])) if ref and ref.get("kind") == "Pod" else None
        if pod is None:
            out.append((target, {**group, **t}))
            return
        seen.setdefault(pod["metadata"]["name"], (pod, []))[1].append(port["port"])
        t.update(pod_labels(pod))
        for c in (pod.get("spec") or {}).get("containers") or []:
            cp = next((cp for cp in c.get("ports") or [] if cp["containerPort"] == port["port"]), None)
            if cp:
                t.update(
                    {
                        "__meta_kubernetes_pod_container_name": c["name"],
                        "__meta_kubernetes_pod_container_image": c.get("image", ""),
                        "__meta_kubernetes_pod_container_port_name": cp.get("name", ""),
                        "__meta_kubernetes_pod_container_port_number": str(port["port"]),
                        "__meta_kubernetes_pod_container_port_protocol": port.get("protocol", "TCP"),
                    }
                )
                break
        out.append((target, {**group, **t}))

    for ss in eps.get("subsets") or []:
        for port in ss.get("ports") or []:
            for addr in ss.get("addresses") or []:
                add(addr, port, "true")
            for addr in ss.get("notReadyAddresses") or []:
                add(addr, port, "false")
    for pod, ports in seen.values():
        for c in (pod.get("spec") or {}).get("containers") or []:
            for cp in c.get("ports") or []:
                if cp["containerPort"] in ports:
                    continue
                t = {
                    "__meta_kubernetes_pod_container_name": c["name"],
                    "__meta_kubernetes_pod_container_image": c.get("image", ""),
                    "__meta_kubernetes_pod_container_port_name": cp.get("name", ""),
                    "__meta_kubernetes_pod_container_port_number": str(cp["containerPort"]),
                    "__meta_kubernetes_pod_container_port_protocol": cp.get("protocol", "TCP"),
                }
                t.update(pod_labels(pod))
                ip = (pod.get("status") or {}).get("podIP", "")
                out.append((join_host_port(ip, cp["containerPort"]), {**group, **t}))
    return out


def discover(kube, role, namespaces):
    """The targets of one kubernetes SD config: [(address, meta labels)]."""
    scopes = namespaces or [None]
    if role == "pod":
        return [t for ns in scopes for p in kube.items("pods", ns) for t in pod_targets(p)]
    if role == "endpoints":
        out = []
        for ns in scopes:
            services = {(s["metadata"]["namespace"], s["metadata"]["name"]): s for s in kube.items("services", ns)}
            pods = {(p["metadata"]["namespace"], p["metadata"]["name"]): p for p in kube.items("pods", ns)}
            for eps in kube.items("endpoints", ns):
                out += endpoints_targets(eps, services, pods)
        return out
    raise Bad(f"role {role!r}: only pod and endpoints are served")


def cmd_sd(args):
    """Serve GET /targets?role=pod|endpoints[&namespace=NS...] as HTTP SD target groups."""
    if args.api_server.startswith("https:") and not (args.ca and args.cert and args.key):
        raise Bad("an https API server needs --ca, --cert and --key")
    kube = Kube(args.api_server, args.ca, args.cert, args.key)

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self):
            url = urllib.parse.urlsplit(self.path)
            q = urllib.parse.parse_qs(url.query)
            if url.path != "/targets" or q.get("role", [""])[0] not in ("pod", "endpoints"):
                self.send_error(404, "GET /targets?role=pod|endpoints[&namespace=NS]")
                return
            try:
                targets = discover(kube, q["role"][0], q.get("namespace", []))
            except (OSError, urllib.error.URLError, ValueError, KeyError) as e:
                # Prometheus keeps the last good targets when a refresh fails.
                self.send_error(502, f"API server: {e}")
                return
            body = json.dumps([{"targets": [a], "labels": l} for a, l in targets]).encode()
            self.send_response(200)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, fmt, *a):
            if args.verbose:
                sys.stderr.write("sd: " + fmt % a + "\n")

    host, _, port = args.listen.rpartition(":")
    server = http.server.ThreadingHTTPServer((host.strip("[]") or "127.0.0.1", int(port)), Handler)
    print(f"sd: serving kubernetes SD targets from {args.api_server} on http://{args.listen}/targets", file=sys.stderr)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    return 0


# ---------------------------------------------------------------------------------------
# Prometheus' HTTP API and the dashboard's queries
# ---------------------------------------------------------------------------------------


def api(prometheus, path, params, timeout=15):
    """GET an API path; the `data` of a successful answer."""
    url = prometheus.rstrip("/") + path + "?" + urllib.parse.urlencode(params)
    try:
        with urllib.request.urlopen(url, timeout=timeout) as r:
            body = json.load(r)
    except urllib.error.HTTPError as e:
        try:
            body = json.load(e)
        except ValueError:
            raise RuntimeError(f"HTTP {e.code} from {path}") from None
    except (urllib.error.URLError, OSError, ValueError) as e:
        raise RuntimeError(f"{url}: {e}") from None
    if body.get("status") != "success":
        raise RuntimeError(f"{body.get('errorType', 'error')}: {body.get('error', body)}")
    return body["data"]


def instant(prometheus, query, at=None):
    params = {"query": query}
    if at is not None:
        params["time"] = f"{at:.3f}"
    data = api(prometheus, "/api/v1/query", params)
    if data["resultType"] == "scalar":
        return [{"metric": {}, "value": data["result"]}]
    return data["result"]


def panels(dashboard):
    """Every panel, those in rows (collapsed rows keep theirs in `panels`) included."""

    def walk(ps):
        for p in ps or []:
            yield p
            yield from walk(p.get("panels"))

    yield from walk(dashboard.get("panels"))
    for row in dashboard.get("rows") or []:  # the old (pre-5.0) layout
        yield from walk(row.get("panels"))


def queries(dashboard):
    """(panel title, expr) of every target with an expression, in dashboard order."""
    out = []
    for p in panels(dashboard):
        for t in p.get("targets") or []:
            if t.get("expr"):
                out.append((p.get("title") or f"panel {p.get('id')}", t["expr"]))
    return out


def quote_meta(s):
    """Go's regexp.QuoteMeta: the RE2 metacharacters escaped with a backslash."""
    return re.sub(r"([\\.+*?()|\[\]{}^$])", r"\\\1", str(s))


def promql_regex_literal(value):
    """`value` matched literally by `=~"..."`: RE2-escaped as Grafana escapes a
    multi-value variable, then escaped for the PromQL string it sits in."""
    return quote_meta(value).replace("\\", "\\\\")


def substitute(expr, variables):
    """Grafana's `$name`, `${name}`, `${name:format}` and `[[name]]` forms replaced;
    a variable left over is an error (the query would not be the panel's)."""

    def one(m):
        name = m.group(1) or m.group(2) or m.group(3)
        if name not in variables:
            raise Bad(f"dashboard variable ${name} has no value (give it with --var {name}=VALUE): {expr}")
        return variables[name]

    return re.sub(r"\$\{(\w+)(?::\w+)?\}|\[\[(\w+)\]\]|\$(\w+)", one, expr)


def dashboard_queries(args):
    try:
        with open(args.dashboard) as f:
            dashboard = json.load(f)
    except (OSError, ValueError) as e:
        raise Bad(f"{args.dashboard}: {e}")
    if "/" not in args.renderjob:
        raise Bad(f"--renderjob {args.renderjob!r}: expected NAMESPACE/NAME")
    variables = {"__rate_interval": "1m", "__interval": "15s", "__range": "1h"}
    for v in args.var or []:
        k, sep, val = v.partition("=")
        if not sep:
            raise Bad(f"--var {v!r}: expected NAME=VALUE")
        variables[k] = val
    variables["renderjob"] = promql_regex_literal(args.renderjob)
    qs = [(title, expr, substitute(expr, variables)) for title, expr in queries(dashboard)]
    if not qs:
        raise Bad(f"{args.dashboard}: no panel has a query")
    return qs


def show(v):
    try:
        x = float(v)
    except ValueError:
        return v
    return f"{x:.6g}"


# Target labels every series of a job has: left out of the table.
COMMON_LABELS = {"__name__", "renderjob", "role", "job", "namespace", "container", "endpoint", "instance"}


def series_text(result, limit=4):
    def labels(s):
        l = {k: v for k, v in s["metric"].items() if k not in COMMON_LABELS}
        return "{" + ",".join(f"{k}={v}" for k, v in sorted(l.items())) + "}" if l else ""

    parts = [labels(s) + show(s["value"][1]) for s in result[:limit]]
    if len(result) > limit:
        parts.append(f"... ({len(result) - limit} more)")
    return " ".join(parts)


def table(rows, headers):
    widths = [max(len(str(r[i])) for r in rows + [headers]) for i in range(len(headers))]
    widths[1] = min(widths[1], 100)  # the expressions: long ones spill over
    line = lambda r: "  ".join(str(c).ljust(w) for c, w in zip(r, widths)).rstrip()
    print(line(headers))
    print(line(["-" * w for w in widths]))
    for r in rows:
        print(line(r))


def cmd_check(args):
    """Every panel query answers at least one series for the job, within --wait seconds
    (a `rate(...[1m])` needs two scrapes of the job's targets first)."""
    qs = dashboard_queries(args)
    deadline = time.time() + args.wait

    def good(q, result):
        if not result:
            return False
        if args.rates_nonzero and "rate(" in q:
            return any(float(s["value"][1]) > 0 for s in result)
        return True

    answers = {}  # query -> result
    errors = {}
    while True:
        for _, _, q in qs:
            if good(q, answers.get(q)):
                continue
            try:
                answers[q] = instant(args.prometheus, q)
                errors.pop(q, None)
            except RuntimeError as e:
                errors[q] = str(e)
        if all(good(q, answers.get(q)) for _, _, q in qs) or time.time() >= deadline:
            break
        time.sleep(2)
    rows, failed = [], []
    for title, expr, q in qs:
        r = answers.get(q) or []
        rows.append([title, expr, len(r), series_text(r) if r else errors.get(q, "(empty)")])
        if not good(q, r):
            why = errors.get(q) or ("no series" if not r else "every rate is 0")
            failed.append(f"{title}: {expr} ({why})")
    print(f"renderjob {args.renderjob}: {len(qs)} panel queries")
    table(rows, ["panel", "expr", "series", "value(s)"])
    wanted = "a series" + (" (rates above 0)" if args.rates_nonzero else "")
    if failed:
        print(f"\nFAIL: {len(failed)} of {len(qs)} queries did not answer {wanted} within {args.wait:g}s:")
        for f in failed:
            print(f"  {f}")
        return 1
    print(f"\nOK: every query answered {wanted} for {args.renderjob}")
    return 0


# ---------------------------------------------------------------------------------------
# agree: the throughput panels against the job's own totals
# ---------------------------------------------------------------------------------------

FIGURES = [
    # (metric in the panel's expr, what, key of the Rendered note, argument)
    ("rayfarm_paths_completed_total", "paths", "paths", "paths"),
    ("rayfarm_bytes_sent_total", "bytes sent", "bytesSent", "bytes_sent"),
    ("rayfarm_bytes_received_total", "bytes received", "bytesReceived", "bytes_received"),
]


def parse_note(note):
    """`paths=1 seconds=2.5 bytesSent=3 ...` as a dict."""
    return dict(kv.split("=", 1) for kv in note.split() if "=" in kv)


def integrate(prometheus, query, start, end, step):
    """∫ query dt from start to end: the range query's points summed times the step
    (a Riemann sum; a step no longer than the scrape interval follows the panel)."""
    data = api(prometheus, "/api/v1/query_range", {"query": query, "start": start, "end": end, "step": step})
    points = [float(v) for s in data["result"] for _, v in s["values"]]
    return step * sum(v for v in points if math.isfinite(v)), len(data["result"])


def first_values(prometheus, selector, start, end, step):
    """Σ over the selector's series of each one's first sample in [start, end]: what a
    counter created at zero had counted before Prometheus first scraped it, which no
    rate() over it can show (a worker that starts sending before it is discovered)."""
    data = api(prometheus, "/api/v1/query_range", {"query": selector, "start": start, "end": end, "step": step})
    total = 0.0
    for s in data["result"]:
        vs = [float(v) for _, v in s["values"] if math.isfinite(float(v))]
        if vs:
            total += vs[0]
    return total


def scalar(prometheus, query, at):
    r = instant(prometheus, query, at)
    return sum(float(s["value"][1]) for s in r) if r else None


def cmd_agree(args):
    """The paths/s and bytes/s panels against the job's own totals.

    The panels show `sum(rate(counter[1m]))`: an instantaneous rate, which at any one
    moment says nothing checkable about a job (it depends on when one looks, and the
    job's rate varies over its phases). Its integral over time does not: for a counter
    c(t) that is flat before the job and after it, ∫ (c(t) - c(t-w))/w dt over all t is
    exactly the counter's total increase, whatever the window w. `rate` estimates
    (c(t) - c(t-w))/w from the samples in the window, extrapolating to its edges, so the
    integral of the panel itself, from the job's start to 75 s after its end (the last
    windows of 1 m holding the final samples, plus a scrape's slack), is the job's total
    paths (bytes) as the dashboard shows them. That is compared with the job's own
    figures: those the orchestrator summed and the operator reported in the RenderJob's
    `Rendered` event.

    Pass/fail is on the panel's integral. Printed beside it, for a diagnosis:
    `increase()` of the raw counters over the whole range (rate's estimator applied once
    to all of it), and the sum of each series' largest value (what Prometheus last
    scraped: the counters start at 0). Two biases remain, each of the order of a scrape
    interval of the job's work, so a short interval and a job of a minute or more keep
    them to a few percent:

    - rate() extrapolates at a series' edges. The counters are created at zero, so a
      series' start does not extrapolate past its first sample; but every window holding
      the last sample extrapolates half an interval past it: the integral comes out high
      by about half an interval of work.
    - What was never seen: increments before a target's first scrape (a worker that
      starts work before Prometheus has found it) and after its last scrape before it
      went away (the orchestrator's series end with the job, a worker's with its
      process). A worker counts a batch of bags when it is acknowledged, so one whose
      batches are long (one treelet: every path stays in the worker) can lose a large
      last step. "last scraped" below the job's own figure shows the latter;
      `increase()` well below "last scraped" the former.

    The first of those is measured: each series' first sample is what its counter held
    when Prometheus first saw it ("before first scrape"). A panel short of the job's
    figure by more than the tolerance still agrees when that shortfall is within what
    was counted before the first scrapes (the profiling pass sends hard from its first
    second: one run lost 13 % of the bytes sent that way). A panel above the job's
    figure by more than the tolerance, or short of it by more than was unseen, fails.

    Prometheus must hold no older series of the same renderjob label in the range (a
    job of the same name run before, within 75 s of START).
    """
    own = {}
    note = parse_note(args.rendered_note) if args.rendered_note else {}
    for metric, what, key, arg in FIGURES:
        v = getattr(args, arg)
        if v is None and key in note:
            v = float(note[key])
        if v is None:
            raise Bad(f"the job's {what}: give --{arg.replace('_', '-')} or --rendered-note")
        own[metric] = float(v)
    if args.end < args.start:
        raise Bad(f"--end {args.end} is before --start {args.start}")
    # The last scrapes of the job's targets must be in before the range is read.
    wait = args.end + args.settle - time.time()
    if wait > 0:
        print(f"waiting {wait:.0f}s for the last scrapes", file=sys.stderr)
        time.sleep(wait)
    end = args.end + 75
    step = args.step
    qs = dashboard_queries(args)
    rows, bad = [], []
    for metric, what, _, _ in FIGURES:
        exprs = {}  # query -> (titles, expr): panels with the same query are one figure
        for title, expr, q in qs:
            if re.search(rf"\b{metric}\b", q):
                exprs.setdefault(q, ([], expr))[0].append(title)
        exprs = [(", ".join(titles), expr, q) for q, (titles, expr) in exprs.items()]
        if not exprs:
            bad.append(f"no panel query counts {metric}")
            continue
        for title, expr, q in exprs:
            try:
                panel, n = integrate(args.prometheus, q, args.start, end, step)
                # The raw counters of the same selector, over the whole range.
                sel = re.search(rf"{metric}(\{{[^}}]*\}})?", q).group(0)
                span = f"{int(math.ceil(end - args.start))}s"
                inc = scalar(args.prometheus, f"sum(increase({sel}[{span}]))", end)
                last = scalar(args.prometheus, f"sum(max_over_time({sel}[{span}]))", end)
                unseen = first_values(args.prometheus, sel, args.start, end, step)
            except RuntimeError as e:
                bad.append(f"{title}: {q}: {e}")
                continue
            mine = own[metric]
            ratio = panel / mine if mine else (math.inf if panel else 1.0)
            # Within the tolerance, or short of it by no more than was counted before the
            # series were first scraped.
            low = 1 - args.tolerance - (unseen / mine if mine else 0.0)
            ok = n > 0 and mine > 0 and low <= ratio <= 1 + args.tolerance
            rows.append(
                [
                    f"{title}: {what}",
                    f"{mine:.0f}",
                    f"{panel:.0f}",
                    f"{ratio:.3f}",
                    "-" if inc is None else f"{inc:.0f} ({inc / mine:.3f})" if mine else f"{inc:.0f}",
                    "-" if last is None else f"{last:.0f} ({last / mine:.3f})" if mine else f"{last:.0f}",
                    f"{unseen:.0f} ({unseen / mine:.3f})" if mine else f"{unseen:.0f}",
                    "ok" if ok else "FAIL",
                ]
            )
            if not ok:
                why = "no series" if n == 0 else "the job reported 0" if not mine else f"ratio {ratio:.3f}"
                if n > 0 and mine > 0 and ratio < 1:
                    why += f", below {low:.3f}: the tolerance less {unseen:.0f} counted before the first scrapes"
                bad.append(f"{title}: {what}: panel {panel:.0f} vs the job's {mine:.0f} ({why}): {expr}")
    print(
        f"renderjob {args.renderjob}: panels integrated over [{args.start:.0f}, {end:.0f}] "
        f"step {step:g}s, tolerance {args.tolerance:.0%}"
    )
    if rows:
        table(
            rows,
            ["panel", "job's own", "∫ panel dt", "ratio", "increase() (ratio)", "last scraped (ratio)",
             "before first scrape (ratio)", ""],
        )
    if bad:
        print("\nFAIL:")
        for b in bad:
            print(f"  {b}")
        return 1
    print(f"\nOK: the panels agree with the job's own totals within {args.tolerance:.0%}")
    return 0


# ---------------------------------------------------------------------------------------


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)

    def api_args(p, required):
        p.add_argument("--api-server", required=required, help="e.g. https://127.0.0.1:6443")
        p.add_argument("--ca", help="CA certificate of the API server")
        p.add_argument("--cert", help="client certificate")
        p.add_argument("--key", help="client key")

    c = sub.add_parser("config", help="prometheus.yml from the chart's PodMonitor/ServiceMonitor")
    c.add_argument("--chart-manifests", required=True, help="output of helm template (multi-document YAML)")
    c.add_argument("--out", required=True, help="prometheus.yml to write")
    c.add_argument(
        "--sd",
        choices=["kubernetes", "http"],
        default="kubernetes",
        help="kubernetes_sd_configs against --api-server, or http_sd_configs from `promcheck.py sd` "
        "at --sd-url (Debian's prometheus has no kubernetes SD) [kubernetes]",
    )
    c.add_argument("--sd-url", default="http://127.0.0.1:9099", help="the sd bridge, with --sd http")
    c.add_argument("--sd-refresh", default="5s", help="HTTP SD refresh interval, with --sd http [5s]")
    c.add_argument(
        "--scrape-interval",
        default="5s",
        help="global scrape and evaluation interval (an endpoint's `interval` wins) [5s]",
    )
    api_args(c, required=False)
    c.set_defaults(run=cmd_config)

    d = sub.add_parser("sd", help="serve the kubernetes SD's targets over HTTP SD (for --sd http)")
    api_args(d, required=True)
    d.add_argument("--listen", default="127.0.0.1:9099", help="address to serve on [127.0.0.1:9099]")
    d.add_argument("--verbose", action="store_true", help="log every request")
    d.set_defaults(run=cmd_sd)

    def dashboard_args(p):
        p.add_argument("--prometheus", required=True, help="e.g. http://127.0.0.1:9090")
        p.add_argument("--dashboard", required=True, help="Grafana dashboard JSON")
        p.add_argument("--renderjob", required=True, help="NAMESPACE/NAME: the value of $renderjob")
        p.add_argument(
            "--var",
            action="append",
            metavar="NAME=VALUE",
            help="another dashboard variable (defaults: __rate_interval=1m, __interval=15s, __range=1h)",
        )

    k = sub.add_parser("check", help="every panel query answers a series for the job")
    dashboard_args(k)
    k.add_argument("--wait", type=float, default=90, help="seconds to wait for every query [90]")
    k.add_argument(
        "--rates-nonzero",
        action="store_true",
        help="also wait until every rate(...) query has a series above 0 (the job is seen working)",
    )
    k.set_defaults(run=cmd_check)

    a = sub.add_parser("agree", help="the paths/s and bytes/s panels integrate to the job's totals")
    dashboard_args(a)
    a.add_argument("--start", type=float, required=True, help="the job's start (unix seconds)")
    a.add_argument("--end", type=float, required=True, help="the job's end (unix seconds)")
    a.add_argument("--rendered-note", help="the note of the RenderJob's Rendered event (paths=... bytesSent=...)")
    a.add_argument("--paths", type=float, help="the job's paths (instead of the note's)")
    a.add_argument("--bytes-sent", type=float, help="the job's bytes sent (instead of the note's)")
    a.add_argument("--bytes-received", type=float, help="the job's bytes received (instead of the note's)")
    a.add_argument("--tolerance", type=float, default=0.10, help="relative tolerance [0.10]")
    a.add_argument("--step", type=float, default=5, help="range query step in seconds [5]")
    a.add_argument(
        "--settle",
        type=float,
        default=20,
        help="first wait until END + this many seconds, for the last scrapes [20]",
    )
    a.set_defaults(run=cmd_agree)

    args = ap.parse_args(argv)
    try:
        return args.run(args)
    except Bad as e:
        print(f"promcheck {args.cmd}: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
