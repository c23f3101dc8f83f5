#!/usr/bin/env bash
# Counts lost video on loopback: a 60 s headless demo (simulator rendering a world in the same
# process) and a 60 s headless flight against a separate `sim --world 1`, each recording its
# video. Prints, per run, the system-wide UDP RcvbufErrors before -> after, damaged / decoded
# frames, video datagrams, the socket's own drop count, and the lines ffmpeg prints when it
# decodes the recording (0 = a clean recording).
#
#   scripts/video-loss.sh [BIN] [OUT_DIR] [PORT]
set -euo pipefail
bin=${1:-target/release/tello-yaw}
out=${2:-/tmp/tello-yaw-video-loss}
port=${3:-9311}
mkdir -p "$out"
rcvbuf_errors() { awk '/^Udp:/{if(h){print $6; exit} h=1}' /proc/net/snmp; }
report() {
  local label=$1 before=$2 after=$3
  local fig
  fig=$(python3 -c "import json,sys; d=json.load(open(sys.argv[1])); print(d['frames_damaged'], '/', d['frames_decoded'], 'frames damaged;', d['link']['video_datagrams'], 'datagrams;', d.get('video_socket_drops'), 'socket drops;', d['ended_by'])" "$out/$label.json")
  local ff
  ff=$(ffmpeg -v error -i "$out/$label-rec"/*.h264 -f null - 2>&1 | wc -l)
  echo "$label: RcvbufErrors $before -> $after; $fig; ffmpeg error lines $ff"
}
rm -rf "$out/demo-rec" "$out/sim-rec"
mkdir -p "$out/demo-rec" "$out/sim-rec"
b=$(rcvbuf_errors)
"$bin" demo --headless --auto-for 60 --speed 0 --record "$out/demo-rec" --json > "$out/demo.json" 2> "$out/demo.err"
report demo "$b" "$(rcvbuf_errors)"
"$bin" sim --bind "127.0.0.1:$port" --world 1 > "$out/sim.log" 2>&1 &
sim=$!
trap 'kill $sim 2>/dev/null || true' EXIT
sleep 1
b=$(rcvbuf_errors)
"$bin" fly --drone "127.0.0.1:$port" --local 127.0.0.1:0 --state-bind 127.0.0.1:0 \
  --video-bind 127.0.0.1:0 --headless --auto-for 60 --speed 0 --record "$out/sim-rec" --json \
  > "$out/sim.json" 2> "$out/sim.err"
report sim "$b" "$(rcvbuf_errors)"
