# The node of the e2e cluster (sourced by e2e/cluster.sh for `up --node`): containerd
# with runc and the CNI plugins from Debian's packages, the kubelet and kube-proxy of the
# pinned Kubernetes release, and CoreDNS as a Deployment, as kind runs them, but as host
# processes on this machine.
#
# What this sandbox needs, found out on it (see e2e/cluster/README.md):
# * no CAP_SYS_RESOURCE: runc cannot lower oom_score_adj (the pause container asks for
#   -998), so containerd runs with `restrict_oom_score_adj = true`;
# * cgroup v1: the kubelet needs `failCgroupV1: false`, and containerd 1.6 cannot report
#   its cgroup driver, so the kubelet is told `cgroupDriver: cgroupfs` (no systemd);
# * the kubelet would set kernel.panic, kernel.panic_on_oops and vm.overcommit_memory on
#   the shared machine: it runs in its own mount namespace where those /proc/sys files are
#   covered by files that already hold the values it wants, and its root directory is a
#   shared mount so that the volumes it mounts reach containerd;
# * no registry: every image is built locally (e2e/images.sh) and imported.
#
# Everything the node writes lives under $node_root (default /var/lib/rayfarm-e2e, not
# the repository: the kubelet mounts tmpfs volumes there); `down` unmounts and removes it,
# the bridge, the iptables chains of kube-proxy, the kubelet and CNI, and the cgroups.

node_root=${RAYFARM_E2E_NODE_ROOT:-/var/lib/rayfarm-e2e}
node_name=rayfarm-node
pod_cidr=10.244.0.0/24
bridge=rayfarm0
dns_ip=10.0.0.10
s3_ip=10.0.0.20
sock="$node_root/containerd/containerd.sock"
node_components=(containerd kubelet kube-proxy)
e2e_ns=${RAYFARM_E2E_NAMESPACE:-rayfarm}

# The address pods reach this machine at (the apiserver advertises it): the source
# address of the default route.
node_ip() {
    local ip
    ip=$(ip -4 route get 1.1.1.1 2>/dev/null | sed -n 's/.* src \([0-9.]*\).*/\1/p' | head -1)
    [ -n "$ip" ] || die "no IPv4 default route: the node needs an address pods can reach the apiserver at"
    echo "$ip"
}

