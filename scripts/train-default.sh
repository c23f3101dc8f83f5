#!/usr/bin/env bash
# Reproduces the default model (models/yaw.onnx): view sets at the flight camera's geometry
# recorded in tunnel, rooms and hall worlds (training seeds below 10,000 only), a first
# training run, then DAgger rounds: fly the current model in training worlds with
# `sim-eval --collect` (its inputs labelled with the oracle's visible target) and continue
# training from the previous round's weights on everything collected so far.
#
#   scripts/train-default.sh [OUT_DIR] [WORLDS_PER_FAMILY] [EPOCHS] [DAGGER_ROUNDS]
#
# Defaults: runs/default, 120 worlds per family, 8 epochs, 2 DAgger rounds (about 1.5 h on 2 cores).
# Interrupted steps resume (view sets are kept, training continues from its checkpoint).
set -euo pipefail
out=${1:-runs/default}
worlds=${2:-120}
epochs=${3:-8}
rounds=${4:-2}
bin=${TELLO_YAW:-target/release/tello-yaw}
if [ ! -x "$bin" ]; then
  cargo build --release
fi
mkdir -p "$out/views"
export RAYON_NUM_THREADS=1
export MALLOC_MMAP_THRESHOLD_=4294967296 MALLOC_TRIM_THRESHOLD_=8589934592 MALLOC_TOP_PAD_=268435456
# Conditions of the training worlds: nominal, mixed (dark, glare, soot, fog), texture-poor.
cond_of() {
  case $(( $1 % 5 )) in
    0|1) echo nominal ;;
    2|3) echo mixed ;;
    *) echo texture-poor ;;
  esac
}
for fam in tunnel rooms hall; do
  for k in $(seq 0 $((worlds - 1))); do
    seed=$((1000 + k))
    dir="$out/views/views-$fam-$seed"
    [ -f "$dir/views.json" ] && continue
    "$bin" world record --geometry flight --family "$fam" --condition "$(cond_of "$k")" \
      --seed "$seed" --out "$out/views" >/dev/null
  done
done
data=(--data "$out/views")
"$bin" train "${data[@]}" --variant leaky0.05 --recipe fast --epochs "$epochs" \
  --out "$out/round-0" --resume 2>&1 | tee -a "$out/round-0.log"
model="$out/round-0/yaw.onnx"
for r in $(seq 1 "$rounds"); do
  for fam in tunnel rooms hall; do
    col="$out/collect-$r-$fam"
    if [ ! -f "$col/views.json" ]; then
      # Training seeds of their own (2000+), never the check seeds (>= 10,000).
      "$bin" sim-eval --family "$fam" --condition mixed --worlds 60 --seed $((2000 + 100 * r)) \
        --policy model --model "$model" --collect "$col" --json > "$col.json"
    fi
    data+=(--data "$col")
  done
  # Continue from the previous round's weights with the new data (half as many epochs).
  mkdir -p "$out/round-$r"
  [ -f "$out/round-$r/checkpoint.json" ] || cp "$out/round-$((r - 1))/checkpoint.json" "$out/round-$r/"
  "$bin" train "${data[@]}" --variant leaky0.05 --recipe fast \
    --epochs $(( epochs + r * ((epochs + 1) / 2) )) \
    --out "$out/round-$r" --resume 2>&1 | tee -a "$out/round-$r.log"
  model="$out/round-$r/yaw.onnx"
done
echo "final model: $model"
