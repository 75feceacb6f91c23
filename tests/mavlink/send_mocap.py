#!/usr/bin/env python3
"""Send poses to Kestrel over MAVLink/UDP with pymavlink (a stand-in for a
mocap bridge or vision pipeline), for tests and bench-top checks.

Pose k (k = 0..count-1), in the chosen --frame (ned: x north, y east, z down,
FRD body; enu: x east, y north, z up, FLU body):
    position = (x0 + 0.01 k, y0 - 0.02 k, z0)   [m]
    attitude = yaw 0.01 k rad about the frame's z axis (roll = pitch = 0)
    time_usec = --t0-us + k * 1e6 / rate, or, with --timesync, the sender's
                time.monotonic_ns() // 1000 (the clock it answers TIMESYNC with)

With --hostile, after the poses it sends one each of: a truncated frame, a
frame with a corrupted CRC, a pose from system id 99, a pose with NaN x, and a
HEARTBEAT (unsupported). With --key-hex (64 hex digits) every MAVLink 2 frame
is signed with that key (MAVLink 2 message signing, link id --link-id).
Answers TIMESYNC requests (tc1 = 0) with its own
monotonic clock when --timesync is given. Prints one JSON summary line.
"""
import argparse
import json
import math
import os
import socket
import sys
import time


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--count", type=int, default=50)
    ap.add_argument("--msg", choices=["att_pos_mocap", "vision_position_estimate", "odometry"],
                    default="att_pos_mocap")
    ap.add_argument("--frame", choices=["ned", "enu"], default="ned")
    ap.add_argument("--mavlink", type=int, choices=[1, 2], default=2)
    ap.add_argument("--sysid", type=int, default=1)
    ap.add_argument("--compid", type=int, default=197)
    ap.add_argument("--x0", type=float, default=1.0)
    ap.add_argument("--y0", type=float, default=2.0)
    ap.add_argument("--z0", type=float, default=-3.0)
    ap.add_argument("--t0-us", type=int, default=1_000_000)
    ap.add_argument("--timesync", action="store_true")
    ap.add_argument("--hostile", action="store_true")
    ap.add_argument("--key-hex", default=None, help="sign frames with this 32-byte key (hex)")
    ap.add_argument("--link-id", type=int, default=0)
    args = ap.parse_args()

    if args.mavlink == 2:
        os.environ["MAVLINK20"] = "1"
    else:
        os.environ.pop("MAVLINK20", None)
    from pymavlink import mavutil  # noqa: E402 (env var must be set first)

    conn = mavutil.mavlink_connection(
        "udpout:%s:%d" % (args.host, args.port), dialect="common",
        source_system=args.sysid, source_component=args.compid)
    if args.key_hex is not None:
        if args.mavlink != 2:
            sys.exit("signing needs MAVLink 2")
        conn.setup_signing(bytes.fromhex(args.key_hex), sign_outgoing=True, link_id=args.link_id)
    mav = conn.mav
    m = mavutil.mavlink
    if args.msg == "odometry" and args.mavlink == 1:
        sys.exit("ODOMETRY needs MAVLink 2")

    frame_id = m.MAV_FRAME_LOCAL_NED if args.frame == "ned" else m.MAV_FRAME_LOCAL_ENU
    child = m.MAV_FRAME_BODY_FRD
    answered = 0

    def serve_timesync():
        nonlocal answered
        while True:
            msg = conn.recv_match(type="TIMESYNC", blocking=False)
            if msg is None:
                return
            if msg.tc1 == 0:
                mav.timesync_send(time.monotonic_ns(), msg.ts1)
                answered += 1

    def pose_msg(k, x=None):
        px = args.x0 + 0.01 * k if x is None else x
        py = args.y0 - 0.02 * k
        pz = args.z0
        yaw = 0.01 * k
        q = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
        if args.timesync:
            t_us = time.monotonic_ns() // 1000
        else:
            t_us = args.t0_us + int(round(k * 1e6 / args.rate))
        if args.msg == "att_pos_mocap":
            return mav.att_pos_mocap_encode(t_us, q, px, py, pz)
        if args.msg == "vision_position_estimate":
            return mav.vision_position_estimate_encode(t_us, px, py, pz, 0.0, 0.0, yaw)
        cov = [float("nan")] + [0.0] * 20
        cov[0] = 0.0004  # x variance: std 0.02 m
        cov[6] = 0.0001
        cov[11] = 0.0001
        return mav.odometry_encode(t_us, frame_id, child, px, py, pz, q, 0, 0, 0, 0, 0, 0,
                                   cov, [float("nan")] + [0.0] * 20)

    if args.timesync:
        # Announce ourselves so the receiver learns our address, then wait for
        # its first TIMESYNC request and answer it before sending poses.
        mav.heartbeat_send(m.MAV_TYPE_ONBOARD_CONTROLLER, m.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        mav.timesync_send(0, time.monotonic_ns())
        deadline = time.monotonic() + 5.0
        while answered == 0 and time.monotonic() < deadline:
            mav.timesync_send(0, time.monotonic_ns())
            time.sleep(0.01)
            serve_timesync()

    period = 1.0 / args.rate
    start = time.monotonic()
    for k in range(args.count):
        conn.write(pose_msg(k).pack(mav))
        if args.timesync:
            serve_timesync()
        delay = start + (k + 1) * period - time.monotonic()
        if delay > 0:
            time.sleep(delay)

    hostile = 0
    if args.hostile:
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        dst = (args.host, args.port)
        good = pose_msg(args.count).pack(mav)
        raw.sendto(good[: len(good) - 5], dst)          # truncated
        bad = bytearray(pose_msg(args.count).pack(mav))
        bad[-1] ^= 0xFF                                  # corrupted CRC
        raw.sendto(bytes(bad), dst)
        other = mavutil.mavlink.MAVLink(None, srcSystem=99, srcComponent=args.compid)
        raw.sendto(pose_msg(args.count).pack(other), dst)  # wrong system id
        raw.sendto(pose_msg(args.count, x=float("nan")).pack(mav), dst)  # NaN
        raw.sendto(mav.heartbeat_encode(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(mav), dst)
        hostile = 5
    print(json.dumps({"sent": args.count, "hostile": hostile, "timesync_answered": answered,
                      "signed": args.key_hex is not None}))


if __name__ == "__main__":
    main()
