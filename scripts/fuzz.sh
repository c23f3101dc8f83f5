#!/usr/bin/env bash
# Runs every cargo-fuzz target (or the ones named) for a fixed number of executions, one after
# the other on one core, keeping each target's corpus in fuzz/corpus/TARGET, and prints a Markdown
# row per target from libFuzzer's final statistics. Outside CI: it needs a nightly toolchain and
# `cargo install cargo-fuzz`; 10^7 executions of every target took an hour on one core of the
# 2-core development VM (docs/SAFETY.md).
#
#   scripts/fuzz.sh [RUNS] [TARGET...]      # RUNS default 10000000
#
# A crash stops its target; libFuzzer writes the input to fuzz/artifacts/TARGET/ and this script
# exits non-zero after the rest have run.
set -uo pipefail
cd "$(dirname "$0")/../fuzz"
runs=${1:-10000000}
shift || true
targets=("$@")
[ ${#targets[@]} -gt 0 ] || mapfile -t targets < <(cargo +nightly fuzz list)
cargo +nightly fuzz build --sanitizer none -O || exit 1
mkdir -p ../target/fuzz-logs
status=0
echo "| target | executions | seconds | exec/s | coverage (edges) | corpus | crashes |"
echo "|---|---|---|---|---|---|---|"
for t in "${targets[@]}"; do
  mkdir -p "corpus/$t"
  log=../target/fuzz-logs/$t.log
  cargo +nightly fuzz run --sanitizer none -O "$t" "corpus/$t" -- \
    -runs="$runs" -print_final_stats=1 -rss_limit_mb=2048 > "$log" 2>&1
  rc=$?
  secs=$(sed -n 's/^Done [0-9]* runs in \([0-9]*\) second.*/\1/p' "$log" | tail -1)
  execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
  rate=$(sed -n 's/^stat::average_exec_per_sec: *//p' "$log" | tail -1)
  cov=$(grep -o 'cov: [0-9]*' "$log" | tail -1 | cut -d' ' -f2)
  corpus=$(ls "corpus/$t" | wc -l)
  crashes=0
  if [ $rc -ne 0 ]; then crashes=1; status=1; fi
  echo "| $t | ${execs:-?} | ${secs:-?} | ${rate:-?} | ${cov:-?} | $corpus | $crashes |"
done
exit $status
