#!/usr/bin/env bash
# End-to-end test of rayfarm on a local kind cluster:
#   build the operator, worker and CLI images and load them into kind; run MinIO as the
#   S3 store; install the chart; prepare examples/subdiv-gallery into S3 from a Job;
#   render it with examples/renderjob.yaml; fetch the EXR; render the same scene in one
#   local process; and require the two images to agree (relative 1e-5 per pixel).
#
# Usage: e2e/run.sh [--keep]
#   --keep   leave the cluster running afterwards (default: delete it on exit)
# Environment:
#   CLUSTER          kind cluster name (default rayfarm-e2e)
#   NAMESPACE        namespace of MinIO, the operator and the RenderJob (default rayfarm)
#   KIND_IMAGE       kind node image (default: the kind release's own)
#   E2E_WORKER_CPU   CPU of each worker pod in place of the example's "1", so that its
#                    8 workers fit a small CI machine (default 250m; empty: keep "1").
#                    Resources do not change the image, only the time it takes.
#   RENDER_TIMEOUT   seconds to wait for the RenderJob to succeed (default 1200)
#   E2E_HELM_ARGS    extra arguments for `helm upgrade --install`, split on spaces
#                    (for example "--set serviceMonitor.enabled=true")
#
# Idempotent: re-running reuses the cluster and re-creates the test objects. Outputs and
# diagnostics go to e2e/out/.
set -euo pipefail

cd "$(dirname "$0")/.."

CLUSTER=${CLUSTER:-rayfarm-e2e}
NAMESPACE=${NAMESPACE:-rayfarm}
E2E_WORKER_CPU=${E2E_WORKER_CPU-250m}
RENDER_TIMEOUT=${RENDER_TIMEOUT:-1200}
read -r -a HELM_EXTRA <<<"${E2E_HELM_ARGS:-}"
CONTEXT="kind-${CLUSTER}"
RELEASE=rayfarm
OUT=e2e/out
SCENE=examples/subdiv-gallery/scene.pbrt
MC_IMAGE=quay.io/minio/mc:RELEASE.2025-08-13T08-35-41Z
BUSYBOX_IMAGE=busybox:1.36
KEEP=0

for arg in "$@"; do
    case "$arg" in
        --keep) KEEP=1 ;;
        -h | --help)
            sed -n '2,/^set -euo/p' "$0" | sed '$d; s/^# \{0,1\}//'
            exit 0
            ;;
        *)
            echo "e2e/run.sh: unknown argument: $arg (see --help)" >&2
            exit 2
            ;;
    esac
done

step() { printf '\n==> %s\n' "$*"; }
die() {
    echo "e2e: FAILED: $*" >&2
    exit 1
}
# kubectl and helm always name the cluster's context, never the current one.
k() { kubectl --context "$CONTEXT" -n "$NAMESPACE" "$@"; }

# ---- diagnostics and cleanup ---------------------------------------------------------

DIAGNOSED=0
# Prints what is needed to see why a run failed, and saves it under e2e/out/diagnostics.
diagnose() {
    [ "$DIAGNOSED" = 1 ] && return 0
    DIAGNOSED=1
    kubectl --context "$CONTEXT" version >/dev/null 2>&1 || return 0
    local dir="$OUT/diagnostics"
    mkdir -p "$dir"
    echo
    echo "==> diagnostics (also in $dir)"
    {
        echo "--- kubectl describe rj"; k describe rj 2>&1 || true
        echo "--- pods"; k get pods -o wide 2>&1 || true
        echo "--- events"; k get events --sort-by=.lastTimestamp 2>&1 || true
    } | tee "$dir/cluster.txt"
    echo "--- operator logs"
    k logs "deployment/$RELEASE" --all-containers --tail=500 2>&1 | tee "$dir/operator.log" || true
    # Worker and Redis logs go to the file only: they are long.
    k logs -l app.kubernetes.io/component=worker --all-containers --prefix --tail=300 \
        --max-log-requests=50 >"$dir/workers.log" 2>&1 || true
    k logs job/rayfarm-prepare --tail=300 >"$dir/prepare.log" 2>&1 || true
}

