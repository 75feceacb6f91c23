#!/usr/bin/env python3
"""An independent second peer for Kestrel's px4_sim io backend, for tests:
a quadrotor simulator written here (pymavlink for the wire, its own rigid
body integrator and seeded sensor noise, nothing from Kestrel), speaking
PX4's Simulator MAVLink API as a TCP *client* (Kestrel listens), in lockstep:
after Kestrel's HEARTBEAT it sends HIL_SENSOR then HIL_STATE_QUATERNION of
step 0, and after each HIL_ACTUATOR_CONTROLS it integrates one step
(--step-ms) and sends the next pair.

Vehicle (jMAVSim's default quad, for comparison): 0.8 kg, I = diag(0.005,
0.005, 0.009), PX4 quad-X rotors at (+-0.1167, +-0.1167) m, thrust 4 N * u,
yaw torque 0.05 N m * u, 5 ms motor lag, drag 0.01 |v| v, ground at z = 0
(NED). Integration: semi-implicit Euler at the step, quaternion by its
exponential. Frames: NED world, FRD body.

--inject KIND@STEP (repeatable) corrupts the stream at that step:
  nan       HIL_SENSOR with a NaN gyro (Kestrel must reject it)
  absurd    HIL_SENSOR with zacc = 1e5 m/s^2 (reject)
  dup       the previous HIL_SENSOR again before this step's (duplicate)
  backwards a HIL_SENSOR 8 ms in the past before this step's
  gap       this step's time jumps 1 s ahead
  drop      close the connection instead of sending this step
Prints one JSON line at the end (steps, reason)."""
import argparse
import json
import math
import os
import random
import socket
import sys
import time

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mav  # noqa: E402

G = 9.80665
M = 0.8
INERTIA = (0.005, 0.005, 0.009)
D = 0.165 / math.sqrt(2.0)
ROTORS = [(D, D, 1.0), (-D, -D, 1.0), (D, -D, -1.0), (-D, D, -1.0)]  # x, y, spin sign
MAX_THRUST = 4.0
YAW_PER_N = 0.05 / 4.0
TAU = 0.005
MAG_NED = (0.215, 0.0103, 0.4298)


def qmul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return (w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2)


def rot(q, v):  # body -> world
    w, x, y, z = q
    r = ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
         (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
         (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))
    return tuple(sum(r[i][j] * v[j] for j in range(3)) for i in range(3))


def rot_t(q, v):  # world -> body
    w, x, y, z = q
    return rot((w, -x, -y, -z), v)


