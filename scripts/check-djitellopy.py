#!/usr/bin/env python3
"""Flies the simulator with the stock djitellopy library, unmodified: connect, battery and state,
take off, turn with rc, land. Start the simulator first with `sudo scripts/sim-netns.sh`.

Needs: pip install djitellopy   (not part of the test suite)
Usage: scripts/check-djitellopy.py [HOST]   (default 10.77.0.2)
"""
import sys
import time

from djitellopy import Tello

host = sys.argv[1] if len(sys.argv) > 1 else "10.77.0.2"
t = Tello(host=host)
t.connect()
print("battery (state):", t.get_battery(), "%  battery? ->", t.query_battery())
print("state:", t.get_current_state())
yaw0 = t.get_yaw()
t.takeoff()
print("height after takeoff:", t.get_height(), "cm")
for _ in range(40):
    t.send_rc_control(0, 0, 0, 50)
    time.sleep(0.05)
t.send_rc_control(0, 0, 0, 0)
time.sleep(0.5)
yaw1 = t.get_yaw()
print(f"yaw {yaw0} -> {yaw1} (rc d=50 for 2 s, clockwise)")
t.land()
print("landed; flight time", t.get_flight_time(), "s")
t.end()
assert yaw1 - yaw0 > 45, "rc yaw did not turn the simulated drone clockwise"
print("OK")