on_exit() {
    local rc=$?
    if [ "$rc" -ne 0 ]; then
        diagnose
    fi
    if [ "$KEEP" = 1 ]; then
        echo
        echo "==> keeping cluster $CLUSTER (kubectl --context $CONTEXT -n $NAMESPACE ...);"
        echo "    delete it with: kind delete cluster --name $CLUSTER"
    elif kind get clusters 2>/dev/null | grep -qx "$CLUSTER"; then
        echo
        echo "==> deleting cluster $CLUSTER (pass --keep to leave it)"
        kind delete cluster --name "$CLUSTER" || true
    fi
    if [ "$rc" -eq 0 ]; then
        echo "e2e: PASSED"
    else
        echo "e2e: FAILED (exit $rc)" >&2
    fi
    exit "$rc"
}

# Waits for Job $1 to succeed within $2 seconds; prints its logs either way.
wait_job() {
    local name=$1 timeout=$2 deadline=$((SECONDS + $2)) succeeded failed
    while :; do
        succeeded=$(k get job "$name" -o jsonpath='{.status.succeeded}' 2>/dev/null || true)
        failed=$(k get job "$name" -o jsonpath='{.status.conditions[?(@.type=="Failed")].status}' 2>/dev/null || true)
        if [ "${succeeded:-0}" -ge 1 ]; then
            k logs "job/$name" --tail=50 || true
            return 0
        fi
        if [ "$failed" = "True" ] || [ "$SECONDS" -ge "$deadline" ]; then
            k logs "job/$name" --tail=200 || true
            k describe job "$name" || true
            die "job $name did not succeed within ${timeout}s"
        fi
        sleep 3
    done
}

# ---- 1. prerequisites ----------------------------------------------------------------

step "checking prerequisites"
for tool in docker kind kubectl helm cargo; do
    command -v "$tool" >/dev/null || die "$tool is not installed (see e2e/README.md)"
done
docker info >/dev/null 2>&1 || die "docker is installed but its daemon does not answer"
echo "kind:    $(kind version)"
echo "kubectl: $(kubectl version --client 2>/dev/null | head -n1)"
echo "helm:    $(helm version --short)"
CRD=charts/rayfarm/crds/renderjob.yaml
[ -f "$CRD" ] || die "$CRD is missing: generate it with 'cargo run -p rayfarm-operator -- crdgen --root .'"
mkdir -p "$OUT"
rm -rf "$OUT/diagnostics" "$OUT/cluster" "$OUT/cluster.exr" "$OUT/embedded.exr"

trap on_exit EXIT

# ---- 2. cluster ----------------------------------------------------------------------

step "kind cluster $CLUSTER"
if kind get clusters 2>/dev/null | grep -qx "$CLUSTER"; then
    echo "reusing the existing cluster"
else
    kind create cluster --name "$CLUSTER" ${KIND_IMAGE:+--image "$KIND_IMAGE"} --wait 180s
fi
kubectl --context "$CONTEXT" get nodes

# ---- 3. images -----------------------------------------------------------------------

for component in operator worker cli; do
    step "building image rayfarm/$component:e2e"
    DOCKER_BUILDKIT=1 docker build -f "docker/$component.Dockerfile" -t "rayfarm/$component:e2e" .
    step "loading rayfarm/$component:e2e into $CLUSTER"
    kind load docker-image --name "$CLUSTER" "rayfarm/$component:e2e"
done

# ---- 4. MinIO and the storage Secret ------------------------------------------------

step "namespace $NAMESPACE"
kubectl --context "$CONTEXT" create namespace "$NAMESPACE" --dry-run=client -o yaml |
    kubectl --context "$CONTEXT" apply -f -

step "MinIO (e2e/minio.yaml)"
# Jobs are immutable: re-create the bucket Job on every run.
k delete job minio-buckets --ignore-not-found --wait=true
k apply -f e2e/minio.yaml
k rollout status deployment/minio --timeout=180s
wait_job minio-buckets 180

