#!/usr/bin/env bash
# A real Kubernetes control plane on this machine's loopback, from the components that
# e2e/cluster/ pins and builds (no Docker, no download but the Go module proxy):
# etcd, kube-apiserver (TLS, Node+RBAC authorization, service-account issuer and keys,
# the default admission plugins plus NodeRestriction and
# OwnerReferencesPermissionEnforcement, an audit log),
# kube-controller-manager (every default controller: garbage collector, namespace,
# Deployment, ReplicaSet, StatefulSet, service-account and token controllers) and
# kube-scheduler. Without --node, pods are created and stay Pending; with it, a node
# runs them (e2e/cluster/node.sh: containerd, runc, CNI, kubelet, kube-proxy, CoreDNS),
# with the locally built images imported, the in-cluster S3 server and the chart
# installed.
#
#   bash e2e/cluster.sh up [--node] # build what is missing (cached), start, wait until ready;
#                                   # with --node on a running node cluster: reuse it,
#                                   # re-import changed images, upgrade the chart
#   bash e2e/cluster.sh env    # print export lines: KUBECONFIG, PATH (kubectl, helm), and
#                              # with a node the in-cluster S3 (AWS_*) and RAYFARM_E2E_*
#   bash e2e/cluster.sh down   # stop every process it started; nothing is left behind
#   bash e2e/cluster.sh status # which components run
#
# Everything the control plane writes goes to e2e/out/cluster/ (certificates,
# kubeconfigs, etcd's data, logs, the audit log); the node's state goes to
# /var/lib/rayfarm-e2e (RAYFARM_E2E_NODE_ROOT); `up` after `down` starts from an empty
# etcd. Ports: RAYFARM_E2E_APISERVER_PORT (default 6443), RAYFARM_E2E_ETCD_PORT (2379;
# the peer port is the next one), on loopback only, except that with --node the
# apiserver listens on every address (pods reach it at the machine's address) and the
# kubelet on the machine's address (10250). Without --node it works as any user that
# may bind the ports; the node needs root.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
out="$here/out/cluster"
pki="$out/pki"
logs="$out/logs"
run="$out/run"
api_port=${RAYFARM_E2E_APISERVER_PORT:-6443}
etcd_port=${RAYFARM_E2E_ETCD_PORT:-2379}
etcd_peer=$((etcd_port + 1))
server="https://127.0.0.1:$api_port"
components=(etcd kube-apiserver kube-controller-manager kube-scheduler)
# shellcheck source=e2e/cluster/node.sh
. "$here/cluster/node.sh"

die() { echo "cluster.sh: $*" >&2; exit 1; }

bin_dir() { bash "$here/cluster/build.sh"; }

# A key and a certificate signed by the cluster CA: name, subject, [SANs].
cert() {
    local name=$1 subj=$2 san=${3:-}
    openssl genrsa -out "$pki/$name.key" 2048 2>/dev/null
    openssl req -new -key "$pki/$name.key" -subj "$subj" -out "$pki/$name.csr" 2>/dev/null
    local ext="$pki/$name.ext"
    {
        echo "basicConstraints=CA:FALSE"
        echo "keyUsage=critical,digitalSignature,keyEncipherment"
        if [ -n "$san" ]; then
            echo "extendedKeyUsage=serverAuth,clientAuth"
            echo "subjectAltName=$san"
        else
            echo "extendedKeyUsage=clientAuth"
        fi
    } >"$ext"
    openssl x509 -req -in "$pki/$name.csr" -CA "$pki/ca.crt" -CAkey "$pki/ca.key" \
        -CAcreateserial -days 365 -sha256 -extfile "$ext" -out "$pki/$name.crt" 2>/dev/null
    rm -f "$pki/$name.csr" "$ext"
}

# A kubeconfig that authenticates with a client certificate: file, cert name.
kubeconfig() {
    local file=$1 name=$2
    cat >"$file" <<EOF
apiVersion: v1
kind: Config
clusters:
- name: rayfarm-e2e
  cluster:
    server: $server
    certificate-authority: $pki/ca.crt
users:
- name: $name
  user:
    client-certificate: $pki/$name.crt
    client-key: $pki/$name.key
contexts:
- name: rayfarm-e2e
  context:
    cluster: rayfarm-e2e
    user: $name
current-context: rayfarm-e2e
EOF
}

