#!/usr/bin/env bash
# Replay throughput and per-frame latency, side by side with the common Python pipeline
# (scripts/bench-video-python.py: PyAV -> to_ndarray(rgb24) -> cv2.resize INTER_AREA), in
# interleaved rounds in one sitting; prints the medians. Not part of the test suite.
#
#   scripts/bench-replay.sh [STREAM.h264] [ROUNDS]
#
# Default stream: 900 frames of `tello-yaw make-stream` (960x720 Main, CABAC, 2.5 Mbit/s, GOP 30).
# Both cores allowed for throughput; `taskset -c 1` rows give the one-core per-frame figures.
set -euo pipefail
bin=${TELLO_YAW:-target/release/tello-yaw}
stream=${1:-/tmp/tello-shaped-900.h264}
rounds=${2:-7}
[ -f "$stream" ] || "$bin" make-stream "$stream" --frames 900 --quiet
out=$(mktemp -d)
for r in $(seq "$rounds"); do
  for cfg in "1:" "1:--fast-decode" "2:" "2:--fast-decode" "3:" "3:--fast-decode"; do
    t=${cfg%%:*}; extra=${cfg#*:}
    "$bin" replay "$stream" --no-model --json --decode-threads "$t" $extra 2>/dev/null \
      > "$out/ours-t$t${extra:+-fast}-$r.json"
  done
  taskset -c 1 "$bin" replay "$stream" --no-model --json 2>/dev/null > "$out/ours1core-$r.json"
  taskset -c 1 "$bin" replay "$stream" --no-model --json --fast-decode 2>/dev/null > "$out/ours1core-fast-$r.json"
  python3 scripts/bench-video-python.py "$stream" > "$out/py-$r.json"
  taskset -c 1 python3 scripts/bench-video-python.py "$stream" > "$out/py1core-$r.json"
done
python3 - "$out" <<'PY'
import glob, json, os, statistics as st, sys
d = sys.argv[1]
def load(prefix):
    return [json.load(open(f)) for f in sorted(glob.glob(os.path.join(d, prefix + "-[0-9]*.json")))]
def med(rows, *path):
    vals = []
    for r in rows:
        v = r
        for p in path:
            v = v.get(p) if isinstance(v, dict) else None
        if v is not None:
            vals.append(v)
    return st.median(vals) if vals else None
py = load("py"); py1 = load("py1core")
print(f"python, 2 cores: {med(py, 'fps'):.0f} fps, to model input p50 {med(py, 'total_p50_ms'):.3f} ms")
print(f"python, 1 core:  {med(py1, 'fps'):.0f} fps, to model input p50 {med(py1, 'total_p50_ms'):.3f} ms")
base = med(py, "fps")
res = {"python_fps": base, "python_1core_fps": med(py1, "fps"),
       "python_1core_total_p50_ms": med(py1, "total_p50_ms")}
for name in ["ours-t1", "ours-t1-fast", "ours-t2", "ours-t2-fast", "ours-t3", "ours-t3-fast",
             "ours1core", "ours1core-fast"]:
    rows = load(name)
    fps = med(rows, "fps")
    dec = med(rows, "decode", "p50_ms"); conv = med(rows, "convert", "p50_ms")
    tin = med(rows, "to_input", "p50_ms")
    ref = base if not name.startswith("ours1core") else med(py1, "fps")
    print(f"{name:15s} {fps:6.0f} fps ({fps / ref:.2f}x python)  decode p50 {dec:.3f} ms  "
          f"convert p50 {conv:.3f} ms  to input p50 {tin:.3f} ms")
    res[name] = {"fps": fps, "ratio": fps / ref, "decode_p50_ms": dec, "convert_p50_ms": conv,
                 "to_input_p50_ms": tin}
print(json.dumps(res))
PY
rm -rf "$out"