step "Secret rayfarm-s3"
MINIO_USER=$(k get secret minio-root -o jsonpath='{.data.MINIO_ROOT_USER}' | base64 -d)
MINIO_PASSWORD=$(k get secret minio-root -o jsonpath='{.data.MINIO_ROOT_PASSWORD}' | base64 -d)
k create secret generic rayfarm-s3 \
    --from-literal=AWS_ACCESS_KEY_ID="$MINIO_USER" \
    --from-literal=AWS_SECRET_ACCESS_KEY="$MINIO_PASSWORD" \
    --from-literal=AWS_REGION=us-east-1 \
    --from-literal=AWS_ENDPOINT_URL=http://minio:9000 \
    --dry-run=client -o yaml | k apply -f -

# ---- 5. the chart --------------------------------------------------------------------

step "RenderJob CRD"
# helm installs crds/ only on the first install; apply it so that a changed CRD lands.
kubectl --context "$CONTEXT" apply --server-side --force-conflicts -f "$CRD"
kubectl --context "$CONTEXT" wait --for=condition=Established crd/renderjobs.rayfarm.dev --timeout=60s

step "helm upgrade --install $RELEASE charts/rayfarm"
# The image id annotation restarts the operator when a re-run rebuilt its image under
# the same tag.
OPERATOR_IMAGE_ID=$(docker image inspect -f '{{.Id}}' rayfarm/operator:e2e)
helm upgrade --install "$RELEASE" charts/rayfarm \
    --kube-context "$CONTEXT" --namespace "$NAMESPACE" \
    --set image.operator.repository=rayfarm/operator --set image.operator.tag=e2e \
    --set image.worker.repository=rayfarm/worker --set image.worker.tag=e2e \
    --set image.cli.repository=rayfarm/cli --set image.cli.tag=e2e \
    --set image.operator.pullPolicy=IfNotPresent \
    --set image.worker.pullPolicy=IfNotPresent \
    --set-string "podAnnotations.e2e-image-id=$OPERATOR_IMAGE_ID" \
    ${HELM_EXTRA[@]+"${HELM_EXTRA[@]}"} \
    --wait --timeout 5m
k rollout status "deployment/$RELEASE" --timeout=180s

# ---- 6. prepare the scene into S3 ----------------------------------------------------

step "rayfarm prepare /$SCENE --out s3://scenes/gallery (Job rayfarm-prepare)"
k delete job rayfarm-prepare --ignore-not-found --wait=true
k apply -f - <<'EOF'
apiVersion: batch/v1
kind: Job
metadata:
  name: rayfarm-prepare
  labels:
    app.kubernetes.io/part-of: rayfarm-e2e
spec:
  backoffLimit: 1
  template:
    metadata:
      labels:
        app.kubernetes.io/part-of: rayfarm-e2e
    spec:
      restartPolicy: Never
      securityContext:
        runAsNonRoot: true
        runAsUser: 65532
        runAsGroup: 65532
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: prepare
          # The CLI image has the repository's examples/ baked in at /examples.
          image: rayfarm/cli:e2e
          imagePullPolicy: IfNotPresent
          args: ["prepare", "/examples/subdiv-gallery/scene.pbrt", "--out", "s3://scenes/gallery"]
          envFrom:
            - secretRef:
                name: rayfarm-s3
          securityContext:
            readOnlyRootFilesystem: true
            allowPrivilegeEscalation: false
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: tmp
          emptyDir: {}
EOF
wait_job rayfarm-prepare 600

# ---- 7. render on the cluster --------------------------------------------------------

step "RenderJob gallery (examples/renderjob.yaml, worker cpu ${E2E_WORKER_CPU:-as in the example})"
# A RenderJob left by an earlier run would already be Succeeded: start afresh.
k delete renderjob gallery --ignore-not-found --wait=true --timeout=5m
if [ -n "$E2E_WORKER_CPU" ]; then
    # The example's only cpu: line is workerResources.cpu.
    sed -E "s/^( *cpu: ).*/\1\"${E2E_WORKER_CPU}\"/" examples/renderjob.yaml | k apply -f -