make_pki() {
    local extra_ip=${1:+,IP:$1}
    rm -rf "$pki"
    mkdir -p "$pki"
    openssl genrsa -out "$pki/ca.key" 2048 2>/dev/null
    openssl req -x509 -new -key "$pki/ca.key" -subj "/CN=rayfarm-e2e-ca" -days 365 \
        -sha256 -out "$pki/ca.crt" 2>/dev/null
    # 10.0.0.1: the first address of the service range (the `kubernetes` Service).
    cert apiserver "/CN=kube-apiserver" \
        "IP:127.0.0.1,IP:10.0.0.1$extra_ip,DNS:localhost,DNS:kubernetes,DNS:kubernetes.default,DNS:kubernetes.default.svc,DNS:kubernetes.default.svc.cluster.local"
    cert admin "/O=system:masters/CN=rayfarm-e2e-admin"
    cert controller-manager "/CN=system:kube-controller-manager"
    cert scheduler "/CN=system:kube-scheduler"
    cert apiserver-kubelet-client "/O=kubeadm:cluster-admins/CN=kube-apiserver-kubelet-client"
    # The aggregation layer's client (and the CA the components trust for its headers).
    cert front-proxy-client "/CN=front-proxy-client"
    # Serving certificates of the controller-manager and the scheduler.
    cert controller-manager-serving "/CN=kube-controller-manager" "IP:127.0.0.1,DNS:localhost"
    cert scheduler-serving "/CN=kube-scheduler" "IP:127.0.0.1,DNS:localhost"
    # The service-account token signing key pair.
    openssl genrsa -out "$pki/sa.key" 2048 2>/dev/null
    openssl rsa -in "$pki/sa.key" -pubout -out "$pki/sa.pub" 2>/dev/null
    kubeconfig "$out/admin.kubeconfig" admin
    kubeconfig "$out/controller-manager.kubeconfig" controller-manager
    kubeconfig "$out/scheduler.kubeconfig" scheduler
}

# Start one component in the background: name, program, arguments.
start() {
    local name=$1; shift
    setsid "$@" >"$logs/$name.log" 2>&1 </dev/null &
    echo $! >"$run/$name.pid"
}

alive() { [ -f "$run/$1.pid" ] && kill -0 "$(cat "$run/$1.pid")" 2>/dev/null; }

# Wait for an https health URL (with the admin certificate) or a process death.
wait_ok() {
    local name=$1 url=$2 secs=$3
    local t=0
    while [ $t -lt $((secs * 5)) ]; do
        if ! alive "$name"; then
            echo "cluster.sh: $name exited; the end of its log ($logs/$name.log):" >&2
            tail -25 "$logs/$name.log" >&2
            return 1
        fi
        if [ "$(curl -s --max-time 2 --cacert "$pki/ca.crt" --cert "$pki/admin.crt" \
                --key "$pki/admin.key" "$url" 2>/dev/null)" = ok ]; then
            return 0
        fi
        sleep 0.2
        t=$((t + 1))
    done
    echo "cluster.sh: $name did not answer ok at $url within $secs s; its log ($logs/$name.log):" >&2
    tail -25 "$logs/$name.log" >&2
    return 1
}

check_port() {
    if (exec 3<>"/dev/tcp/127.0.0.1/$1") 2>/dev/null; then
        die "port $1 on 127.0.0.1 is in use (another cluster? 'bash e2e/cluster.sh down', or set RAYFARM_E2E_$2)"
    fi
}

