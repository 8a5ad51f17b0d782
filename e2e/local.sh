#!/usr/bin/env bash
# The user's story end to end on a real single-node cluster on this machine, nothing
# mocked (no Docker needed): e2e/cluster.sh up --node (control plane, containerd, kubelet,
# kube-proxy, CoreDNS, the locally built images, the in-cluster S3 server, the chart),
# the bundled subdiv-gallery scene prepared from the host into the in-cluster S3, and
# RenderJobs applied with kubectl. Checks:
#   1. a job reaches Succeeded, `kubectl get rj` showed Profiling and Rendering with
#      progress and paths/s, and its EXR equals the single-process render (rel. 1e-5);
#   2. a worker pod force-deleted and another worker's process SIGKILLed mid-render: same
#      image, and Events naming each (WorkerLeft or WorkerLost, WorkerFailed);
#   3. suspend mid-render: Suspended with no worker left; resumed: finishes, same image;
#   4. kubectl delete rj mid-render: within 60 s nothing labelled with the job is left;
#   5. two RenderJobs at once, one in another namespace: both succeed, each image right;
#   6. a Redis shard pod force-deleted mid-render: the job fails with a condition naming
#      the shard (the design: a lost shard lost its bags), and nothing is left running;
#   7. Prometheus (built by e2e/prometheus/build.sh, with Kubernetes discovery) scraping the cluster through kubernetes_sd_configs with the
#      chart's PodMonitor and ServiceMonitor relabelling: every dashboard query returns
#      series during job 1, and the paths/s and bytes/s panels agree with the job's own
#      totals (its Rendered Event) within 10 %.
#   8. the operator pod force-deleted mid-render: the new pod takes the leader Lease and
#      continues the render from its journal (a Resumed Event), same image;
#   9. `helm upgrade` to a new operator image (a re-tag of the same build) mid-render:
#      the rolling update hands over, same image;
#  10. two operator replicas (`replicas: 2`): the leader pod force-deleted mid-render,
#      the standby takes over without restarting the job, same image;
#  11. a RenderJob on an unprepared scene in S3 (a generated terrain: scene.pbrt with its
#      PLYs beside it): Preparing while the operator's prepare Job runs, then the render,
#      its image equal to the local render of the scene file; a second RenderJob on the
#      same scene reuses the prepared scene (a PreparedSceneReused Event, no Job);
#  12. a RenderJob with `spec.plan: true`: Planned after profiling with the forecast in
#      status.plan (the allocation, worker memory within the pods' limit, time, CPU-hours,
#      traffic), nothing left running and nothing written; `spec.plan` then unset: the
#      same job renders, its EXR equal to the single-process render, the plan kept, its
#      ray transfers those the Rendered Event counts;
#  13. a RenderJob with `stop: {timeLimit: 15s}` and `preview: {every: 4s}`: a whole
#      preview.png of the film's size under the output mid-render (status.previewUrl),
#      then Succeeded, stopped by the time limit short of its samples, its EXR equal to
#      the single-process render at the samples reached (status.samplesPerPixel); and one
#      with `stop: {noise: 0.05}`: stopped by the noise target, its estimated error at
#      most 0.05, its EXR the single-process render at the samples reached.
# Also: the peak memory of every pod against its limit (e2e/out/local/memory.md).
#
# Usage: bash e2e/local.sh [--keep] [--only 1,3,...]
#   --keep   leave the cluster up afterwards (default: `e2e/cluster.sh down` on exit;
#            a cluster that was already up when the script started is always kept)
#   --only   run only these checks (1 and 7 go together)
# Outputs and, on failure, diagnostics (operator and worker logs, `kubectl describe`)
# go to e2e/out/local/.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)
out=$root/e2e/out/local
KEEP=0
ONLY=""
while [ $# -gt 0 ]; do
    case $1 in
        --keep) KEEP=1 ;;
        --only) ONLY=",$2,"; shift ;;
        -h | --help) sed -n '2,/^set -euo/p' "$0" | sed '$d; s/^# \{0,1\}//'; exit 0 ;;
        *) echo "e2e/local.sh: unknown argument $1 (see --help)" >&2; exit 2 ;;
    esac
    shift
done
want() { [ -z "$ONLY" ] || [[ $ONLY == *",$1,"* ]]; }

t_start=$SECONDS
step() { printf '\n==> [%4d s] %s\n' $((SECONDS - t_start)) "$*"; }
die() { echo "e2e/local.sh: FAILED: $*" >&2; exit 1; }
rm -rf "$out"
mkdir -p "$out"

# ---- cluster ------------------------------------------------------------------------
was_up=0
bash e2e/cluster.sh status >/dev/null 2>&1 && [ -f e2e/out/cluster/run/node ] && was_up=1
step "cluster (e2e/cluster.sh up --node)"
bash e2e/cluster.sh up --node
eval "$(bash e2e/cluster.sh env)"
ns=$RAYFARM_E2E_NAMESPACE
other=rayfarm-e2e-other
rf="$root/target/debug/rayfarm"
k() { kubectl -n "$ns" "$@"; }