else
    k apply -f examples/renderjob.yaml
fi

step "waiting for renderjob/gallery to reach phase Succeeded (timeout ${RENDER_TIMEOUT}s)"
# Like `kubectl wait --for=jsonpath='{.status.phase}'=Succeeded`, but stops at once on
# Failed and prints progress as it goes.
deadline=$((SECONDS + RENDER_TIMEOUT))
last=""
while :; do
    phase=$(k get renderjob gallery -o jsonpath='{.status.phase}' 2>/dev/null || true)
    percent=$(k get renderjob gallery -o jsonpath='{.status.progress.percent}' 2>/dev/null || true)
    line="phase=${phase:-<none>} progress=${percent:-0}%"
    if [ "$line" != "$last" ]; then
        echo "  $(date +%H:%M:%S) $line"
        last=$line
    fi
    case "$phase" in
        Succeeded) break ;;
        Failed)
            diagnose
            die "renderjob/gallery failed"
            ;;
    esac
    if [ "$SECONDS" -ge "$deadline" ]; then
        diagnose
        die "renderjob/gallery did not succeed within ${RENDER_TIMEOUT}s"
    fi
    sleep 5
done
k get renderjob gallery -o wide
echo "output: $(k get renderjob gallery -o jsonpath='{.status.outputUrl}')"

# ---- 8. fetch the cluster's image ----------------------------------------------------

step "fetching s3://renders/gallery/ (mc) into $OUT/cluster"
# An init container copies the output prefix into an emptyDir with mc; the main container
# (busybox, which has tar) keeps the pod up for kubectl cp.
k delete pod rayfarm-fetch --ignore-not-found --wait=true
k apply -f - <<EOF
apiVersion: v1
kind: Pod
metadata:
  name: rayfarm-fetch
  labels:
    app.kubernetes.io/part-of: rayfarm-e2e
spec:
  restartPolicy: Never
  initContainers:
    - name: mc
      image: $MC_IMAGE
      args: ["cp", "--recursive", "e2e/renders/gallery/", "/out/"]
      env:
        - name: AWS_ACCESS_KEY_ID
          valueFrom: { secretKeyRef: { name: rayfarm-s3, key: AWS_ACCESS_KEY_ID } }
        - name: AWS_SECRET_ACCESS_KEY
          valueFrom: { secretKeyRef: { name: rayfarm-s3, key: AWS_SECRET_ACCESS_KEY } }
        - name: MC_HOST_e2e
          value: "http://\$(AWS_ACCESS_KEY_ID):\$(AWS_SECRET_ACCESS_KEY)@minio:9000"
        - name: MC_CONFIG_DIR
          value: /tmp/mc
      volumeMounts:
        - { name: out, mountPath: /out }
  containers:
    - name: hold
      image: $BUSYBOX_IMAGE
      command: ["sleep", "3600"]
      volumeMounts:
        - { name: out, mountPath: /out }
  volumes:
    - name: out
      emptyDir: {}
EOF
k wait pod/rayfarm-fetch --for=condition=Ready --timeout=180s
k cp -c hold rayfarm-fetch:/out "$OUT/cluster"
k delete pod rayfarm-fetch --wait=false
find "$OUT/cluster" -type f -print
CLUSTER_EXR=$(find "$OUT/cluster" -type f -name '*.exr' | sort | head -n1)
[ -n "$CLUSTER_EXR" ] || die "no .exr under s3://renders/gallery/"
cp "$CLUSTER_EXR" "$OUT/cluster.exr"

# ---- 9. render locally and compare ---------------------------------------------------

step "rendering $SCENE in one local process"
cargo run --release -p rayfarm -- render "$SCENE" \
    --resolution 320x200 --spp 16 --max-depth 5 -o "$OUT/embedded.exr" --quiet

step "comparing $OUT/embedded.exr with $OUT/cluster.exr"
cargo run --release -p rayfarm -- compare "$OUT/embedded.exr" "$OUT/cluster.exr" --tolerance 1e-5