class Quad:
    def __init__(self, seed, step_s):
        self.rng = random.Random(seed)
        self.dt = step_s
        self.p = [0.0, 0.0, 0.0]
        self.v = [0.0, 0.0, 0.0]
        self.q = (1.0, 0.0, 0.0, 0.0)
        self.w = [0.0, 0.0, 0.0]
        self.f = [0.0] * 4
        self.acc = [0.0, 0.0, 0.0]

    def step(self, u):
        dt = self.dt
        a = dt / (TAU + dt)
        for i in range(4):
            cmd = min(max(u[i], 0.0), 1.0) if math.isfinite(u[i]) else 0.0
            self.f[i] += a * (MAX_THRUST * cmd - self.f[i])
        t = sum(self.f)
        tx = sum(-y * f for (x, y, s), f in zip(ROTORS, self.f))
        ty = sum(x * f for (x, y, s), f in zip(ROTORS, self.f))
        tz = sum(s * YAW_PER_N * f for (x, y, s), f in zip(ROTORS, self.f))
        thrust_w = rot(self.q, (0.0, 0.0, -t))
        sp = math.sqrt(sum(c * c for c in self.v))
        acc = [thrust_w[i] / M - 0.01 * sp * self.v[i] / M for i in range(3)]
        acc[2] += G
        w = self.w
        iw = [INERTIA[i] * w[i] for i in range(3)]
        gyro = (w[1] * iw[2] - w[2] * iw[1], w[2] * iw[0] - w[0] * iw[2], w[0] * iw[1] - w[1] * iw[0])
        tau = (tx, ty, tz)
        for i in range(3):
            w[i] += dt * (tau[i] - gyro[i]) / INERTIA[i]
        for i in range(3):
            self.v[i] += dt * acc[i]
            self.p[i] += dt * self.v[i]
        ang = math.sqrt(sum(c * c for c in w)) * dt
        if ang > 0:
            s = math.sin(ang / 2) / (ang / dt)
            dq = (math.cos(ang / 2), w[0] * s, w[1] * s, w[2] * s)
            self.q = qmul(self.q, dq)
            n = math.sqrt(sum(c * c for c in self.q))
            self.q = tuple(c / n for c in self.q)
        if self.p[2] >= 0.0:  # the ground: resting, level contact
            self.p[2] = 0.0
            if self.v[2] > 0:
                self.v = [0.0, 0.0, 0.0]
                self.w[:] = [0.0, 0.0, 0.0]
                acc = [0.0, 0.0, 0.0]
            else:
                acc[2] = min(acc[2], 0.0)
        self.acc = acc

    def sensor(self):
        f_w = (self.acc[0], self.acc[1], self.acc[2] - G)
        f_b = rot_t(self.q, f_w)
        m_b = rot_t(self.q, MAG_NED)
        n = self.rng.gauss
        return ([c + n(0, 0.05) for c in f_b], [c + n(0, 0.005) for c in self.w],
                [c + n(0, 0.002) for c in m_b])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--step-ms", type=float, default=4.0)
    ap.add_argument("--steps", type=int, default=100000)
    ap.add_argument("--connect-timeout", type=float, default=60.0)
    ap.add_argument("--inject", action="append", default=[])
    args = ap.parse_args()
    inject = {}
    for s in args.inject:
        kind, at = s.split("@")
        inject[int(at)] = kind
    deadline = time.time() + args.connect_timeout
    while True:
        try:
            sock = socket.create_connection(("127.0.0.1", args.port), timeout=1.0)
            break
        except OSError:
            if time.time() > deadline:
                print(json.dumps({"steps": 0, "reason": "no listener"}))
                return 1
            time.sleep(0.05)
    sock.settimeout(None)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    link = mav.MAVLink(None, srcSystem=1, srcComponent=51)
    link.robust_parsing = True
    quad = Quad(args.seed, args.step_ms * 1e-3)
    t0_us = 1_000_000_000
    step_us = int(round(args.step_ms * 1000))
    state = {"k": 0, "t_us": t0_us, "started": False, "last": None}

    def send_sensor(t_us, kind=None):
        f, w, m = quad.sensor()
        if kind == "nan":
            w[0] = float("nan")
        if kind == "absurd":
            f[2] = 1e5
        msg = link.hil_sensor_encode(t_us, f[0], f[1], f[2], w[0], w[1], w[2], m[0], m[1], m[2],
                                     1013.0, 0.0, -quad.p[2], 20.0, 0x1FFF)
        sock.sendall(msg.pack(link))
        return msg

    def send_step():
        k = state["k"]
        kind = inject.get(k)
        if kind == "drop":
            sock.close()
            return False
        if kind == "gap":
            state["t_us"] += 1_000_000
        if kind == "dup" and state["last"] is not None:
            sock.sendall(state["last"].pack(link))
        if kind == "backwards":
            send_sensor(state["t_us"] - 2 * step_us)
        state["last"] = send_sensor(state["t_us"], kind)
        q = quad.q
        sq = link.hil_state_quaternion_encode(
            state["t_us"], [float(c) for c in q], quad.w[0], quad.w[1], quad.w[2],
            473977420 + int(round(quad.p[0] / 6378137.0 * 180 / math.pi * 1e7)),
            85455940 + int(round(quad.p[1] / (6378137.0 * math.cos(math.radians(47.397742))) * 180 / math.pi * 1e7)),
            int(round(quad.p[2] * 1000)),
            int(round(quad.v[0] * 100)), int(round(quad.v[1] * 100)), int(round(quad.v[2] * 100)),
            0, 0, 0, 0, 0)
        sock.sendall(sq.pack(link))
        return True

    reason = "steps done"
    while state["k"] < args.steps:
        try:
            data = sock.recv(4096)
        except OSError:
            reason = "closed"
            break
        if not data:
            reason = "closed by Kestrel"
            break
        for msg in link.parse_buffer(data) or []:
            t = msg.get_type()
            if t == "HEARTBEAT" and not state["started"]:
                state["started"] = True
                if not send_step():
                    reason = "dropped"
                    break
            elif t == "HIL_ACTUATOR_CONTROLS" and state["started"]:
                quad.step(list(msg.controls[:4]))
                state["k"] += 1
                state["t_us"] += step_us
                if not send_step():
                    reason = "dropped"
                    break
        if reason == "dropped":
            break
    try:
        sock.close()
    except OSError:
        pass
    print(json.dumps({"steps": state["k"], "reason": reason}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
