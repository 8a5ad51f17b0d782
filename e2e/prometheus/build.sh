#!/usr/bin/env bash
# Build the Prometheus server this module pins (go.mod) into a cache outside the
# repository, ${RAYFARM_PROMETHEUS_CACHE:-$HOME/.cache/rayfarm/prometheus}/<pins>/bin,
# once per set of pins and machine; later calls only print the directory.
#
# Why not Debian's `prometheus` package: it is built without Kubernetes service
# discovery ("Kubernetes support has been completely removed", its NEWS.Debian), and the
# e2e run (e2e/local.sh) scrapes the cluster through `kubernetes_sd_configs` as the
# chart's PodMonitor and ServiceMonitor do. Upstream's build tags keep only that one
# discovery (`remove_all_sd,enable_kubernetes_sd`), which leaves out the cloud SDKs. The
# web UI's assets are not embedded (they are built with npm); the HTTP API is all the
# checks use.
#
#   bash e2e/prometheus/build.sh [--timings]   # build if missing, print the bin directory
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
cd "$here"
PV=$(awk '($1 == "github.com/prometheus/prometheus") { print $2; exit } ($1 == "require" && $2 == "github.com/prometheus/prometheus") { print $3; exit }' go.mod)
[ -n "$PV" ] || { echo "build.sh: no github.com/prometheus/prometheus requirement in go.mod" >&2; exit 1; }
pins=$(cat go.mod go.sum | sha256sum | cut -c1-12)
root="${RAYFARM_PROMETHEUS_CACHE:-$HOME/.cache/rayfarm/prometheus}/$PV-$pins"
bin="$root/bin"
if [ -x "$bin/prometheus" ]; then
    echo "$bin"
    exit 0
fi
mkdir -p "$bin" "$root/log"
export CGO_ENABLED=0 GOFLAGS=-mod=readonly
t0=$SECONDS
v=github.com/prometheus/common/version
if ! go build -trimpath -tags remove_all_sd,enable_kubernetes_sd \
    -ldflags "-s -w -X $v.Version=${PV#v} -X $v.Branch=module -X $v.BuildUser=rayfarm-e2e" \
    -o "$bin/prometheus.tmp" github.com/prometheus/prometheus/cmd/prometheus \
    >"$root/log/prometheus.log" 2>&1; then
    echo "build.sh: building prometheus failed (log: $root/log/prometheus.log):" >&2
    tail -20 "$root/log/prometheus.log" >&2
    exit 1
fi
mv "$bin/prometheus.tmp" "$bin/prometheus"
[ "${1:-}" = "--timings" ] && echo "built prometheus $PV in $((SECONDS - t0)) s" >&2
echo "$bin"