up() {
    local node=0 ip=""
    [ "${1:-}" = --node ] && node=1
    if [ $node = 1 ] && [ -f "$run/node" ] && status >/dev/null 2>&1; then
        echo "cluster.sh: reusing the running cluster and node"
        node_addons
        echo "cluster.sh: images and chart up to date"
        return 0
    fi
    for c in "${components[@]}" "${node_components[@]}"; do
        alive "$c" && die "$c is already running (pid $(cat "$run/$c.pid")); 'bash e2e/cluster.sh down' first"
    done
    command -v openssl >/dev/null || die "openssl is needed for the cluster's certificates"
    command -v curl >/dev/null || die "curl is needed to wait for the components"
    check_port "$api_port" APISERVER_PORT
    check_port "$etcd_port" ETCD_PORT
    check_port "$etcd_peer" ETCD_PORT
    check_port 10257 "(controller-manager's 10257)"
    check_port 10259 "(scheduler's 10259)"
    if [ $node = 1 ]; then
        node_prereqs
        ip=$(node_ip)
        check_port 10250 "(kubelet's 10250)"
        [ -e "$node_root" ] && die "$node_root exists (a node left running?): 'bash e2e/cluster.sh down' first"
    fi
    local bin
    bin=$(bin_dir)
    rm -rf "$out"
    mkdir -p "$logs" "$run" "$out/etcd"
    echo "$bin" >"$run/bin"
    make_pki "$ip"
    [ $node = 1 ] && echo node >"$run/node"
    cat >"$out/audit-policy.yaml" <<'EOF'
# Every request of a service account at Metadata level (who, verb, resource, code): the
# e2e tests read the verbs the operator used from it. Others are not logged.
apiVersion: audit.k8s.io/v1
kind: Policy
omitStages: ["RequestReceived"]
rules:
  - level: Metadata
    userGroups: ["system:serviceaccounts"]
  - level: None
EOF
    local t0=$SECONDS
    start etcd "$bin/etcd" --name rayfarm-e2e --data-dir "$out/etcd" \
        --listen-client-urls "http://127.0.0.1:$etcd_port" \
        --advertise-client-urls "http://127.0.0.1:$etcd_port" \
        --listen-peer-urls "http://127.0.0.1:$etcd_peer" \
        --initial-advertise-peer-urls "http://127.0.0.1:$etcd_peer" \
        --initial-cluster "rayfarm-e2e=http://127.0.0.1:$etcd_peer" \
        --listen-metrics-urls "" --log-level warn
    local i=0
    until "$bin/etcdctl" --endpoints "127.0.0.1:$etcd_port" endpoint health >/dev/null 2>&1; do
        alive etcd || { tail -25 "$logs/etcd.log" >&2; die "etcd exited"; }
        i=$((i + 1)); [ $i -lt 150 ] || die "etcd is not healthy after 30 s ($logs/etcd.log)"
        sleep 0.2
    done
    # The endpoint reconciler publishes the advertise address as the `kubernetes`
    # Service's endpoint, which may not be a loopback address: with the apiserver on
    # loopback only, there is no such endpoint to publish; with a node, pods reach it at
    # the machine's address.
    local addr=(--bind-address 127.0.0.1 --advertise-address 127.0.0.1 --endpoint-reconciler-type none)
    [ $node = 1 ] && addr=(--bind-address 0.0.0.0 --advertise-address "$ip")
    start kube-apiserver "$bin/kube-apiserver" \
        --etcd-servers "http://127.0.0.1:$etcd_port" \
        "${addr[@]}" --secure-port "$api_port" \
        --tls-cert-file "$pki/apiserver.crt" --tls-private-key-file "$pki/apiserver.key" \
        --client-ca-file "$pki/ca.crt" \
        --kubelet-client-certificate "$pki/apiserver-kubelet-client.crt" \
        --kubelet-client-key "$pki/apiserver-kubelet-client.key" \
        --kubelet-preferred-address-types InternalIP,Hostname \
        --authorization-mode Node,RBAC \
        --enable-admission-plugins NodeRestriction,OwnerReferencesPermissionEnforcement \
        --service-account-issuer https://kubernetes.default.svc.cluster.local \
        --service-account-key-file "$pki/sa.pub" \
        --service-account-signing-key-file "$pki/sa.key" \
        --api-audiences https://kubernetes.default.svc.cluster.local \
        --requestheader-client-ca-file "$pki/ca.crt" \
        --requestheader-allowed-names front-proxy-client \
        --requestheader-username-headers X-Remote-User \
        --requestheader-group-headers X-Remote-Group \
        --requestheader-extra-headers-prefix X-Remote-Extra- \
        --proxy-client-cert-file "$pki/front-proxy-client.crt" \
        --proxy-client-key-file "$pki/front-proxy-client.key" \
        --service-cluster-ip-range 10.0.0.0/24 \
        --allow-privileged=true \
        --audit-policy-file "$out/audit-policy.yaml" \
        --audit-log-path "$out/audit.log" --audit-log-format json \
        --cert-dir "$pki/apiserver-generated" \
        --profiling=false --v=1
    wait_ok kube-apiserver "$server/readyz" 120
    start kube-controller-manager "$bin/kube-controller-manager" \
        --kubeconfig "$out/controller-manager.kubeconfig" \
        --authentication-kubeconfig "$out/controller-manager.kubeconfig" \
        --authorization-kubeconfig "$out/controller-manager.kubeconfig" \
        --bind-address 127.0.0.1 --secure-port 10257 \
        --tls-cert-file "$pki/controller-manager-serving.crt" \
        --tls-private-key-file "$pki/controller-manager-serving.key" \
        --leader-elect=false --use-service-account-credentials \
        --service-account-private-key-file "$pki/sa.key" --root-ca-file "$pki/ca.crt" \
        --cluster-signing-cert-file "$pki/ca.crt" --cluster-signing-key-file "$pki/ca.key" \
        --controllers '*' --concurrent-gc-syncs 5 --profiling=false --v=1
    start kube-scheduler "$bin/kube-scheduler" \
        --kubeconfig "$out/scheduler.kubeconfig" \
        --authentication-kubeconfig "$out/scheduler.kubeconfig" \
        --authorization-kubeconfig "$out/scheduler.kubeconfig" \
        --bind-address 127.0.0.1 --secure-port 10259 \
        --tls-cert-file "$pki/scheduler-serving.crt" \
        --tls-private-key-file "$pki/scheduler-serving.key" \
        --leader-elect=false --profiling=false --v=1
    wait_ok kube-controller-manager "https://127.0.0.1:10257/healthz" 60
    wait_ok kube-scheduler "https://127.0.0.1:10259/healthz" 60
    # The service-account controller creates each namespace's `default` account; pods
    # (and so the StatefulSets' and Deployments' controllers) need it.
    i=0
    until KUBECONFIG="$out/admin.kubeconfig" "$bin/kubectl" -n default get serviceaccount default >/dev/null 2>&1; do
        i=$((i + 1)); [ $i -lt 150 ] || die "the default ServiceAccount did not appear within 30 s"
        sleep 0.2
    done
    echo "cluster.sh: control plane up in $((SECONDS - t0)) s at $server (kubeconfig $out/admin.kubeconfig)"
    if [ $node = 1 ]; then
        node_up "$bin" "$ip"
        echo "cluster.sh: node $node_name, images, CoreDNS, S3 and the chart up in $((SECONDS - t0)) s"
    fi
}

