#!/usr/bin/env bash
# The operator's memory at a film resolution, for its memory limit (the chart's
# `resources`): one RenderJob through `rayfarm-operator local` at WxH and SPP samples per
# pixel, the operator in a memory cgroup (v1) limited to LIMIT, its children (workers,
# Redis shards) moved out of that cgroup as they start. Prints the operator's peak RSS,
# the cgroup's peak, each Redis shard's peak RSS and the Accum workers'; fails if the job
# fails (an operator over its limit is killed by the kernel, like a pod's container).
#
#   bench/film-memory.sh [WxH] [LIMIT] [SPP]     (default 7680x4320 3G 1)
#
# Needs root (a cgroup under /sys/fs/cgroup/memory), redis-server on PATH, and the debug
# binaries (`cargo build -p rayfarm -p rayfarm-operator -p rayfarm-worker`). The scene
# is the bundled subdiv gallery, prepared into $RAYFARM_BENCH_DIR (default
# /tmp/rayfarm-film-memory).
set -euo pipefail
res=${1:-7680x4320}
limit=${2:-3G}
spp=${3:-1}
w=${res%x*}
h=${res#*x}
root=$(cd "$(dirname "$0")/.." && pwd)
bin=$root/target/debug
work=${RAYFARM_BENCH_DIR:-/tmp/rayfarm-film-memory}
cg=/sys/fs/cgroup/memory/rayfarm-film-memory-$$
mkdir -p "$work"
for b in rayfarm rayfarm-operator rayfarm-worker; do
  [ -x "$bin/$b" ] || { echo "missing $bin/$b: cargo build -p $b" >&2; exit 2; }
done
if [ ! -f "$work/scene/manifest.json" ]; then
  "$bin/rayfarm" prepare "$root/examples/subdiv-gallery/scene.pbrt" --out "$work/scene" >/dev/null
fi
rm -rf "$work/out" "$work/logs" "$work/state"
cat >"$work/job.yaml" <<EOF
apiVersion: rayfarm.dev/v1alpha1
kind: RenderJob
metadata:
  name: film-memory
spec:
  scene: $work/scene
  output: $work/out
  resolution: {width: $w, height: $h}
  samplesPerPixel: $spp
  maxDepth: 5
  workers: 3
  rayQueue: {workersPerShard: 2}
  profiling: {width: 64, height: 40}
EOF

mkdir "$cg"
echo "$limit" >"$cg/memory.limit_in_bytes"
cleanup() {
  [ -n "${op:-}" ] && kill "$op" 2>/dev/null || true
  sleep 0.5
  rmdir "$cg" 2>/dev/null || true
}
trap cleanup EXIT
# The operator starts in the cgroup (the subshell joins it, then execs).
(echo "$BASHPID" >"$cg/cgroup.procs" && exec "$bin/rayfarm-operator" local --job "$work/job.yaml" \
  --log-dir "$work/logs" --state-dir "$work/state" >"$work/operator.out" 2>"$work/operator.log") &
op=$!
declare -A peak name redis_peak redis_keys
t0=$(date +%s.%N)
while kill -0 "$op" 2>/dev/null; do
  for c in $(pgrep -P "$op" || true); do
    # Children are the job's, not the operator's: out of the cgroup at once.
    if grep -qx "$c" "$cg/cgroup.procs" 2>/dev/null; then
      echo "$c" >/sys/fs/cgroup/memory/cgroup.procs 2>/dev/null || true
    fi
    hwm=$(awk '/^VmHWM/ {print $2}' "/proc/$c/status" 2>/dev/null || echo 0)
    [ -n "$hwm" ] || hwm=0
    [ -n "${name[$c]:-}" ] || name[$c]=$(tr '\0' ' ' <"/proc/$c/cmdline" 2>/dev/null | cut -c1-70 || true)
    if [ "${peak[$c]:-0}" -lt "$hwm" ]; then peak[$c]=$hwm; fi
  done
  # Each shard's own count (used_memory_peak: what Redis allocated, not its RSS), from
  # the state file's token and ports, about once a second.
  n=$((${n:-0} + 1))
  if [ $((n % 20)) -eq 0 ] && [ -f "$work/state/local-film-memory.json" ]; then
    read -r token ports < <(python3 -c 'import json,sys; s=json.load(open(sys.argv[1])); print(s["token"], " ".join(str(p) for _, p in s["shards"]))' "$work/state/local-film-memory.json" 2>/dev/null || echo "- -")
    for port in $ports; do
      [ "$port" = - ] && continue
      used=$(redis-cli -p "$port" -a "$token" --no-auth-warning info memory 2>/dev/null | awk -F: '/^used_memory_peak:/ {print int($2 / 1048576)}')
      keys=$(redis-cli -p "$port" -a "$token" --no-auth-warning dbsize 2>/dev/null || echo 0)
      [ -n "$used" ] && redis_peak[$port]=$used && redis_keys[$port]=$keys
    done
  fi
  sleep 0.05
done
rc=0
wait "$op" || rc=$?
t1=$(date +%s.%N)
echo "film ${w}x${h} at $spp spp, operator limited to $limit: exit $rc in $(echo "$t1 - $t0" | bc) s"
grep -o 'peak_rss_mib=[0-9]*' "$work/operator.log" | sed 's/^/operator /' || echo "operator: no peak logged (killed?)"
echo "operator cgroup peak (RSS + page cache): $(( $(cat "$cg/memory.max_usage_in_bytes") >> 20 )) MiB, OOM kills: $(awk '/oom_kill / {print $2}' "$cg/memory.oom_control" 2>/dev/null || echo ?)"
for c in "${!peak[@]}"; do
  echo "child $c peak RSS $(( peak[$c] >> 10 )) MiB: ${name[$c]}"
done | sort -k2
for port in "${!redis_peak[@]}"; do
  echo "shard :$port used_memory_peak ${redis_peak[$port]} MiB (keys at the last look: ${redis_keys[$port]})"
done
if [ "$rc" -ne 0 ]; then
  tail -5 "$work/operator.log" >&2
  exit "$rc"
fi
ls -l "$work/out"
