#!/usr/bin/env bash
# Runs `tello-yaw sim` inside its own network namespace, reachable from this host at 10.77.0.2,
# so that SDK clients which bind local port 8889 themselves (djitellopy, tello-asyncio) can talk to
# it from this machine: on one network stack they could not share port 8889 with the simulator.
# Needs root and iproute2. Everything stays on this machine (a veth pair between two namespaces).
#
#   sudo scripts/sim-netns.sh [sim options...]      # then: Tello(host="10.77.0.2")
set -euo pipefail
NS=tello-yaw-sim
HOST_IP=10.77.0.1
SIM_IP=10.77.0.2
BIN=${TELLO_YAW:-$(dirname "$0")/../target/release/tello-yaw}

cleanup() {
  ip netns del "$NS" 2>/dev/null || true
  ip link del tyaw-host 2>/dev/null || true
}
trap cleanup EXIT
cleanup
ip netns add "$NS"
ip link add tyaw-host type veth peer name tyaw-sim
ip link set tyaw-sim netns "$NS"
ip addr add "$HOST_IP/30" dev tyaw-host
ip link set tyaw-host up
ip netns exec "$NS" ip addr add "$SIM_IP/30" dev tyaw-sim
ip netns exec "$NS" ip link set tyaw-sim up
ip netns exec "$NS" ip link set lo up
echo "simulated Tello at $SIM_IP:8889 (namespace $NS); Ctrl-C to stop" >&2
ip netns exec "$NS" "$BIN" sim --bind "$SIM_IP:8889" "$@"
