#!/usr/bin/env bash
# The paper's experiment (Table II): the nine variants trained on one dataset directory, each
# evaluated on the drone-only test split, plus the 3-class sanity check over several seeds.
#
#   scripts/experiment.sh DATASET_DIR [OUT_DIR] [RECIPE] [SEEDS]
#
# DATASET_DIR: a directory with manifest.json (docs/DATASET.md), e.g. the procedural worlds.
# OUT_DIR (default runs/experiment), RECIPE fast|paper (default fast), SEEDS per variant (default 1).
# Writes OUT_DIR/<variant>/... (checkpoints, yaw.onnx + sidecar, summary.json), OUT_DIR/table2.md,
# OUT_DIR/eval.json, scatter plots in OUT_DIR/plots, and OUT_DIR/class3/ for the sanity check.
# Interrupted runs continue where they stopped (--resume). Then copy the best model to models/yaw.onnx
# (+ .json) and the table into docs/RESULTS.md.
set -euo pipefail
data=${1:?usage: scripts/experiment.sh DATASET_DIR [OUT_DIR] [RECIPE] [SEEDS]}
out=${2:-runs/experiment}
recipe=${3:-fast}
seeds=${4:-1}
bin=${TELLO_YAW:-target/release/tello-yaw}
if [ ! -x "$bin" ]; then
  cargo build --release
fi
mkdir -p "$out"
export RAYON_NUM_THREADS=1
# Keep big buffers in the allocator instead of page-faulting them back every step (~30 %, docs/PERFORMANCE.md).
export MALLOC_MMAP_THRESHOLD_=4294967296 MALLOC_TRIM_THRESHOLD_=8589934592 MALLOC_TOP_PAD_=268435456
variants="tanh relu relu-dropout0.2 relu-dropout0.3 relu-dropout0.5 relu-bn leaky0.01 leaky0.05 leaky0.1"
models=()
for v in $variants; do
  "$bin" train --data "$data" --variant "$v" --recipe "$recipe" --seed 1 --seeds "$seeds" \
    --out "$out/$v" --resume 2>&1 | tee "$out/$v.log"
  if [ "$seeds" -gt 1 ]; then models+=(--model "$out/$v/seed-1/yaw.onnx"); else models+=(--model "$out/$v/yaw.onnx"); fi
done
"$bin" eval "${models[@]}" --data "$data" --plots "$out/plots" > "$out/table2.md"
"$bin" eval "${models[@]}" --data "$data" --json > "$out/eval.json"
# 3-class sanity check (the paper: best 0.9201, mean of 10 runs 0.9099).
"$bin" train --data "$data" --variant leaky0.05-class3 --recipe "$recipe" --seed 1 --seeds 10 \
  --out "$out/class3" --resume 2>&1 | tee "$out/class3.log"
echo "Table II: $out/table2.md"
