#!/usr/bin/env bash
# Side-by-side inference benchmark, same sitting: tract in each rewrite configuration and
# onnxruntime (1 thread), interleaved, ROUNDS rounds of 1001 passes each.
# usage: scripts/bench-compare.sh [MODEL] [ROUNDS]   (needs: pip install onnxruntime numpy)
set -euo pipefail
cd "$(dirname "$0")/.."
M=${1:-models/yaw-untrained.onnx}
ROUNDS=${2:-3}
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-target}
cargo build --release --example model_bench >/dev/null
B=$CARGO_TARGET_DIR/release/examples/model_bench
OFF="--no-act-after-pool --no-custom-pool --no-flat-conv --direct-k 0"
declare -A CFG=(
  [1-stock]="stock"
  [2-act-after-pool]="fast --no-custom-pool --no-flat-conv --direct-k 0"
  [3-act+pool-op]="fast --no-flat-conv --direct-k 0"
  [4-act+pool-op+direct-conv12]="fast --no-flat-conv"
  [5-flat-conv+fused-pool-act]="fast"
  [6-flat+banding-256K]="fast --band-bytes 262144"
)
: "$OFF"
for r in $(seq "$ROUNDS"); do
  for k in $(printf '%s\n' "${!CFG[@]}" | sort); do
    # shellcheck disable=SC2086
    line=$($B "$M" ${CFG[$k]} --runs 1001 | head -1)
    p50=$(sed -E 's/.*p50 ([0-9.]+).*/\1/' <<<"$line")
    min=$(sed -E 's/.*min ([0-9.]+).*/\1/' <<<"$line")
    echo "round $r  $k  p50 $p50 ms  min $min ms"
  done
  python3 scripts/bench-onnxruntime.py "$M" |
    python3 -c "import json,sys; d=json.load(sys.stdin); print('round $r  0-onnxruntime  p50 %.3f ms  min %.3f ms' % (d['p50_ms'], d['min_ms']))"
done