down() {
    if [ -f "$run/node" ] || [ -e "$node_root" ]; then
        node_down
        rm -f "$run/node"
    fi
    local pids=()
    for c in kube-scheduler kube-controller-manager kube-apiserver etcd; do
        [ -f "$run/$c.pid" ] || continue
        local p
        p=$(cat "$run/$c.pid")
        if kill -0 "$p" 2>/dev/null; then
            kill -TERM -- "-$p" 2>/dev/null || kill -TERM "$p" 2>/dev/null || true
            pids+=("$p")
        fi
    done
    # 5 s for a clean exit, then SIGKILL; then wait until each is gone (reaped).
    local i=0
    for p in "${pids[@]}"; do
        while kill -0 "$p" 2>/dev/null && [ $i -lt 50 ]; do sleep 0.1; i=$((i + 1)); done
        kill -KILL -- "-$p" 2>/dev/null || kill -KILL "$p" 2>/dev/null || true
    done
    for p in "${pids[@]}"; do
        i=0
        while [ -e "/proc/$p" ] && [ $i -lt 100 ]; do sleep 0.1; i=$((i + 1)); done
        [ -e "/proc/$p" ] && echo "cluster.sh: process $p is still there after SIGKILL" >&2
    done
    rm -f "$run"/*.pid
    # Processes of this cluster whose pid file is gone (an interrupted `up`).
    if [ -f "$run/bin" ]; then
        pkill -KILL -f "^$(cat "$run/bin")/" 2>/dev/null || true
    fi
    echo "cluster.sh: down"
}

status() {
    local n=0 all=("${components[@]}")
    [ -f "$run/node" ] && all+=("${node_components[@]}")
    for c in "${all[@]}"; do
        if alive "$c"; then echo "$c running (pid $(cat "$run/$c.pid"))"; n=$((n + 1))
        else echo "$c stopped"; fi
    done
    [ $n -eq ${#all[@]} ]
}

env_lines() {
    [ -f "$run/bin" ] || die "no cluster here; 'bash e2e/cluster.sh up' first"
    echo "export KUBECONFIG=$out/admin.kubeconfig"
    echo "export PATH=$(cat "$run/bin"):\$PATH"
    if [ -f "$run/node" ] && [ -f "$out/s3.env" ]; then
        # shellcheck disable=SC1091
        . "$out/s3.env"
        echo "export AWS_ENDPOINT_URL=http://$s3_ip:9000"
        echo "export AWS_ACCESS_KEY_ID=$S3_KEY"
        echo "export AWS_SECRET_ACCESS_KEY=$S3_SECRET"
        echo "export AWS_REGION=us-east-1"
        echo "export RAYFARM_E2E_NAMESPACE=$e2e_ns"
        echo "export RAYFARM_E2E_S3_SECRET=rayfarm-s3"
    fi
}

case ${1:-} in
    up) shift; up "$@" ;;
    down) down ;;
    env) env_lines ;;
    status) status ;;
    *) echo "usage: bash e2e/cluster.sh up [--node]|down|env|status" >&2; exit 2 ;;
esac
