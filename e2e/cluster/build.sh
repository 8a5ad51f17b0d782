#!/usr/bin/env bash
# Build the pinned cluster programs of this module (go.mod) into a cache outside the
# repository, ${RAYFARM_K8S_CACHE:-$HOME/.cache/rayfarm/k8s}/<pins>/bin, where <pins>
# is the Kubernetes version and a hash of go.mod and go.sum: a build happens once per
# set of pins and machine, later calls only print the directory. Everything comes from
# the Go module proxy; nothing is written into the repository.
#
#   bash e2e/cluster/build.sh            # build what is missing, print the bin directory
#   bash e2e/cluster/build.sh --timings  # also print each program's build time
#
# The time of each program is measured by building it alone, in the order below, so a
# later program reuses the packages an earlier one compiled (the Go build cache); the
# first Kubernetes program pays for the shared libraries.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
cd "$here"

KV=$(awk '$1 == "k8s.io/kubernetes" { print $2; exit }' go.mod)
[ -n "$KV" ] || { echo "build.sh: no k8s.io/kubernetes requirement in go.mod" >&2; exit 1; }
minor=$(echo "$KV" | cut -d. -f2)
pins=$(cat go.mod go.sum | sha256sum | cut -c1-12)
root="${RAYFARM_K8S_CACHE:-$HOME/.cache/rayfarm/k8s}/$KV-$pins"
bin="$root/bin"
timings=0
[ "${1:-}" = "--timings" ] && timings=1

programs=(kube-apiserver kube-controller-manager kube-scheduler kubectl kubelet kube-proxy
          etcd etcdctl helm coredns)
missing=()
for p in "${programs[@]}"; do [ -x "$bin/$p" ] || missing+=("$p"); done
if [ ${#missing[@]} -eq 0 ]; then
    echo "$bin"
    exit 0
fi

mkdir -p "$bin" "$root/log"
export CGO_ENABLED=0 GOFLAGS=-mod=readonly
date=$(date -u +%Y-%m-%dT%H:%M:%SZ)
kld="-s -w"
for v in k8s.io/component-base/version k8s.io/client-go/pkg/version; do
    kld="$kld -X $v.gitVersion=$KV -X $v.gitMajor=1 -X $v.gitMinor=$minor -X $v.gitTreeState=clean -X $v.buildDate=$date"
done
etcd_v=$(awk '$1 == "go.etcd.io/etcd/server/v3" { print $2; exit }' go.mod)
helm_v=$(awk '$1 == "helm.sh/helm/v4" { print $2; exit }' go.mod)
coredns_v=$(awk '$1 == "github.com/coredns/coredns" { print $2; exit }' go.mod)

build_one() { # name, then go build arguments
    local name=$1; shift
    local t0=$SECONDS
    if ! go build -trimpath "$@" >"$root/log/$name.log" 2>&1; then
        echo "build.sh: building $name failed (log: $root/log/$name.log):" >&2
        tail -20 "$root/log/$name.log" >&2
        exit 1
    fi
    [ $timings -eq 1 ] && echo "built $name in $((SECONDS - t0)) s" >&2
    return 0
}

for p in "${missing[@]}"; do
    case $p in
        kube-*|kubectl|kubelet)
            build_one "$p" -tags selinux,notest,grpcnotrace -ldflags "$kld" \
                -o "$bin/$p" "k8s.io/kubernetes/cmd/$p" ;;
        etcd)
            build_one etcd -ldflags "-s -w -X go.etcd.io/etcd/api/v3/version.GitSHA=$etcd_v" \
                -o "$bin/etcd" go.etcd.io/etcd/server/v3 ;;
        etcdctl)
            build_one etcdctl -ldflags "-s -w -X go.etcd.io/etcd/api/v3/version.GitSHA=$etcd_v" \
                -o "$bin/etcdctl" go.etcd.io/etcd/etcdctl/v3 ;;
        helm)
            build_one helm -ldflags "-s -w -X helm.sh/helm/v4/internal/version.version=$helm_v -X helm.sh/helm/v4/internal/version.gitTreeState=clean" \
                -o "$bin/helm" helm.sh/helm/v4/cmd/helm ;;
        coredns)
            build_one coredns -ldflags "-s -w -X github.com/coredns/coredns/coremain.GitCommit=$coredns_v" \
                -o "$bin/coredns" github.com/coredns/coredns ;;
    esac
done
echo "$bin"