# ---- diagnostics and cleanup --------------------------------------------------------
sampler=""
prom=""
diagnose() {
    local d="$out/diagnostics"
    mkdir -p "$d"
    echo "==> diagnostics (in $d)"
    {
        echo "--- renderjobs"; kubectl get rj -A -o wide 2>&1
        echo "--- describe renderjobs"; kubectl describe rj -A 2>&1
        echo "--- pods"; kubectl get pods -A -o wide 2>&1
        echo "--- pods not Running"
        kubectl get pods -A --field-selector status.phase!=Running --no-headers \
            -o custom-columns=NS:.metadata.namespace,NAME:.metadata.name 2>/dev/null |
            sed -n 1,5p | while read -r pns pname; do kubectl -n "$pns" describe pod "$pname" 2>&1 || true; done
        echo "--- events"; kubectl get events -A --sort-by=.lastTimestamp 2>&1 | tail -80
    } >"$d/cluster.txt" 2>&1 || true
    tail -60 "$d/cluster.txt"
    kubectl -n "$ns" logs deployment/rayfarm --tail=2000 >"$d/operator.log" 2>&1 || true
    echo "--- operator log (end; all of it in $d/operator.log)"
    tail -40 "$d/operator.log"
    kubectl get pods -A -l app.kubernetes.io/component=worker --no-headers \
        -o custom-columns=NS:.metadata.namespace,NAME:.metadata.name 2>/dev/null |
        while read -r pns pname; do
            echo "--- $pns/$pname"
            kubectl -n "$pns" logs "$pname" --tail=200 2>&1 || true
        done >"$d/workers.log" 2>&1 || true
    echo "--- worker logs (end; all of them in $d/workers.log)"
    tail -30 "$d/workers.log"
    cp e2e/out/cluster/logs/*.log "$d/" 2>/dev/null || true
}
on_exit() {
    local rc=$?
    [ -n "$sampler" ] && kill "$sampler" 2>/dev/null
    [ -n "$prom" ] && kill "$prom" 2>/dev/null
    [ $rc -ne 0 ] && diagnose
    if [ $KEEP = 1 ] || [ $was_up = 1 ]; then
        echo "e2e/local.sh: the cluster stays up: eval \"\$(bash e2e/cluster.sh env)\"; bash e2e/cluster.sh down"
    else
        bash e2e/cluster.sh down >/dev/null 2>&1 || true
    fi
    if [ $rc -eq 0 ]; then echo "e2e/local.sh: PASSED in $((SECONDS - t_start)) s"
    else echo "e2e/local.sh: FAILED (exit $rc) after $((SECONDS - t_start)) s" >&2; fi
    exit $rc
}
trap on_exit EXIT

# Peak memory of every pod (cgroup v1 memory.max_usage_in_bytes of the pod's cgroup),
# sampled every 2 s while the pods live, with the pod's name and memory limit.
sample_memory() {
    while :; do
        kubectl get pods -A -o jsonpath='{range .items[*]}{.metadata.uid} {.metadata.namespace}/{.metadata.name} {.spec.containers[0].resources.limits.memory}{"\n"}{end}' \
            >"$out/pods.now" 2>/dev/null && cat "$out/pods.now" >>"$out/pods.seen"
        for f in /sys/fs/cgroup/memory/kubepods/pod*/memory.max_usage_in_bytes \
            /sys/fs/cgroup/memory/kubepods/*/pod*/memory.max_usage_in_bytes; do
            [ -f "$f" ] || continue
            local uid=${f%/memory.max_usage_in_bytes}
            uid=${uid##*/pod}
            echo "$uid $(cat "$f" 2>/dev/null || echo 0)"
        done >>"$out/memory.samples"
        sleep 2
    done
}
memory_report() {
    {
        echo "| pod | peak memory (MiB) | limit |"
        echo "|---|---|---|"
        sort -u "$out/pods.seen" | while read -r uid name limit; do
            local peak
            peak=$(awk -v u="$uid" '$1 == u && $2 > m { m = $2 } END { printf "%d\n", m }' "$out/memory.samples")
            [ "$peak" -gt 0 ] || continue
            echo "| $name | $((peak / 1048576)) | ${limit:-none} |"
        done | sort -u
    } >"$out/memory.md"
    echo "peak memory of the pods (e2e/out/local/memory.md):"
    cat "$out/memory.md"
}

# ---- jobs ---------------------------------------------------------------------------
SCENE=examples/subdiv-gallery/scene.pbrt
# The render every job makes (unless given others): long enough on 2 cores for the
# checks to act mid-render.
RES=${RAYFARM_E2E_RESOLUTION:-800x500}
SPP=${RAYFARM_E2E_SPP:-96}
DEPTH=5

# apply_job NAMESPACE NAME [RESOLUTION SPP WORKERS SCENE EXTRA_SPEC_LINE]
apply_job() {
    local n=$1 name=$2 res=${3:-$RES} spp=${4:-$SPP} workers=${5:-4}
    local scene=${6:-s3://scenes/gallery/manifest.json} extra=${7:-}
    # A job of that name left by an earlier run (a kept cluster) would already be done.
    kubectl -n "$n" delete rj "$name" --ignore-not-found --wait=true --timeout=120s >/dev/null
    rm -f "$out/$name.watch"
    kubectl -n "$n" apply -f - >/dev/null <<EOF
apiVersion: rayfarm.dev/v1alpha1
kind: RenderJob
metadata:
  name: $name
spec:
  scene: $scene
  output: s3://renders/$n/$name/
  resolution: {width: ${res%x*}, height: ${res#*x}}
  samplesPerPixel: $spp
  maxDepth: $DEPTH
  workers: $workers
  # No CPU request or limit: the workers share the node's 2 cores; memory is bounded.
  workerResources: {memory: 768Mi}
  rayQueue: {workersPerShard: 2}
  profiling: {width: 120, height: 75, samplesPerPixel: 1}
  storageSecretRef: {name: $RAYFARM_E2E_S3_SECRET}
  $extra
EOF
}
jp() { kubectl -n "$1" get rj "$2" -o jsonpath="$3" 2>/dev/null || true; }

# wait_job NAMESPACE NAME UNTIL TIMEOUT: polls `kubectl get rj` (logged to
# $out/NAME.watch) until UNTIL is true: "succeeded", "rendering PCT" (Rendering with at
# least PCT % done), or a phase name. Fails on an unexpected Failed or the timeout.
wait_job() {
    local n=$1 name=$2 until=$3 timeout=$4 deadline=$((SECONDS + $4)) line phase pct
    while :; do
        line=$(kubectl -n "$n" get rj "$name" --no-headers 2>/dev/null || true)
        [ -n "$line" ] && echo "$(date +%T) $line" >>"$out/$name.watch"
        phase=$(jp "$n" "$name" '{.status.phase}')
        pct=$(jp "$n" "$name" '{.status.progress.percent}'); pct=${pct%\%}
        case $until in
            succeeded) [ "$phase" = Succeeded ] && return 0 ;;
            rendering*) [ "$phase" = Rendering ] && [ "${pct:-0}" -ge "${until#rendering }" ] && return 0 ;;
            *) [ "$phase" = "$until" ] && return 0 ;;
        esac
        if [ "$phase" = Failed ] && [ "$until" != Failed ]; then
            die "renderjob $n/$name failed: $(jp "$n" "$name" '{.status.conditions[?(@.type=="Failed")].message}')"
        fi
        [ $SECONDS -lt $deadline ] || die "renderjob $n/$name: not $until within $timeout s (phase ${phase:-none}, ${pct:-0} %)"
        sleep 1
    done
}

# The references: one local single-process render per scene, resolution and spp.
reference() {
    local res=$1 spp=$2 scene=${3:-$SCENE}
    local f="$out/reference-$(basename "$(dirname "$scene")")-$res-$spp.exr"
    [ -f "$f" ] || "$rf" render "$scene" --resolution "$res" --spp "$spp" --max-depth $DEPTH \
        -o "$f" --quiet >/dev/null
    echo "$f"
}

# check_image NAMESPACE NAME [RESOLUTION SPP SCENE]: fetch the job's EXR from the
# in-cluster S3 (curl's SigV4, as any S3 client) and compare it with the single-process
# render.
check_image() {
    local n=$1 name=$2 res=${3:-$RES} spp=${4:-$SPP} scene=${5:-$SCENE} url
    url=$(jp "$n" "$name" '{.status.outputUrl}')
    [ -n "$url" ] || die "renderjob $n/$name has no status.outputUrl"
    # S3 wants the payload's hash signed too (curl 7.88 does not add it): an empty one.
    curl -sf --aws-sigv4 "aws:amz:$AWS_REGION:s3" --user "$AWS_ACCESS_KEY_ID:$AWS_SECRET_ACCESS_KEY" \
        -H "x-amz-content-sha256: e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855" \
        "$AWS_ENDPOINT_URL/renders/$n/$name/$name.exr" -o "$out/$name.exr" ||
        die "cannot fetch s3://renders/$n/$name/$name.exr (outputUrl $url)"
    "$rf" compare "$(reference "$res" "$spp" "$scene")" "$out/$name.exr" --tolerance 1e-5 ||
        die "renderjob $n/$name: its image differs from the single-process render"
    echo "   $n/$name: EXR equals the single-process render (relative 1e-5)"
}

# s3_put FILE BUCKET/KEY: upload a file to the in-cluster S3 (curl's SigV4, the payload's
# hash signed).
s3_put() {
    curl -sf --aws-sigv4 "aws:amz:$AWS_REGION:s3" --user "$AWS_ACCESS_KEY_ID:$AWS_SECRET_ACCESS_KEY" \
        -H "x-amz-content-sha256: $(sha256sum "$1" | cut -d' ' -f1)" \
        -T "$1" "$AWS_ENDPOINT_URL/$2" >/dev/null || die "cannot upload $1 to s3://$2"
}

# Objects labelled with the job, in its namespace and (orchestrator Service) the chart's.
leftovers() {
    local n=$1 name=$2
    {
        kubectl -n "$n" get pods,deployments,statefulsets,services,secrets,networkpolicies \
            -l "rayfarm.dev/job=$name" -o name 2>/dev/null
        [ "$n" = "$ns" ] || kubectl -n "$ns" get services -l "rayfarm.dev/job=$name" -o name 2>/dev/null
    } | sort -u
}

# The Events of this RenderJob (by uid: an earlier job of the same name has its own).
events_of() {
    local uid
    uid=$(jp "$1" "$2" '{.metadata.uid}')
    kubectl -n "$1" get events --field-selector "involvedObject.uid=$uid" \
        -o jsonpath='{range .items[*]}{.reason}: {.message}{"\n"}{end}' 2>/dev/null || true
}

# ---- the scene ----------------------------------------------------------------------
# target/debug/rayfarm is the CLI that e2e/images.sh built (with the test build's
# features: a plain `cargo build` would rebuild the dependencies without dev features).
step "preparing $SCENE into the in-cluster S3 ($AWS_ENDPOINT_URL)"
[ -x "$rf" ] || die "$rf is missing (e2e/images.sh builds it)"
"$rf" prepare "$SCENE" --out s3://scenes/gallery

sample_memory &
sampler=$!

# ---- 1 and 7: a job, watched by kubectl and Prometheus --------------------------------
if want 1 || want 7; then
    step "Prometheus (e2e/prometheus) with the chart's PodMonitor and ServiceMonitor (kubernetes_sd_configs)"
    prometheus=$(bash e2e/prometheus/build.sh)/prometheus
    helm template rayfarm charts/rayfarm -n "$ns" --set serviceMonitor.enabled=true \
        --set serviceMonitor.interval=2s >"$out/chart.yaml"
    pki=$root/e2e/out/cluster/pki
    /usr/bin/python3 e2e/local/promcheck.py config --chart-manifests "$out/chart.yaml" \
        --api-server https://127.0.0.1:6443 --ca "$pki/ca.crt" --cert "$pki/admin.crt" \
        --key "$pki/admin.key" --out "$out/prometheus.yml" --scrape-interval 2s
    prom_port=${RAYFARM_E2E_PROMETHEUS_PORT:-9391}
    # A new pod is scraped within about 3 s of starting (discovery applied every second,
    # 2 s interval): what a worker sends before its first scrape is invisible to rate().
    "$prometheus" --config.file "$out/prometheus.yml" --storage.tsdb.path "$out/prometheus-data" \
        --scrape.discovery-reload-interval=1s \
        --web.listen-address "127.0.0.1:$prom_port" >"$out/prometheus.log" 2>&1 &
    prom=$!
    purl=http://127.0.0.1:$prom_port

    first_spp=$SPP
    step "check 1: renderjob $ns/first ($RES, $first_spp spp, 4 workers)"
    reference "$RES" "$first_spp" >/dev/null
    t1=$(date +%s)
    apply_job "$ns" first "$RES" "$first_spp"
    wait_job "$ns" first "rendering 30" 300
    step "check 7: every dashboard query returns series during the render"
    /usr/bin/python3 e2e/local/promcheck.py check --prometheus "$purl" \
        --dashboard charts/rayfarm/dashboards/rayfarm-overview.json --renderjob "$ns/first" --wait 90 --rates-nonzero
    wait_job "$ns" first succeeded 600
    t2=$(date +%s)
    grep -q ' Profiling ' "$out/first.watch" || die "kubectl get rj never showed Profiling ($out/first.watch)"
    awk '$3 == "Rendering" && $4 ~ /%$/ && $4 != "0%" && $5 + 0 > 0 { ok = 1 } END { exit !ok }' \
        "$out/first.watch" || die "kubectl get rj never showed Rendering with progress and paths/s ($out/first.watch)"
    echo "   kubectl get rj on the way (first lines of each phase):"
    awk '!seen[$3]++' "$out/first.watch" | sed 's/^/     /'
    check_image "$ns" first "$RES" "$first_spp"
    stats=$(events_of "$ns" first | sed -n 's/^Rendered: //p' | sed -n 1p)
    [ -n "$stats" ] || die "no Rendered event with the job's own totals"
    echo "   the job's own totals (Rendered event): $stats"
    step "check 7: the paths/s and bytes/s panels against the job's own totals"
    /usr/bin/python3 e2e/local/promcheck.py agree --prometheus "$purl" \
        --dashboard charts/rayfarm/dashboards/rayfarm-overview.json --renderjob "$ns/first" \
        --start "$t1" --end "$t2" --rendered-note "$stats" --tolerance 0.10
    kill "$prom" 2>/dev/null; prom=""
fi

# ---- 2: a worker pod force-deleted ----------------------------------------------------
if want 2; then
    step "check 2: a worker pod deleted with --grace-period=0 --force mid-render"
    apply_job "$ns" podkill
    wait_job "$ns" podkill "rendering 20" 300
    pod=pod/$(k get pods -l rayfarm.dev/job=podkill,app.kubernetes.io/component=worker -o jsonpath='{.items[0].metadata.name}')
    [ "$pod" != pod/ ] || die "no worker pod of podkill"
    k delete "$pod" --grace-period=0 --force 2>&1 | grep -v '^Warning' || true
    echo "   deleted $pod at $(jp "$ns" podkill '{.status.progress.percent}')"
    # And a hard death, as an OOM kill gives: SIGKILL to another worker's process (the
    # kubelet restarts the container).
    victim=$(k get pods -l rayfarm.dev/job=podkill,app.kubernetes.io/component=worker \
        -o jsonpath='{range .items[*]}{.metadata.name} {.status.containerStatuses[0].containerID}{"\n"}{end}' |
        grep -v "^${pod#pod/} " | grep containerd:// | sed -n 1p || true)
    [ -n "$victim" ] || die "no second worker pod of podkill to kill"
    sock=${RAYFARM_E2E_NODE_ROOT:-/var/lib/rayfarm-e2e}/containerd/containerd.sock
    ctr --address "$sock" -n k8s.io tasks kill -s SIGKILL "${victim#*containerd://}"
    echo "   SIGKILLed the worker of pod ${victim%% *} at $(jp "$ns" podkill '{.status.progress.percent}')"
    wait_job "$ns" podkill succeeded 600
    check_image "$ns" podkill
    # Both workers must be named: the SIGKILLed one (WorkerLost from the orchestrator,
    # WorkerFailed from the container restart), and the force-deleted one (WorkerLeft if
    # it left on SIGTERM within the 2 s the kubelet gives a forced deletion, else
    # WorkerLost). Each is its own Event, related to its pod: two WorkerLost Events of
    # one job are not folded into one series naming only the first.
    ev=$(events_of "$ns" podkill | grep "^Worker.*${victim%% *}" || true)
    [ -n "$ev" ] || die "no WorkerLost or WorkerFailed event naming ${victim%% *}: $(events_of "$ns" podkill)"
    echo "$ev" | sed 's/^/   event: /'
    ev=$(events_of "$ns" podkill | grep -E "^Worker(Left|Lost).*${pod#pod/}" || true)
    [ -n "$ev" ] || die "no WorkerLeft or WorkerLost event naming ${pod#pod/}: $(events_of "$ns" podkill)"
    echo "$ev" | sed 's/^/   event: /'
    k get events --field-selector "involvedObject.name=${pod#pod/}" --no-headers 2>/dev/null | sed 's/^/   pod event: /' || true
fi

# ---- 3: suspend and resume ------------------------------------------------------------
if want 3; then
    step "check 3: suspend mid-render, then resume"
    apply_job "$ns" pause
    wait_job "$ns" pause "rendering 20" 300
    k patch rj pause --type merge -p '{"spec":{"suspend":true}}' >/dev/null
    wait_job "$ns" pause Suspended 120
    deadline=$((SECONDS + 60))
    until [ -z "$(k get pods -l rayfarm.dev/job=pause,app.kubernetes.io/component=worker -o name)" ]; do
        [ $SECONDS -lt $deadline ] || die "suspended job pause still has worker pods: $(k get pods -l rayfarm.dev/job=pause -o name)"
        sleep 1
    done
    echo "   Suspended, no worker pod left ($(k get deploy -l rayfarm.dev/job=pause -o name | wc -l) Deployments)"
    k patch rj pause --type merge -p '{"spec":{"suspend":false}}' >/dev/null
    wait_job "$ns" pause succeeded 600
    check_image "$ns" pause
fi

# ---- 4: delete mid-render --------------------------------------------------------------
if want 4; then
    step "check 4: kubectl delete rj mid-render"
    apply_job "$ns" gone
    wait_job "$ns" gone "rendering 10" 300
    k delete rj gone --wait=false >/dev/null
    t0=$SECONDS
    until [ -z "$(leftovers "$ns" gone)" ] && ! k get rj gone >/dev/null 2>&1; do
        [ $((SECONDS - t0)) -lt 60 ] || die "60 s after kubectl delete rj gone, left: $(leftovers "$ns" gone | tr '\n' ' ')"
        sleep 1
    done
    echo "   nothing labelled rayfarm.dev/job=gone left after $((SECONDS - t0)) s"
fi

# ---- 5: two jobs at once, two namespaces ----------------------------------------------
if want 5; then
    step "check 5: two RenderJobs at once, $ns/twin-a and $other/twin-b"
    kubectl create namespace "$other" --dry-run=client -o yaml | kubectl apply -f - >/dev/null
    k get secret "$RAYFARM_E2E_S3_SECRET" -o json |
        jq 'del(.metadata.namespace, .metadata.uid, .metadata.resourceVersion, .metadata.creationTimestamp, .metadata.managedFields)' |
        kubectl -n "$other" apply -f - >/dev/null
    reference 320x200 "$SPP" >/dev/null
    apply_job "$ns" twin-a
    apply_job "$other" twin-b 320x200 "$SPP" 3
    wait_job "$ns" twin-a succeeded 900
    wait_job "$other" twin-b succeeded 900
    check_image "$ns" twin-a
    check_image "$other" twin-b 320x200 "$SPP"
fi

# ---- 6: a Redis shard pod force-deleted ------------------------------------------------
if want 6; then
    step "check 6: a Redis shard pod deleted with --grace-period=0 --force mid-render"
    apply_job "$ns" shardkill
    wait_job "$ns" shardkill "rendering 20" 300
    k delete pod shardkill-redis-0 --grace-period=0 --force 2>&1 | grep -v '^Warning' || true
    t0=$SECONDS
    wait_job "$ns" shardkill Failed 180
    msg=$(jp "$ns" shardkill '{.status.conditions[?(@.type=="Failed")].message}')
    [[ $msg == *shardkill-redis-0* ]] || die "shardkill failed, but its condition does not name the shard: $msg"
    echo "   Failed $((SECONDS - t0)) s after the kill: $msg"
    deadline=$((SECONDS + 60))
    until [ -z "$(leftovers "$ns" shardkill | grep -v '^secret/')" ]; do
        [ $SECONDS -lt $deadline ] || die "failed job shardkill left: $(leftovers "$ns" shardkill | tr '\n' ' ')"
        sleep 1
    done
    echo "   nothing of shardkill left running"
fi

# ---- 8, 9, 10: the operator replaced mid-render ---------------------------------------
# The leading operator pod (the one labelled rayfarm.dev/leader=true).
leader_pod() {
    k get pods -l app.kubernetes.io/component=operator,rayfarm.dev/leader=true \
        -o jsonpath='{.items[0].metadata.name}' 2>/dev/null || true
}
# wait_leader OLD TIMEOUT: until a pod other than OLD leads; prints how long it took.
wait_leader() {
    local old=$1 t0=$SECONDS now
    while :; do
        now=$(leader_pod)
        [ -n "$now" ] && [ "$now" != "$old" ] && { echo "$now $((SECONDS - t0))"; return 0; }
        [ $((SECONDS - t0)) -lt "$2" ] || die "no operator pod took the lead within $2 s of $old (pods: $(k get pods -l app.kubernetes.io/component=operator --no-headers 2>&1 | tr '\n' ';'))"
        sleep 1
    done
}
# resumed NAME PCT_BEFORE: the job continued (Resumed Event) rather than starting over:
# once it had shown PCT_BEFORE %, `kubectl get rj` never showed it much below again.
resumed() {
    local name=$1 before=$2 ev low
    ev=$(events_of "$ns" "$name" | grep '^Resumed: ' | head -1 || true)
    [[ $ev == *"continues from the job's journal"* ]] ||
        die "renderjob $name: no Resumed event continuing from the journal: $(events_of "$ns" "$name" | tr '\n' ';')"
    echo "   event: $ev"
    low=$(awk -v b="$before" '$3 == "Rendering" && $4 ~ /%$/ { p = $4 + 0; if (p >= b) f = 1; if (f && (m == "" || p < m)) m = p }
        END { print (m == "" ? -1 : m) }' "$out/$name.watch")
    [ "$low" -ge $((before - 5)) ] ||
        die "renderjob $name: progress fell to $low % after the handover (it was $before %): the job started over ($out/$name.watch)"
    echo "   progress after the handover never below $low % (it was $before % when the operator went)"
}
if want 8; then
    step "check 8: the operator pod deleted with --grace-period=0 --force mid-render"
    apply_job "$ns" opkill
    wait_job "$ns" opkill "rendering 25" 300
    old=$(leader_pod); [ -n "$old" ] || die "no operator pod is labelled as the leader"
    pct=$(jp "$ns" opkill '{.status.progress.percent}')
    k delete pod "$old" --grace-period=0 --force 2>&1 | grep -v '^Warning' || true
    read -r new took < <(wait_leader "$old" 120)
    echo "   deleted $old at $pct; $new leads $took s later"
    wait_job "$ns" opkill succeeded 900
    resumed opkill "${pct%\%}"
    check_image "$ns" opkill
fi
if want 9; then
    step "check 9: helm upgrade to a new operator image mid-render"
    . e2e/out/images/images.env
    new_image="${RAYFARM_IMAGE_OPERATOR%:*}:upgrade-$(date +%s)"
    ctr --address "${RAYFARM_E2E_NODE_ROOT:-/var/lib/rayfarm-e2e}/containerd/containerd.sock" -n k8s.io \
        images tag --force "$RAYFARM_IMAGE_OPERATOR" "$new_image" >/dev/null
    apply_job "$ns" upgrade
    wait_job "$ns" upgrade "rendering 25" 300
    old=$(leader_pod)
    pct=$(jp "$ns" upgrade '{.status.progress.percent}')
    helm -n "$ns" upgrade rayfarm charts/rayfarm --reuse-values \
        --set-string image.operator.tag="${new_image##*:}" --wait --timeout 5m >/dev/null
    read -r new took < <(wait_leader "$old" 120)
    [ "$(k get pod "$new" -o jsonpath='{.spec.containers[0].image}')" = "$new_image" ] ||
        die "the leader $new does not run $new_image"
    echo "   helm upgrade at $pct: $new ($new_image) leads, $took s after the upgrade returned"
    wait_job "$ns" upgrade succeeded 900
    resumed upgrade "${pct%\%}"
    check_image "$ns" upgrade
fi
if want 10; then
    step "check 10: two operator replicas; the leader force-deleted mid-render"
    helm -n "$ns" upgrade rayfarm charts/rayfarm --reuse-values --set replicas=2 --wait --timeout 5m >/dev/null
    k rollout status deployment/rayfarm --timeout 180s >/dev/null
    apply_job "$ns" standby
    wait_job "$ns" standby "rendering 25" 300
    old=$(leader_pod); [ -n "$old" ] || die "no operator pod is labelled as the leader"
    standby=$(k get pods -l app.kubernetes.io/component=operator -o jsonpath='{range .items[*]}{.metadata.name}{"\n"}{end}' | grep -v "^$old$" | head -1)
    [ -n "$standby" ] || die "no second operator replica"
    pct=$(jp "$ns" standby '{.status.progress.percent}')
    k delete pod "$old" --grace-period=0 --force 2>&1 | grep -v '^Warning' || true
    read -r new took < <(wait_leader "$old" 60)
    [ "$new" = "$standby" ] || echo "   (the Deployment's replacement $new won the Lease, not the standby $standby)"
    echo "   deleted the leader $old at $pct; $new leads $took s later"
    wait_job "$ns" standby succeeded 900
    resumed standby "${pct%\%}"
    check_image "$ns" standby
    helm -n "$ns" upgrade rayfarm charts/rayfarm --reuse-values --set replicas=1 --wait --timeout 5m >/dev/null
fi

if want 11; then
    step "check 11: a RenderJob on an unprepared .pbrt scene in S3: the prepare Job, then the render"
    src="$out/terrain-src"
    rm -rf "$src"
    "$rf" generate terrain -o "$src" --triangles 200k --tile-triangles 50k --unique 4 \
        --instances 20 >/dev/null
    files=0
    while read -r f; do
        s3_put "$src/$f" "scenes/terrain-src/$f"
        files=$((files + 1))
    done < <(cd "$src" && find . -type f | sed 's|^\./||')
    echo "   uploaded $files files of $src to s3://scenes/terrain-src/"
    prep_spec="prepare: {treeletBytes: 1Mi, resources: {memory: 1Gi}}"
    apply_job "$ns" prep 320x180 16 3 s3://scenes/terrain-src/scene.pbrt "$prep_spec"
    wait_job "$ns" prep Preparing 120
    jobs=$(k get jobs -l rayfarm.dev/job=prep -o name)
    [ -n "$jobs" ] || die "renderjob prep is Preparing but no prepare Job is labelled with it"
    echo "   Preparing: $(jp "$ns" prep '{.status.conditions[?(@.type=="Progressing")].message}')"
    wait_job "$ns" prep succeeded 600
    prepared=$(jp "$ns" prep '{.status.preparedScene}')
    [[ $prepared == s3://scenes/rayfarm-prepared/* ]] || die "renderjob prep: status.preparedScene is '$prepared'"
    events_of "$ns" prep | grep -q '^Prepared: ' || die "renderjob prep: no Prepared Event ($(events_of "$ns" prep | tr '\n' ';'))"
    echo "   $jobs prepared the scene into $prepared"
    check_image "$ns" prep 320x180 16 "$src/scene.pbrt"
    apply_job "$ns" prep-again 320x180 16 3 s3://scenes/terrain-src/scene.pbrt "$prep_spec"
    wait_job "$ns" prep-again succeeded 600
    [ "$(jp "$ns" prep-again '{.status.preparedScene}')" = "$prepared" ] ||
        die "renderjob prep-again rendered $(jp "$ns" prep-again '{.status.preparedScene}'), not $prepared"
    events_of "$ns" prep-again | grep -q '^PreparedSceneReused: ' ||
        die "renderjob prep-again: no PreparedSceneReused Event ($(events_of "$ns" prep-again | tr '\n' ';'))"
    ! grep -q Preparing "$out/prep-again.watch" || die "renderjob prep-again was Preparing: the scene was prepared again"
    echo "   prep-again reused $prepared (a PreparedSceneReused Event, never Preparing)"
    check_image "$ns" prep-again 320x180 16 "$src/scene.pbrt"
fi

if want 12; then
    step "check 12: a RenderJob with spec.plan: true stops after profiling with the plan in its status"
    apply_job "$ns" plan "$RES" "$SPP" 4 "" "plan: true"
    wait_job "$ns" plan Planned 300
    plan=$(jp "$ns" plan '{.status.plan}')
    echo "   status.plan: $plan"
    /usr/bin/python3 - "$plan" "$RES" "$SPP" <<'PY' || die "renderjob plan: status.plan is not the forecast of the job"
import json, sys
p, res, spp = json.loads(sys.argv[1]), sys.argv[2], int(sys.argv[3])
w, h = map(int, res.split("x"))
a, f = p["asked"], p["fastestAtSameCost"]
bad = []
def want(ok, what):
    if not ok:
        bad.append(what)
want(p["paths"] == w * h * spp, f"paths {p['paths']} != {w}x{h}x{spp}")
want(p["profiledPaths"] == 120 * 75, f"profiledPaths {p['profiledPaths']} != the 120x75 pass")
want(a["workers"] == 4 and "on 4 workers" in a["allocation"], f"asked: {a['workers']} workers, {a['allocation']}")
# The pods' limit is 768Mi: the allocation keeps every worker within it.
want(0 < a["workerMemoryBytes"] <= 768 << 20, f"workerMemoryBytes {a['workerMemoryBytes']}")
want(a["renderSeconds"] > 0 and a["cpuHours"] > 0, f"renderSeconds {a['renderSeconds']}, cpuHours {a['cpuHours']}")
# One treelet (every worker holds it): no ray crosses; samples go to Accum.
want(a["rayTransfers"] == 0, f"rayTransfers {a['rayTransfers']} with one treelet")
want(a["wireBytes"] > 0 and a["redisBytesPerSecond"] > 0, f"wireBytes {a['wireBytes']}")
want(a["trafficFromTrial"], "asked's traffic is not from the trial")
want(f["cpuHours"] <= a["cpuHours"] * (1 + 1e-9) and f["renderSeconds"] <= a["renderSeconds"],
     f"fastestAtSameCost {f} is not at most asked's cost and time")
for b in bad:
    print("   " + b)
sys.exit(1 if bad else 0)
PY
    [ "$(jp "$ns" plan '{.status.conditions[?(@.type=="Ready")].reason}')" = Planned ] ||
        die "renderjob plan: the Ready condition's reason is not Planned"
    [ -z "$(jp "$ns" plan '{.status.outputUrl}')" ] || die "renderjob plan: a plan has an outputUrl"
    events_of "$ns" plan | grep -q '^Planned: planned: 4 workers' ||
        die "renderjob plan: no Planned Event ($(events_of "$ns" plan | tr '\n' ';'))"
    echo "   $(events_of "$ns" plan | grep '^Planned: ')"
    deadline=$((SECONDS + 60))
    while k get pods,deployments,statefulsets -l rayfarm.dev/job=plan -o name | grep -q .; do
        [ $SECONDS -lt $deadline ] || die "renderjob plan: still running 60 s after Planned: $(k get pods,deployments,statefulsets -l rayfarm.dev/job=plan -o name | tr '\n' ' ')"
        sleep 1
    done
    ! curl -sf --aws-sigv4 "aws:amz:$AWS_REGION:s3" --user "$AWS_ACCESS_KEY_ID:$AWS_SECRET_ACCESS_KEY" \
        -H "x-amz-content-sha256: e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855" \
        "$AWS_ENDPOINT_URL/renders/$ns/plan/plan.exr" -o /dev/null || die "renderjob plan wrote an image"
    echo "   no pod, Deployment or StatefulSet of the job left; no image written"
    step "check 12: spec.plan unset: the same RenderJob renders"
    k patch rj plan --type merge -p '{"spec":{"plan":false}}' >/dev/null
    wait_job "$ns" plan succeeded 600
    check_image "$ns" plan
    [ "$(jp "$ns" plan '{.status.plan.asked.workers}')" = 4 ] || die "renderjob plan: the plan is gone from the status"
    rendered=$(events_of "$ns" plan | sed -n 's/^Rendered: //p' | sed -n 1p)
    echo "   planned: $(jp "$ns" plan '{.status.plan.asked.renderSeconds}') s, $(jp "$ns" plan '{.status.plan.asked.wireBytes}') bytes on the wire (render phase);" \
        "rendered: $rendered (profiling and render)"
    # The plan's ray transfers against the Rendered Event's count: none for the gallery's
    # one treelet, within a fifth of the measured count for a scene that sends rays.
    planned_rays=$(jp "$ns" plan '{.status.plan.asked.rayTransfers}')
    sent_rays=$(sed -n 's/.*rayTransfers=\([0-9]*\).*/\1/p' <<<"$rendered")
    [ -n "$planned_rays" ] && [ -n "$sent_rays" ] ||
        die "renderjob plan: no ray transfers in the plan ($planned_rays) or the Rendered Event ($rendered)"
    /usr/bin/python3 -c 'import sys; p, m = map(int, sys.argv[1:]); sys.exit(0 if abs(p - m) <= 0.2 * m else 1)' \
        "$planned_rays" "$sent_rays" ||
        die "renderjob plan: $planned_rays ray transfers planned, $sent_rays sent"
    echo "   ray transfers: $planned_rays planned, $sent_rays sent"
fi

if want 13; then
    step "check 13: a RenderJob with stop.timeLimit 15s and preview every 4s"
    apply_job "$ns" budget "$RES" "$SPP" 4 "" "stop: {timeLimit: 15s}
  preview: {every: 4s}"
    # A preview mid-render: preview.png under the output, a whole PNG of the film's size.
    deadline=$((SECONDS + 300))
    until [ -n "$(jp "$ns" budget '{.status.previewUrl}')" ]; do
        [ "$(jp "$ns" budget '{.status.phase}')" != Failed ] || die "renderjob budget failed: $(jp "$ns" budget '{.status.conditions[?(@.type=="Failed")].message}')"
        [ $SECONDS -lt $deadline ] || die "renderjob budget: no status.previewUrl within 300 s"
        sleep 1
    done
    pv_spp=$(jp "$ns" budget '{.status.previewSamplesPerPixel}')
    curl -sf --aws-sigv4 "aws:amz:$AWS_REGION:s3" --user "$AWS_ACCESS_KEY_ID:$AWS_SECRET_ACCESS_KEY" \
        -H "x-amz-content-sha256: e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855" \
        "$AWS_ENDPOINT_URL/renders/$ns/budget/preview.png" -o "$out/budget-preview.png" ||
        die "cannot fetch s3://renders/$ns/budget/preview.png ($(jp "$ns" budget '{.status.previewUrl}'))"
    /usr/bin/python3 - "$out/budget-preview.png" "$RES" <<'PY' || die "renderjob budget: preview.png is not a whole PNG of $RES"
import struct, sys, zlib
data, (w, h) = open(sys.argv[1], "rb").read(), map(int, sys.argv[2].split("x"))
assert data[:8] == b"\x89PNG\r\n\x1a\n", "not a PNG"
pos, size, idat, end = 8, None, b"", False
while pos < len(data):
    n, kind = struct.unpack(">I4s", data[pos:pos + 8])
    body = data[pos + 8:pos + 8 + n]
    assert zlib.crc32(kind + body) == struct.unpack(">I", data[pos + 8 + n:pos + 12 + n])[0], f"{kind} CRC"
    if kind == b"IHDR":
        size = struct.unpack(">II", body[:8])
    elif kind == b"IDAT":
        idat += body
    elif kind == b"IEND":
        end = True
    pos += 12 + n
assert size == (w, h), f"{size} is not {w}x{h}"
assert end, "no IEND: cut short"
zlib.decompress(idat)
print(f"   preview.png: a whole {w}x{h} PNG")
PY
    echo "   preview at $pv_spp samples a pixel, while $(jp "$ns" budget '{.status.phase}')"
    wait_job "$ns" budget succeeded 600
    reached=$(jp "$ns" budget '{.status.samplesPerPixel}')
    [ "$(jp "$ns" budget '{.status.stoppedBy}')" = TimeLimit ] ||
        die "renderjob budget: stoppedBy is '$(jp "$ns" budget '{.status.stoppedBy}')', not TimeLimit (reached $reached of $SPP)"
    [ -n "$reached" ] && [ "$reached" -ge 1 ] && [ "$reached" -lt "$SPP" ] ||
        die "renderjob budget: samplesPerPixel '$reached' is not within 1..$SPP"
    echo "   stopped by the time limit at $reached of $SPP samples a pixel"
    check_image "$ns" budget "$RES" "$reached"
    step "check 13: a RenderJob with stop.noise 0.05"
    apply_job "$ns" noisy "$RES" "$SPP" 4 "" "stop: {noise: 0.05}"
    wait_job "$ns" noisy succeeded 600
    reached=$(jp "$ns" noisy '{.status.samplesPerPixel}')
    estimated=$(jp "$ns" noisy '{.status.estimatedError}')
    [ "$(jp "$ns" noisy '{.status.stoppedBy}')" = Noise ] ||
        die "renderjob noisy: stoppedBy is '$(jp "$ns" noisy '{.status.stoppedBy}')', not Noise (reached $reached of $SPP)"
    [ -n "$reached" ] && [ "$reached" -ge 2 ] && [ "$reached" -lt "$SPP" ] ||
        die "renderjob noisy: samplesPerPixel '$reached' is not within 2..$SPP"
    /usr/bin/python3 -c "import sys; sys.exit(not 0 < float('$estimated') <= 0.05)" ||
        die "renderjob noisy: estimatedError '$estimated' is not within (0, 0.05]"
    echo "   stopped by the noise target at $reached of $SPP samples a pixel (estimated error $estimated)"
    check_image "$ns" noisy "$RES" "$reached"
fi

kill "$sampler" 2>/dev/null; sampler=""
memory_report
