#!/usr/bin/env python3
"""A waypoint mission flown through Kestrel's telemetry link, for tests, with
pymavlink: listens on --port for the vehicle's telemetry; watches
LOCAL_POSITION_NED (time: its time_boot_ms, the telemetry process's clock);
once the vehicle has held within --tol m of waypoint A (the config's
setpoint) for --hold-s seconds of that clock, sends
SET_POSITION_TARGET_LOCAL_NED to waypoint B; once it has held B likewise,
sends MAV_CMD_NAV_LAND; then waits for a HEARTBEAT without the armed bit.
Prints one JSON line: the stack times of each step and the positions seen.
Exits non-zero if a step times out (--timeout wall seconds in all)."""
import argparse
import json
import math
import os
import sys
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--a", type=float, nargs=3, default=[0.0, 0.0, -1.5])
    ap.add_argument("--b", type=float, nargs=3, default=[2.0, -1.0, -2.0])
    ap.add_argument("--tol", type=float, default=0.2)
    ap.add_argument("--hold-s", type=float, default=2.0)
    ap.add_argument("--timeout", type=float, default=120.0)
    args = ap.parse_args()
    conn = mavutil.mavlink_connection("udpin:127.0.0.1:%d" % args.port, dialect="common",
                                      source_system=255, source_component=190)
    m = mavutil.mavlink
    out = {"steps": []}
    deadline = time.time() + args.timeout
    phase = 0
    goal = args.a
    held_since = None
    vehicle = None
    while time.time() < deadline:
        msg = conn.recv_match(blocking=True, timeout=0.5)
        if msg is None:
            continue
        t = msg.get_type()
        if t == "HEARTBEAT" and vehicle is None:
            vehicle = (msg.get_srcSystem(), msg.get_srcComponent())
        if t == "HEARTBEAT" and phase == 2:
            if not msg.base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED:
                out["steps"].append({"what": "disarmed", "wall": time.time()})
                print(json.dumps(out))
                return 0
        if t == "COMMAND_ACK":
            out.setdefault("acks", []).append([msg.command, msg.result])
        if t != "LOCAL_POSITION_NED" or vehicle is None or phase == 2:
            continue
        p = [msg.x, msg.y, msg.z]
        ts = msg.time_boot_ms * 1e-3
        d = math.dist(p, goal)
        if d > args.tol:
            held_since = None
            continue
        if held_since is None:
            held_since = ts
        if ts - held_since < args.hold_s:
            continue
        held_since = None
        if phase == 0:
            out["steps"].append({"what": "reached A", "t_s": ts, "p": p})
            conn.mav.set_position_target_local_ned_send(
                0, vehicle[0], vehicle[1], m.MAV_FRAME_LOCAL_NED, 0b100111111000,
                args.b[0], args.b[1], args.b[2], 0, 0, 0, 0, 0, 0, 0.0, 0)
            goal = args.b
            phase = 1
        elif phase == 1:
            out["steps"].append({"what": "reached B, LAND", "t_s": ts, "p": p})
            conn.mav.command_long_send(vehicle[0], vehicle[1], m.MAV_CMD_NAV_LAND,
                                       0, 0, 0, 0, 0, 0, 0, 0)
            phase = 2
    out["error"] = "timed out in phase %d" % phase
    print(json.dumps(out))
    return 1


if __name__ == "__main__":
    sys.exit(main())
