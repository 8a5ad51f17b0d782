#!/usr/bin/env bash
# What `rayfarm plan --embedded` predicts against what `rayfarm render --workers N`
# then measures (the median of three renders), on the shared scenes and a generated terrain (docs/benchmarks.md,
# "Planning a render"). Usage: bench/plan-accuracy.sh [RAYFARM] [SCENES_DIR]
set -euo pipefail
R=${1:-target/debug/rayfarm}
S=${2:-../shared/scenes}
W=$(mktemp -d)
trap 'rm -rf "$W"' EXIT
"$R" generate terrain --triangles 1M --tile-triangles 250k -o "$W/terrain" >/dev/null
printf '| scene | workers | treelets | spp | time predicted / measured (s) [measured range] | ray transfers predicted / measured | wire bytes predicted / measured |\n|---|---|---|---|---|---|---|\n'
while read -r name scene workers spp res treelet; do
  common=(--spp "$spp" --resolution "$res" --treelet-bytes "$treelet")
  "$R" plan "$scene" --workers "$workers" --embedded --json "${common[@]}" >"$W/plan.json" 2>/dev/null
  # Three renders: the median of each figure (times here spread by ±20 %).
  for i in 1 2 3; do
    "$R" render "$scene" --workers "$workers" --quiet --stats "$W/stats$i.json" -o "$W/out.exr" "${common[@]}"
  done
  python3 - "$name" "$workers" "$W/plan.json" "$W"/stats{1,2,3}.json <<'PY'
import json, statistics, sys
name, workers, plan, *stats = sys.argv[1:]
p = json.load(open(plan))["asked"]
runs = [json.load(open(f)) for f in stats]
s = runs[0]
r = {k: statistics.median(x["render"][k] for x in runs)
     for k in ("seconds", "ray_transfers", "bytes_compressed")}
def cell(a, b, fmt):
    err = (a / b - 1) * 100 if b else 0.0
    return f"{fmt.format(a)} / {fmt.format(b)} ({err:+.0f} %)" if b else f"{fmt.format(a)} / {fmt.format(b)}"
times = sorted(x["render"]["seconds"] for x in runs)
print(f"| {name} | {workers} | {s['treelets']} | {s['spp']} | {cell(p['render_seconds'], r['seconds'], '{:.2f}')} [{times[0]:.2f}–{times[-1]:.2f}] | "
      f"{cell(p['ray_transfers'], r['ray_transfers'], '{:.0f}')} | {cell(p['wire_bytes'], r['bytes_compressed'], '{:.0f}')} |")
PY
done <<EOF2
bmw-m6 $S/bmw-m6/scene.pbrt 4 16 320x180 8MiB
killeroo-simple $S/killeroo-simple/scene.pbrt 2 32 256x256 256KiB
cornell-box $S/cornell-box/scene.pbrt 2 64 128x128 256KiB
veach-mis $S/veach-mis/scene.pbrt 2 32 256x192 256KiB
terrain-1M $W/terrain/scene.pbrt 2 32 320x180 8MiB
terrain-1M $W/terrain/scene.pbrt 4 32 320x180 4MiB
EOF2
