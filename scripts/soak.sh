#!/usr/bin/env bash
# A long headless flight against the simulator with a mix of faults, on loopback only.
# Samples the client's resident memory every 10 s, then checks that the flight log is valid and
# that the recording replays. Prints one JSON object (also written to OUT/soak.json).
#
#   scripts/soak.sh [MINUTES=30] [OUT=runs/soak] [FAULTS]
#
# Default faults: 5 % loss everywhere, a 3 s state blackout and a 2 s video stall every few
# minutes, reply delays and duplicates, bit flips, foreign traffic. Outside CI (it takes MINUTES).
set -euo pipefail
minutes=${1:-30}
out=${2:-runs/soak}
bin=${TELLO_YAW:-target/release/tello-yaw}
secs=$((minutes * 60))
if [ -z "${3:-}" ]; then
  faults="loss=5%,reply-delay=50ms,reply-dup=5%,bit-flip=1%,truncate=1%,foreign=2hz,seed=11"
  for ((t = 60; t < secs - 30; t += 240)); do
    faults+=",state-blackout=${t}s+3s,video-stall=$((t + 120))s+2s"
  done
else
  faults=$3
fi
[ -x "$bin" ] || cargo build --release
mkdir -p "$out"
port=$((20000 + RANDOM % 20000))
"$bin" sim --bind "127.0.0.1:$port" --battery 100 --drain 0 --faults "$faults" \
  >"$out/sim.log" 2>&1 &
sim=$!
trap 'kill -INT $sim 2>/dev/null || true' EXIT
sleep 1
"$bin" fly --drone "127.0.0.1:$port" --local 127.0.0.1:0 --state-bind 127.0.0.1:0 \
  --video-bind 127.0.0.1:0 --headless --auto-for "$secs" --record "$out" --json \
  >"$out/summary.json" 2>"$out/fly.log" &
fly=$!
: >"$out/rss.csv"
echo "t_s,rss_mb" >"$out/rss.csv"
start=$(date +%s)
while kill -0 $fly 2>/dev/null; do
  rss=$(awk '/VmRSS/ {print $2 / 1024}' /proc/$fly/status 2>/dev/null || true)
  [ -n "$rss" ] && echo "$(($(date +%s) - start)),$rss" >>"$out/rss.csv"
  sleep 10
done
wait $fly && status=0 || status=$?
kill -INT $sim 2>/dev/null || true
wait $sim 2>/dev/null || true
trap - EXIT
log=$(python3 -c "import json,sys; print(json.load(open('$out/summary.json'))['log'])")
"$bin" replay "${log%.jsonl}.h264" --json >"$out/replay.json" 2>"$out/replay.log" && replay=0 || replay=$?
python3 - "$out" "$status" "$replay" "$faults" <<'PY'
import json, sys, statistics
out, status, replay, faults = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
s = json.load(open(f"{out}/summary.json"))
rows = [l.split(",") for l in open(f"{out}/rss.csv").read().split()[1:]]
rss = [float(r[1]) for r in rows]
n = max(1, len(rss) // 5)
lines = [json.loads(l) for l in open(s["log"])]
assert lines[0]["type"] == "header" and lines[-1]["type"] == "summary", "flight log incomplete"
lat = sorted(l["latency_us"] for l in lines if l.get("type") == "control" and l.get("latency_us"))
pct = lambda p: lat[min(len(lat) - 1, int(p * len(lat)))] / 1000 if lat else None
nonzero_outside_auto = sum(1 for l in lines if l.get("type") == "control"
                           and l["mode"] != "Auto" and l["rc"] != [0, 0, 0, 0])
rep = json.load(open(f"{out}/replay.json")) if replay == 0 else None
r = {
    "faults": faults, "exit": status, "ended_by": s["ended_by"], "landed": s["landed"],
    "flight_s": lines[-1]["t_us"] / 1e6, "auto_s": s["auto_seconds"],
    "frames_decoded": s["frames_decoded"], "frames_damaged": s["frames_damaged"],
    "rss_first_fifth_mb": statistics.median(rss[:n]) if rss else None,
    "rss_last_fifth_mb": statistics.median(rss[-n:]) if rss else None,
    "peak_rss_mb": s["peak_rss_mb"], "latency_p50_ms": pct(0.5), "latency_p99_ms": pct(0.99),
    "log_lines": len(lines), "nonzero_rc_outside_auto": nonzero_outside_auto,
    "foreign_ignored": s["link"]["foreign"], "timeouts": s["link"]["session"]["timeouts"],
    "recording_replays": replay == 0,
    "replay_frames_decoded": rep and rep.get("frames_decoded"),
}
json.dump(r, open(f"{out}/soak.json", "w"), indent=1)
print(json.dumps(r, indent=1))
PY