node_prereqs() {
    local missing=()
    for c in containerd containerd-shim-runc-v2 runc ctr iptables iptables-save iptables-restore \
        conntrack ip unshare gcc strip; do
        command -v "$c" >/dev/null || missing+=("$c")
    done
    for p in bridge host-local loopback portmap; do
        [ -x "/usr/lib/cni/$p" ] || missing+=("/usr/lib/cni/$p")
    done
    [ ${#missing[@]} -eq 0 ] || die "the node needs ${missing[*]} (Debian: apt-get install containerd runc containernetworking-plugins iptables conntrack)"
    [ "$(id -u)" = 0 ] || die "the node must run as root (containerd, the kubelet and kube-proxy)"
}

node_pki() {
    local ip=$1
    cert kubelet "/O=system:nodes/CN=system:node:$node_name"
    cert kubelet-serving "/CN=$node_name" "IP:$ip,IP:127.0.0.1,DNS:$node_name,DNS:localhost"
    cert kube-proxy "/CN=system:kube-proxy"
    kubeconfig "$out/kubelet.kubeconfig" kubelet
    kubeconfig "$out/kube-proxy.kubeconfig" kube-proxy
}

start_containerd() {
    local pause=$1
    mkdir -p "$node_root/containerd" "$node_root/cni/net.d" "$node_root/cni/ipam"
    cat >"$node_root/containerd/config.toml" <<EOF
version = 2
root = "$node_root/containerd/root"
state = "$node_root/containerd/state"
[grpc]
  address = "$sock"
[ttrpc]
  address = "$node_root/containerd/containerd.sock.ttrpc"
[debug]
  address = "$node_root/containerd/debug.sock"
[plugins."io.containerd.internal.v1.opt"]
  path = "$node_root/containerd/opt"
[plugins."io.containerd.grpc.v1.cri"]
  sandbox_image = "$pause"
  # No CAP_SYS_RESOURCE here: runc cannot set the sandbox's oom_score_adj of -998.
  restrict_oom_score_adj = true
  # Unprivileged pods may bind ports below 1024 in their own network namespace.
  enable_unprivileged_ports = true
  enable_unprivileged_icmp = true
  [plugins."io.containerd.grpc.v1.cri".containerd]
    snapshotter = "overlayfs"
    default_runtime_name = "runc"
    [plugins."io.containerd.grpc.v1.cri".containerd.runtimes.runc]
      runtime_type = "io.containerd.runc.v2"
  [plugins."io.containerd.grpc.v1.cri".cni]
    bin_dir = "/usr/lib/cni"
    conf_dir = "$node_root/cni/net.d"
EOF
    # One bridge for the node's pods, the gateway on the host; masquerade out.
    cat >"$node_root/cni/net.d/10-rayfarm.conflist" <<EOF
{
  "cniVersion": "1.0.0",
  "name": "rayfarm-e2e",
  "plugins": [
    {"type": "bridge", "bridge": "$bridge", "isGateway": true, "ipMasq": true, "hairpinMode": true,
     "ipam": {"type": "host-local", "ranges": [[{"subnet": "$pod_cidr"}]],
              "routes": [{"dst": "0.0.0.0/0"}], "dataDir": "$node_root/cni/ipam"}},
    {"type": "portmap", "capabilities": {"portMappings": true}}
  ]
}
EOF
    start containerd containerd --config "$node_root/containerd/config.toml"
    local i=0
    until ctr --address "$sock" version >/dev/null 2>&1; do
        alive containerd || { tail -25 "$logs/containerd.log" >&2; die "containerd exited"; }
        i=$((i + 1)); [ $i -lt 150 ] || die "containerd did not answer within 30 s ($logs/containerd.log)"
        sleep 0.2
    done
}

start_kubelet() {
    local ip=$1 k=$2
    mkdir -p "$node_root/kubelet" "$node_root/kubelet-pki" "$node_root/pod-logs" "$node_root/sysctl"
    cat >"$out/kubelet.yaml" <<EOF
apiVersion: kubelet.config.k8s.io/v1beta1
kind: KubeletConfiguration
# cgroup v1 here (deprecated upstream, still supported by this release when asked).
failCgroupV1: false
# containerd 1.6 does not report its cgroup driver; there is no systemd.
cgroupDriver: cgroupfs
cgroupsPerQOS: true
cgroupRoot: /
failSwapOn: false
containerRuntimeEndpoint: unix://$sock
imageServiceEndpoint: unix://$sock
podLogsDir: $node_root/pod-logs
address: $ip
port: 10250
healthzBindAddress: 127.0.0.1
healthzPort: 10248
readOnlyPort: 0
tlsCertFile: $pki/kubelet-serving.crt
tlsPrivateKeyFile: $pki/kubelet-serving.key
authentication:
  anonymous: {enabled: false}
  webhook: {enabled: true}
  x509: {clientCAFile: $pki/ca.crt}
authorization:
  mode: Webhook
clusterDomain: cluster.local
clusterDNS: [$dns_ip]
resolvConf: /etc/resolv.conf
# The machine's disk is shared and often well filled: evict only when nearly full, and
# never garbage-collect images (they cannot be pulled again: there is no registry).
evictionHard: {"memory.available": "200Mi", "nodefs.available": "1%", "imagefs.available": "1%", "nodefs.inodesFree": "1%"}
imageGCHighThresholdPercent: 100
imageGCLowThresholdPercent: 99
serializeImagePulls: false
EOF
    # The root directory is a shared mount, so that the volumes the kubelet mounts in
    # its own namespace (Secrets, tokens, memory emptyDirs) are seen by containerd.
    mountpoint -q "$node_root/kubelet" || {
        mount --bind "$node_root/kubelet" "$node_root/kubelet"
        mount --make-shared "$node_root/kubelet"
    }
    # The kubelet's "kernel defaults", as files that already hold them: it changes nothing.
    local masks="" kv
    for kv in vm/overcommit_memory=1 vm/panic_on_oom=0 kernel/panic=10 kernel/panic_on_oops=1 \
        kernel/keys/root_maxkeys=1000000 kernel/keys/root_maxbytes=25000000; do
        local f
        f="$node_root/sysctl/$(echo "${kv%=*}" | tr / _)"
        echo "${kv#*=}" >"$f"
        masks+="mount --bind $f /proc/sys/${kv%=*}; "
    done
    start kubelet unshare -m --propagation unchanged sh -c "set -e; $masks exec $k/kubelet \
        --config $out/kubelet.yaml --kubeconfig $out/kubelet.kubeconfig \
        --root-dir $node_root/kubelet --cert-dir $node_root/kubelet-pki \
        --hostname-override $node_name --node-ip $ip --v=1"
}

start_kube_proxy() {
    local k=$1
    cat >"$out/kube-proxy.yaml" <<EOF
apiVersion: kubeproxy.config.k8s.io/v1alpha1
kind: KubeProxyConfiguration
mode: iptables
clusterCIDR: $pod_cidr
hostnameOverride: $node_name
clientConnection:
  kubeconfig: $out/kube-proxy.kubeconfig
bindAddress: 127.0.0.1
healthzBindAddress: 127.0.0.1:10256
metricsBindAddress: 127.0.0.1:10249
iptables:
  # Would set net.ipv4.conf.all.route_localnet on the machine.
  localhostNodePorts: false
# Leave the machine's conntrack table size and timeouts as they are.
conntrack:
  maxPerCore: 0
  tcpEstablishedTimeout: 0s
  tcpCloseWaitTimeout: 0s
EOF
    start kube-proxy "$k/kube-proxy" --config "$out/kube-proxy.yaml" --v=1
}

# CoreDNS as kind runs it: a Deployment in kube-system behind the kube-dns Service at
# the kubelet's clusterDNS address, answering for cluster.local from the API.
apply_coredns() {
    local image=$1
    kctl apply -f - >/dev/null <<EOF
apiVersion: v1
kind: ServiceAccount
metadata: {name: coredns, namespace: kube-system}
---
apiVersion: rbac.authorization.k8s.io/v1
kind: ClusterRole
metadata: {name: "system:coredns"}
rules:
  - apiGroups: [""]
    resources: [endpoints, services, pods, namespaces]
    verbs: [list, watch]
  - apiGroups: [discovery.k8s.io]
    resources: [endpointslices]
    verbs: [list, watch]
---
apiVersion: rbac.authorization.k8s.io/v1
kind: ClusterRoleBinding
metadata: {name: "system:coredns"}
roleRef: {apiGroup: rbac.authorization.k8s.io, kind: ClusterRole, name: "system:coredns"}
subjects: [{kind: ServiceAccount, name: coredns, namespace: kube-system}]
---
apiVersion: v1
kind: ConfigMap
metadata: {name: coredns, namespace: kube-system}
data:
  Corefile: |
    .:53 {
        errors
        health :8080
        ready :8181
        kubernetes cluster.local in-addr.arpa ip6.arpa {
            pods insecure
            fallthrough in-addr.arpa ip6.arpa
        }
        forward . /etc/resolv.conf
        cache 30
        loop
        loadbalance
    }
---
apiVersion: apps/v1
kind: Deployment
metadata: {name: coredns, namespace: kube-system, labels: {k8s-app: kube-dns}}
spec:
  replicas: 1
  selector: {matchLabels: {k8s-app: kube-dns}}
  template:
    metadata: {labels: {k8s-app: kube-dns}}
    spec:
      serviceAccountName: coredns
      dnsPolicy: Default
      priorityClassName: system-cluster-critical
      securityContext: {runAsNonRoot: true, runAsUser: 65532, seccompProfile: {type: RuntimeDefault}}
      containers:
        - name: coredns
          image: $image
          imagePullPolicy: IfNotPresent
          args: ["-conf", "/etc/coredns/Corefile"]
          ports:
            - {name: dns, containerPort: 53, protocol: UDP}
            - {name: dns-tcp, containerPort: 53, protocol: TCP}
          readinessProbe: {httpGet: {path: /ready, port: 8181}, periodSeconds: 2}
          livenessProbe: {httpGet: {path: /health, port: 8080}, periodSeconds: 10}
          resources: {requests: {cpu: 50m, memory: 32Mi}, limits: {memory: 170Mi}}
          securityContext: {allowPrivilegeEscalation: false, readOnlyRootFilesystem: true, capabilities: {drop: [ALL]}}
          volumeMounts: [{name: config, mountPath: /etc/coredns, readOnly: true}]
      volumes: [{name: config, configMap: {name: coredns}}]
---
apiVersion: v1
kind: Service
metadata: {name: kube-dns, namespace: kube-system, labels: {k8s-app: kube-dns}}
spec:
  clusterIP: $dns_ip
  selector: {k8s-app: kube-dns}
  ports:
    - {name: dns, port: 53, protocol: UDP}
    - {name: dns-tcp, port: 53, protocol: TCP}
EOF
}

# The in-cluster S3 server (rayfarm-s3: s3s-fs with SigV4, in place of MinIO), with the
# buckets `scenes` and `renders`, at a fixed ClusterIP that the host reaches through
# kube-proxy; and the Secret RenderJobs name in storageSecretRef.
apply_s3() {
    local image=$1 key=$2 secret=$3
    kctl create namespace "$e2e_ns" --dry-run=client -o yaml | kctl apply -f - >/dev/null
    kctl -n "$e2e_ns" create secret generic rayfarm-s3 \
        --from-literal=AWS_ACCESS_KEY_ID="$key" --from-literal=AWS_SECRET_ACCESS_KEY="$secret" \
        --from-literal=AWS_REGION=us-east-1 \
        --from-literal=AWS_ENDPOINT_URL="http://s3.$e2e_ns.svc.cluster.local:9000" \
        --dry-run=client -o yaml | kctl apply -f - >/dev/null
    kctl -n "$e2e_ns" apply -f - >/dev/null <<EOF
apiVersion: apps/v1
kind: Deployment
metadata: {name: s3, labels: {app.kubernetes.io/name: rayfarm-s3}}
spec:
  replicas: 1
  selector: {matchLabels: {app.kubernetes.io/name: rayfarm-s3}}
  template:
    metadata: {labels: {app.kubernetes.io/name: rayfarm-s3}}
    spec:
      securityContext: {runAsNonRoot: true, runAsUser: 65532, fsGroup: 65532, seccompProfile: {type: RuntimeDefault}}
      containers:
        - name: s3
          image: $image
          imagePullPolicy: IfNotPresent
          args: ["--listen", "0.0.0.0:9000", "--root", "/data", "--bucket", "scenes", "--bucket", "renders"]
          env:
            - name: AWS_ACCESS_KEY_ID
              valueFrom: {secretKeyRef: {name: rayfarm-s3, key: AWS_ACCESS_KEY_ID}}
            - name: AWS_SECRET_ACCESS_KEY
              valueFrom: {secretKeyRef: {name: rayfarm-s3, key: AWS_SECRET_ACCESS_KEY}}
          ports: [{name: s3, containerPort: 9000}]
          readinessProbe: {tcpSocket: {port: 9000}, periodSeconds: 2}
          resources: {requests: {cpu: 50m, memory: 64Mi}, limits: {memory: 1Gi}}
          securityContext: {allowPrivilegeEscalation: false, readOnlyRootFilesystem: true, capabilities: {drop: [ALL]}}
          volumeMounts: [{name: data, mountPath: /data}]
      volumes: [{name: data, emptyDir: {}}]
---
apiVersion: v1
kind: Service
metadata: {name: s3}
spec:
  clusterIP: $s3_ip
  selector: {app.kubernetes.io/name: rayfarm-s3}
  ports: [{name: s3, port: 9000, targetPort: 9000}]
EOF
}

kctl() { KUBECONFIG="$out/admin.kubeconfig" "$(cat "$run/bin")/kubectl" "$@"; }

# Wait for a Deployment's rollout, printing its pods and events if it does not come.
rollout() {
    local ns=$1 name=$2 secs=$3
    if ! kctl -n "$ns" rollout status "deployment/$name" --timeout "${secs}s" >/dev/null; then
        kctl -n "$ns" get pods -o wide >&2 || true
        kctl -n "$ns" describe pods >&2 || true
        die "deployment $ns/$name did not become ready within $secs s"
    fi
}

# The images, the chart and the add-ons on a running node: also what a re-run of `up
# --node` on a running cluster does (images rebuilt if the binaries changed, chart
# upgraded).
node_addons() {
    local k
    k=$(cat "$run/bin")
    [ "${1:-}" = --built ] || bash "$here/images.sh" build
    bash "$here/images.sh" import "$sock"
    # shellcheck disable=SC1091
    . "$here/out/images/images.env"
    # The apiserver's client certificate for the kubelet API (logs, exec, port-forward).
    kctl create clusterrolebinding rayfarm-e2e-apiserver-kubelet --clusterrole system:kubelet-api-admin \
        --user kube-apiserver-kubelet-client --dry-run=client -o yaml | kctl apply -f - >/dev/null
    apply_coredns "$RAYFARM_IMAGE_COREDNS"
    local key secret
    if [ -f "$out/s3.env" ]; then
        # shellcheck disable=SC1091
        . "$out/s3.env"
        key=$S3_KEY secret=$S3_SECRET
    else
        key="rayfarm-e2e-$(openssl rand -hex 4)"
        secret=$(openssl rand -hex 20)
        printf 'S3_KEY=%s\nS3_SECRET=%s\n' "$key" "$secret" >"$out/s3.env"
    fi
    apply_s3 "$RAYFARM_IMAGE_S3" "$key" "$secret"
    rollout kube-system coredns 180
    rollout "$e2e_ns" s3 180
    repo() { echo "${1%:*}"; }
    tag() { echo "${1##*:}"; }
    KUBECONFIG="$out/admin.kubeconfig" "$k/helm" upgrade --install rayfarm "$here/../charts/rayfarm" \
        --namespace "$e2e_ns" \
        --set image.operator.repository="$(repo "$RAYFARM_IMAGE_OPERATOR")" \
        --set-string image.operator.tag="$(tag "$RAYFARM_IMAGE_OPERATOR")" \
        --set image.worker.repository="$(repo "$RAYFARM_IMAGE_WORKER")" \
        --set-string image.worker.tag="$(tag "$RAYFARM_IMAGE_WORKER")" \
        --set image.redis.repository="$(repo "$RAYFARM_IMAGE_REDIS")" \
        --set-string image.redis.tag="$(tag "$RAYFARM_IMAGE_REDIS")" \
        --set image.cli.repository="$(repo "$RAYFARM_IMAGE_CLI")" \
        --set-string image.cli.tag="$(tag "$RAYFARM_IMAGE_CLI")" \
        --wait --timeout 5m >/dev/null
    rollout "$e2e_ns" rayfarm 180
}

node_up() {
    local bin=$1 ip=$2
    node_pki "$ip"
    # Images first: containerd needs the sandbox image's name.
    bash "$here/images.sh" build
    # shellcheck disable=SC1091
    . "$here/out/images/images.env"
    start_containerd "$RAYFARM_IMAGE_PAUSE"
    start_kubelet "$ip" "$bin"
    start_kube_proxy "$bin"
    local i=0
    until [ "$(kctl get node "$node_name" -o jsonpath='{.status.conditions[?(@.type=="Ready")].status}' 2>/dev/null)" = True ]; do
        for c in "${node_components[@]}"; do
            alive "$c" || { tail -25 "$logs/$c.log" >&2; die "$c exited ($logs/$c.log)"; }
        done
        i=$((i + 1)); [ $i -lt 300 ] || { tail -25 "$logs/kubelet.log" >&2; die "node $node_name not Ready within 60 s"; }
        sleep 0.2
    done
    node_addons --built
}

# Every pod's containers, the node's processes, mounts, network and cgroups: gone.
node_down() {
    local p
    for c in kube-proxy kubelet; do
        if alive "$c"; then
            p=$(cat "$run/$c.pid")
            kill -TERM "$p" 2>/dev/null || true
            local i=0
            while kill -0 "$p" 2>/dev/null && [ $i -lt 50 ]; do sleep 0.1; i=$((i + 1)); done
            kill -KILL "$p" 2>/dev/null || true
        fi
    done
    if alive containerd; then
        local t
        for t in $(ctr --address "$sock" -n k8s.io tasks ls -q 2>/dev/null); do
            ctr --address "$sock" -n k8s.io tasks kill -s SIGKILL "$t" >/dev/null 2>&1 || true
        done
        sleep 0.5
        for t in $(ctr --address "$sock" -n k8s.io tasks ls -q 2>/dev/null); do
            ctr --address "$sock" -n k8s.io tasks delete -f "$t" >/dev/null 2>&1 || true
        done
        for t in $(ctr --address "$sock" -n k8s.io containers ls -q 2>/dev/null); do
            ctr --address "$sock" -n k8s.io containers delete "$t" >/dev/null 2>&1 || true
        done
        p=$(cat "$run/containerd.pid")
        kill -TERM "$p" 2>/dev/null || true
        local i=0
        while kill -0 "$p" 2>/dev/null && [ $i -lt 50 ]; do sleep 0.1; i=$((i + 1)); done
        kill -KILL "$p" 2>/dev/null || true
    fi
    # Shims of this containerd (they outlive it by design) and what they run.
    pkill -KILL -f "containerd-shim-runc-v2 .*-address $sock" 2>/dev/null || true
    if [ -n "$(cat "$run/bin" 2>/dev/null)" ] && [ -x "$(cat "$run/bin")/kube-proxy" ]; then
        "$(cat "$run/bin")/kube-proxy" --cleanup >/dev/null 2>&1 || true
    fi
    # Mounts under the node root (deepest first) and the pods' network namespaces.
    local m
    for m in $(awk -v r="$node_root" 'index($2, r) == 1 { print $2 }' /proc/self/mounts | sort -r); do
        umount -l "$m" 2>/dev/null || true
    done
    for m in /run/netns/cni-*; do
        [ -e "$m" ] || continue
        umount "$m" 2>/dev/null || true
        rm -f "$m"
    done
    ip link delete "$bridge" 2>/dev/null || true
    # The chains kube-proxy, the kubelet and the CNI plugins made; others are kept.
    local save
    for save in iptables ip6tables; do
        if command -v "$save-save" >/dev/null && "$save-save" 2>/dev/null | grep -q 'KUBE-\|CNI-'; then
            "$save-save" 2>/dev/null | grep -v -- 'KUBE-\|CNI-' | "$save-restore" 2>/dev/null || true
        fi
    done
    # The pods' cgroups, in every v1 hierarchy (deepest first).
    local h
    for h in /sys/fs/cgroup/*/kubepods /sys/fs/cgroup/unified/kubepods; do
        [ -d "$h" ] || continue
        find "$h" -depth -type d -exec rmdir {} + 2>/dev/null || true
    done
    rm -rf "$node_root"
    # Paths the kubelet uses whatever its root directory (device plugins, pod resources).
    rm -rf /var/lib/kubelet/device-plugins /var/lib/kubelet/pod-resources
    rmdir /var/lib/kubelet 2>/dev/null || true
}
