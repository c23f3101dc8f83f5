#!/usr/bin/env bash
# Reproduces the default model (models/yaw.onnx): the small modern network with the 25-bin head
# on the whole 70° frame (preset small-bins-full-frame), trained on view sets recorded at that
# input geometry in tunnel, rooms and hall worlds (training seeds below 10,000 only), then
# optionally iterated DAgger rounds: in round r the current model flies each control step with
# probability beta_r (rising from 0.3 to 1 over the rounds) and the oracle otherwise, in fresh
# training worlds of every family (`sim-eval --collect --network-share`); every picture is
# labelled with the oracle's visible target, all rounds' pictures are kept, and training
# continues from the previous round's weights for one more epoch.
#
#   scripts/train-default.sh [OUT_DIR] [TUNNELS] [EPOCHS] [DAGGER_ROUNDS] [DAGGER_WORLDS] [STOP_AFTER]
#
# Defaults: runs/default, 150 nominal tunnels (+ 60 under mixed conditions, ROOMS rooms (env,
# default 180: E5 in docs/EXPERIMENTS.md; seeds 1000-1539, then from 3000 for more than 540, clear
# of the DAgger worlds 2000-2499; at most 2540), HALLS halls (env, default 60; seeds from 1000)),
# labels whose visible target lies at most RANGE cm along the route (env, default 75: E12),
# the learning rate's SCHEDULE (env, exponential or cosine; see `tello-yaw train --help`), the
# network's ARCH (env, a preset name or an Arch JSON file; default small-bins-full-frame),
# 2 epochs, 0 DAgger rounds, 40 collection worlds per family and round; STOP_AFTER (default
# DAGGER_ROUNDS) ends after that round of the schedule. The shipped model is
# `scripts/train-default.sh runs/default 150 2 4 40 1`: round 1 of a 4-round schedule (beta 0.3).
# About 15 minutes on 2 idle cores without DAgger; each round adds ~15 minutes. Interrupted steps
# resume (view sets and collections are kept, training continues from its checkpoint), and a
# later call with a larger STOP_AFTER goes on from there. The last line names the model.
set -euo pipefail
out=${1:-runs/default}
tunnels=${2:-150}
epochs=${3:-2}
rounds=${4:-0}
dworlds=${5:-40}
stop_after=${6:-$rounds}
rooms=${ROOMS:-180}
halls=${HALLS:-60}
range=${RANGE:-75}
schedule=${SCHEDULE:-exponential}
arch=${ARCH:-small-bins-full-frame}
bin=${TELLO_YAW:-target/release/tello-yaw}
[ -x "$bin" ] || cargo build --release
views=$out/views
mkdir -p "$views"
export MALLOC_MMAP_THRESHOLD_=4294967296 MALLOC_TRIM_THRESHOLD_=8589934592 MALLOC_TOP_PAD_=268435456

# Conditions of the mixed tunnels, by seed: nominal, mixed (dark, glare, soot, fog), texture-poor.
cond_of() {
  case $(( $1 % 5 )) in
    0|1) echo nominal ;;
    2|3) echo mixed ;;
    *) echo texture-poor ;;
  esac
}
record() { # family first count conditions(nominal|cycle) dir
  local fam=$1 first=$2 count=$3 conds=$4 dir=$5 s cond
  for s in $(seq "$first" $((first + count - 1))); do
    [ -f "$dir/views-$fam-$s/views.json" ] && continue
    cond=nominal
    [ "$conds" = cycle ] && cond=$(cond_of "$s")
    "$bin" world record --geometry flight --family "$fam" --seed "$s" --arch "$arch" \
      --condition "$cond" --target-range "$range" --out "$dir" >/dev/null
  done
}
record tunnel 1000 "$tunnels" nominal "$views/tunnel"
record tunnel 1200 60 cycle "$views/tunnel-mixed"
if [ "$rooms" -gt 2540 ]; then
  echo "ROOMS=$rooms: at most 2540 (seeds 1000-1539 and 3000-4999; 5000 up are for development and checks)" >&2
  exit 2
fi
record rooms 1000 $((rooms < 540 ? rooms : 540)) nominal "$views/rooms"
[ "$rooms" -gt 540 ] && record rooms 3000 $((rooms - 540)) nominal "$views/rooms"
record hall 1000 "$halls" nominal "$views/hall"
data=(--data "$views/tunnel" --data "$views/tunnel-mixed" --data "$views/rooms" --data "$views/hall")

train() { # dir epochs
  "$bin" train "${data[@]}" --arch "$arch" --epochs "$2" --out "$1" --resume \
    --schedule "$schedule" \
    >> "$1.log" 2>&1 || { tail -20 "$1.log" >&2; exit 1; }
}
mkdir -p "$out/round-0"
train "$out/round-0" "$epochs"
model=$out/round-0/yaw.onnx
for r in $(seq 1 "$stop_after"); do
  beta=$(awk -v r="$r" -v n="$rounds" 'BEGIN { printf "%.3f", (n <= 1) ? 1 : 0.3 + 0.7 * (r - 1) / (n - 1) }')
  for fam in tunnel rooms hall; do
    col=$out/collect-$r-$fam
    # Training seeds of their own (2000 + 100 r ..), never the check seeds (>= 10,000).
    [ -f "$col/views.json" ] || "$bin" sim-eval --family "$fam" --condition mixed \
      --worlds "$dworlds" --seed $((2000 + 100 * r)) --policy model --model "$model" \
      --network-share "$beta" --target-range "$range" --threads 2 --collect "$col" --json > "$col.json"
    data+=(--data "$col")
  done
  mkdir -p "$out/round-$r"
  [ -f "$out/round-$r/checkpoint.json" ] || cp "$out/round-$((r - 1))/checkpoint.json" "$out/round-$r/"
  train "$out/round-$r" $((epochs + r))
  model=$out/round-$r/yaw.onnx
done
echo "final model: $model"
