#!/usr/bin/env bash
# One experiment of the policy work in one command, on development seeds only (below 10,000):
# record view sets at the network's input geometry (reused when present), train, optionally run
# DAgger rounds, then judge the model offline (`eval` on unseen development view sets, split by
# whether the target lies inside the picture) and in closed loop (`sim-eval`, one flight per
# world, default latency and drift, 95 % intervals). About 20-30 minutes on 2 cores at the
# defaults.
#
#   scripts/dev-loop.sh NAME [ARCH] [FAMILIES] [WORLDS] [EPOCHS] [FLIGHTS] [ROUNDS] [-- TRAIN_ARGS...]
#
#   NAME      the experiment; everything goes to runs/exp/NAME (re-running resumes)
#   ARCH      preset or Arch JSON file (default small-bins-full-frame)
#   FAMILIES  quoted list of world families to train and fly in (default "tunnel")
#   WORLDS    training worlds per family, seeds 1000.. (default 150)
#   EPOCHS    training epochs (default 2)
#   FLIGHTS   development flights per family, seeds 5000.. (default 100)
#   ROUNDS    DAgger rounds after the first training (default 0): in round r the network flies
#             each control step with probability beta_r (rising from 0.3 to 1 over the rounds)
#             and the oracle otherwise, in 60 fresh training worlds per family (seeds
#             2000 + 100 r ..); every picture is labelled by the oracle, all rounds' pictures are
#             kept, and training continues from the previous round for one more epoch.
#   TRAIN_ARGS  passed to `tello-yaw train` (e.g. --lr 3e-3 --batch 32)
#
# Environment: RUNS (default runs) is where runs/exp and runs/views go; DAGGER_WORLDS (default
# 60) the collection worlds per family and round; TEST_WORLDS (default min(WORLDS, 20)) the
# offline test view sets per family; RANGE (default 75) how far along the route the labels'
# visible target may lie, cm (`world record --target-range`; each range gets view sets of its
# own); TELLO_YAW the binary.
#
# Writes runs/exp/NAME/summary.txt: one line per family (success, interval, crash places) and
# the offline split; paste it with the one change into docs/EXPERIMENTS.md.
set -euo pipefail
name=${1:?usage: scripts/dev-loop.sh NAME [ARCH] [FAMILIES] [WORLDS] [EPOCHS] [FLIGHTS] [ROUNDS] [-- TRAIN_ARGS...]}
shift
arch=small-bins-full-frame; families=tunnel; worlds=150; epochs=2; flights=100; rounds=0
for v in arch families worlds epochs flights rounds; do
  [ $# -gt 0 ] && [ "$1" != "--" ] || break
  printf -v "$v" '%s' "$1"
  shift
done
[ "${1:-}" = "--" ] && shift
train_args=("$@")
bin=${TELLO_YAW:-target/release/tello-yaw}
[ -x "$bin" ] || cargo build --release
runs=${RUNS:-runs}
out=$runs/exp/$name
range=${RANGE:-75}
views=$runs/views/$(basename "$arch" .json)-range$range
dworlds=${DAGGER_WORLDS:-60}
tworlds=${TEST_WORLDS:-$(( worlds < 20 ? worlds : 20 ))}
mkdir -p "$out"
export RAYON_NUM_THREADS=1
export MALLOC_MMAP_THRESHOLD_=4294967296 MALLOC_TRIM_THRESHOLD_=8589934592 MALLOC_TOP_PAD_=268435456

record() { # family first count split-or-empty dir
  local fam=$1 first=$2 count=$3 split=$4 dir=$5
  for s in $(seq "$first" $((first + count - 1))); do
    [ -f "$dir/views-$fam-$s/views.json" ] && continue
    "$bin" world record --geometry flight --family "$fam" --seed "$s" --arch "$arch" \
      ${split:+--split "$split"} --target-range "$range" --out "$dir" >/dev/null
  done
}
data=()
for fam in $families; do
  record "$fam" 1000 "$worlds" "" "$views/$fam"
  # Unseen development worlds for the offline figures (never trained on).
  record "$fam" 9000 "$tworlds" test "$views/$fam-test"
  data+=(--data "$views/$fam")
done

train() { # out epochs data...
  local dir=$1 ep=$2; shift 2
  "$bin" train "$@" --arch "$arch" --epochs "$ep" --out "$dir" --resume "${train_args[@]}" \
    > "$dir.log" 2>&1 || { tail -20 "$dir.log" >&2; exit 1; }
}
mkdir -p "$out/round-0"
train "$out/round-0" "$epochs" "${data[@]}"
model=$out/round-0/yaw.onnx
for r in $(seq 1 "$rounds"); do
  beta=$(awk -v r="$r" -v n="$rounds" 'BEGIN { printf "%.3f", (n <= 1) ? 1 : 0.3 + 0.7 * (r - 1) / (n - 1) }')
  for fam in $families; do
    col=$out/collect-$r-$fam
    [ -f "$col/views.json" ] || "$bin" sim-eval --family "$fam" --worlds "$dworlds" \
      --seed $((2000 + 100 * r)) --policy model --model "$model" --network-share "$beta" \
      --collect "$col" --json > "$col.json"
  done
  for k in $(seq 1 "$r"); do for fam in $families; do data+=(--data "$out/collect-$k-$fam"); done; done
  mkdir -p "$out/round-$r"
  [ -f "$out/round-$r/checkpoint.json" ] || cp "$out/round-$((r - 1))/checkpoint.json" "$out/round-$r/"
  train "$out/round-$r" $((epochs + r)) "${data[@]}"
  model=$out/round-$r/yaw.onnx
done

: > "$out/summary.txt"
num() { grep -m1 "\"$2\"" "$1" | sed 's/.*: *//; s/,$//'; }
for fam in $families; do
  j=$out/simeval-$fam.json
  [ -s "$j" ] || "$bin" sim-eval --family "$fam" --worlds "$flights" --seed 5000 --starts 1 \
    --policy model --model "$model" --json > "$j"
  ci=$(tr -d '\n ' < "$j" | sed 's/.*"success_ci95":\[\([^]]*\)\].*/\1/')
  places=$(tr -d '\n ' < "$j" | sed 's/.*"crash_places":{\([^}]*\)}.*/\1/')
  o=$out/offline-$fam.json
  [ -s "$o" ] || "$bin" eval --model "$model" --data "$views/$fam-test" --json > "$o"
  flat=$(tr -d '\n ' < "$o")
  inside=$(echo "$flat" | sed -n 's/.*"inside":{[^}]*"rmse_deg":\([0-9.e+-]*\).*/\1/p')
  r2=$(echo "$flat" | sed -n 's/.*"overall":{[^}]*"r2":\([0-9.e+-]*\).*/\1/p')
  side=$(echo "$flat" | sed -n 's/.*"side_accuracy":\([0-9.e+-]*\).*/\1/p')
  echo "$name $fam: success $(num "$j" success_rate) (95 % CI $ci) of $(num "$j" flights) flights; crashes {$places}; offline R2 $r2, inside RMSE ${inside}°, beyond-edge side right $side; model $model" \
    | tee -a "$out/summary.txt"
done
