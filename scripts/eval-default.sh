#!/usr/bin/env bash
# The closed-loop and offline checks of a model on held-out worlds (seeds from 10,000 up,
# never used for training or tuning): 100 flights per family and policy, one start per world,
# at the defaults (70° camera, 30 cm/s, 120 ms latency, 3 cm/s drift) and at zero latency, and
# `eval` on tunnel and rooms view sets at the flight geometry.
#
#   scripts/eval-default.sh [MODEL] [OUT_DIR] [WORLDS]
#
# Writes OUT_DIR/<family>[-<condition>]-<policy>[-lat0].json, OUT_DIR/offline-<family>.json and
# OUT_DIR/summary.md (success with its 95 % Wilson interval per cell). The offline view sets are
# recorded at the model's own input geometry (its sidecar's architecture), and the oracle and
# the labels use its training labels' target range (`label_target_range_cm`). POLICIES (default
# "model straight oracle") and LATENCY0 (default 1: also fly the model at 0 ms) choose the cells;
# THREADS (default 1) flies that many worlds at once.
set -euo pipefail
model=${1:-models/yaw.onnx}
out=${2:-runs/eval}
worlds=${3:-100}
bin=${TELLO_YAW:-target/release/tello-yaw}
[ -x "$bin" ] || cargo build --release
mkdir -p "$out"
seed=10000
policies=${POLICIES:-model straight oracle}
threads=${THREADS:-1}
# The model's architecture, so that the offline view sets are made at its input geometry.
arch_file=$out/arch.json
python3 -c 'import json,sys; a=json.load(open(sys.argv[1]))["architecture"]; json.dump(a,open(sys.argv[2],"w")) if isinstance(a,dict) else open(sys.argv[2],"w").write(json.dumps(a))' \
  "${model%.onnx}.json" "$arch_file"
arch_arg=(--arch "$arch_file")
grep -q '^"' "$arch_file" && arch_arg=()   # a sidecar from before the Arch: the default geometry
# The offline sets carry the model's own labels: its training range (150 cm before sidecars said).
range=$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1])).get("label_target_range_cm", 150))' "${model%.onnx}.json")
cell() { # family condition policy extra-args...
  local fam=$1 cond=$2 pol=$3; shift 3
  local name="$fam${cond:+-$cond}-$pol$*"
  name=${name// /}
  name=${name//--latency0/-lat0}
  [ -s "$out/$name.json" ] && return 0
  "$bin" sim-eval --family "$fam" ${cond:+--condition "$cond"} --worlds "$worlds" --seed "$seed" \
    --policy "$pol" --model "$model" --target-range "$range" --threads "$threads" "$@" \
    --json > "$out/$name.json"
}
for fam in tunnel rooms hall maze; do
  for pol in $policies; do cell "$fam" "" "$pol"; done
  [ "${LATENCY0:-1}" = 1 ] && cell "$fam" "" model --latency 0
done
for pol in $policies; do cell tunnel mixed "$pol"; done
for fam in tunnel rooms; do
  d="$out/views-$fam"
  if [ ! -d "$d" ]; then
    for s in $(seq "$seed" $((seed + 19))); do
      "$bin" world record --family "$fam" --seed "$s" --out "$d" --split test "${arch_arg[@]}" \
        --target-range "$range" >/dev/null
    done
  fi
  [ -s "$out/offline-$fam.json" ] || "$bin" eval --model "$model" --data "$d" --json > "$out/offline-$fam.json"
done
python3 - "$out" <<'PY'
import json, glob, os, sys
out = sys.argv[1]
rows = []
for f in sorted(glob.glob(os.path.join(out, "*.json"))):
    name = os.path.basename(f)[:-5]
    r = json.load(open(f))
    if name.startswith("offline-"):
        o = r[0]["overall"]
        rows.append(f"| {name} | offline | n {o['n']} | RMSE {o['rmse_deg']:.1f}° | R² {o['r2']:.3f} |")
    else:
        lo, hi = r["success_ci95"]
        rows.append(f"| {name} | {r['flights']} flights | success {100*r['success_rate']:.0f} % "
                    f"({100*lo:.0f}-{100*hi:.0f}) | crashes {r['crash_places']} | "
                    f"collision-free {r['mean_collision_free_distance_cm']/100:.1f} m |")
open(os.path.join(out, "summary.md"), "w").write("\n".join(rows) + "\n")
print("\n".join(rows))
PY
