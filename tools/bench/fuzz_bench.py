"""Fuzz benchmark, by hand: hostile input at sitl's MAVLink side and at the outer loop's pose input, in process.

    python -m tools.bench.fuzz_bench --frames 1000000 --poses 1000000

MAVLink: an armed vehicle hovering in GUIDED_NOGPS with every telemetry stream on (sitl.inprocess: the
real server, the real parser, every reply packed) takes `--frames` frames: 70 % well-formed messages of
every handled type with every field drawn from its whole range (tools.bench.mavlink_fuzz.random_message),
20 % the exactly-counted hostile stream, 10 % truncated and bit-flipped frames; the simulation steps
one tick every 20 frames. Counted: exceptions that escaped (a crash of the process), handler errors
caught by the server's safety net (a bug), steps on which the vehicle's state or its input was not
finite.

Poses: `--poses` payloads into the outer loop's input (outer_loop.pose_input -> estimator ->
GRNN law -> cycle decision -> SET_ATTITUDE_TARGET encoding), a genuine 30 Hz stream among them: random
bytes, the right size with random fields (NaN, infinities, huge, the future, the past, other sources,
no tracking), bit-flipped genuine payloads. Counted: exceptions, non-finite estimates, and commands
on the wire (what the encoder produced for the cycle's action) that are not finite or out of range.
Prints the figures; exit 1 if any count that must be 0 is not.
"""
from __future__ import annotations

import argparse
import math
import struct
import sys
import time
from collections import Counter

import numpy as np

from bridge import cli
from bridge import pose_codec as pc
from bridge.attitude_target import ClimbScale
from bridge.command_encoding import CommandScale, NonFiniteCommand, NormalizedEncoder
from outer_loop.cycle import LAW, LEVEL, LOST_POSE_S, STALE_POSE_S, TRACK, decide
from outer_loop.estimator import PoseEstimator, load_estimator
from outer_loop.laws import Law
from outer_loop.laws.common import STATE_SIZE
from outer_loop.pose_input import PoseInput
from sitl.inprocess import InProcessSitl
from sitl.telemetry import STREAMABLE
from tools.bench.mavlink_fuzz import M, chaos_stream, exact_stream, random_fields_stream

STEP_EVERY = 20


def _arm_and_hover(v: InProcessSitl) -> None:
    for msg_id in STREAMABLE:
        v.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 20_000)
    v.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 20)
    v.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    for _ in range(1000):   # 2 s: up to hover height
        v.send(M.MAVLink_set_attitude_target_message(0, 1, 1, 7, [1.0, 0, 0, 0], 0, 0, 0, 0.6))
        v.step(v.sim.dt)
    v.ep.take()


def fuzz_mavlink(n: int, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    v = InProcessSitl("lab", warmup_s=0.0, seed=seed)
    _arm_and_hover(v)
    shares = (int(0.7 * n), int(0.2 * n), n - int(0.7 * n) - int(0.2 * n))
    streams = [random_fields_stream(rng, shares[0]), (f for _, _, f in exact_stream(rng, shares[1])),
               chaos_stream(rng, shares[2])]
    escaped, nonfinite, sent = Counter(), 0, 0
    t0 = time.perf_counter()
    k = 0
    while streams:
        i = int(rng.integers(0, len(streams)))
        frame = next(streams[i], None)
        if frame is None:
            streams.pop(i)
            continue
        k += 1
        try:
            v.feed(frame)
            if k % STEP_EVERY == 0:
                v.sim.step()
                v.server.send_streams()
                sent += len(v.ep.take())
                if not (np.all(np.isfinite(v.sim.vehicle.x)) and np.all(np.isfinite(v.sim.cmd))):
                    nonfinite += 1
        except Exception as e:  # noqa: BLE001 - what escapes here would have stopped the process
            escaped[type(e).__name__] += 1
    wall = time.perf_counter() - t0
    rejected = dict(v.server.rejected)
    return {"frames": k, "wall_s": round(wall, 1), "frames_per_s": round(k / wall),
            "escaped_exceptions": dict(escaped), "handler_errors": {r: c for r, c in rejected.items()
                                                                    if r.startswith("handler_error")},
            "non_finite_steps": nonfinite, "steps": k // STEP_EVERY, "replies_packed": sent,
            "link_counters": {f: getattr(v.ep.peer.counters, f) for f in
                              ("rx_frames", "bad_prefix_bytes", "bad_crc", "bad_frame", "unknown_msg")},
            "refused_by_reason": rejected, "mode": v.sim.autopilot.mode_name, "armed": v.sim.autopilot.armed}


_POSE = struct.Struct("<4sBBHIIdQ3d4d")
_WEIRD = (math.nan, math.inf, -math.inf, 0.0, 1e300, -1e300, 1e4, 1e5, 5e-324)


def _hostile_payload(rng: np.random.Generator, genuine: bytes, now: float) -> bytes:
    kind = int(rng.integers(0, 4))
    if kind == 0:   # random bytes, of any length around the right one
        return rng.integers(0, 256, size=int(rng.integers(0, 120)), dtype=np.uint8).tobytes()
    if kind == 1:   # bit flips of a genuine payload
        buf = bytearray(genuine)
        for b in rng.integers(0, 8 * len(buf), size=int(rng.integers(1, 6))):
            buf[b // 8] ^= 1 << (b % 8)
        return bytes(buf)
    # the right layout, fields drawn to hurt
    fields = []
    for _ in range(11):
        fields.append(float(_WEIRD[int(rng.integers(0, len(_WEIRD)))]) if rng.random() < 0.3
                      else float(rng.normal(0.0, 2.0)))
    t = now + float((-3600.0, -1.0, 0.0, 0.005, 0.5, 3600.0, math.nan)[int(rng.integers(0, 7))])
    q = np.array(fields[3:7])
    if kind == 3 and np.all(np.isfinite(q)) and np.linalg.norm(q) > 0:
        q = q / np.linalg.norm(q)   # a valid quaternion, the rest hostile
    return _POSE.pack(pc.MAGIC, pc.VERSION, int(rng.choice([1, 2, 3])), int(rng.integers(0, 4)),
                      int(rng.integers(0, 2**32)), int(rng.choice([0, 0, 0, 7])), t, int(rng.integers(0, 2**63)),
                      fields[0], fields[1], fields[2], *q)


def fuzz_poses(n: int, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    pi, est = PoseInput(report=lambda text: None), PoseEstimator(load_estimator())
    law = Law("grnn_stable", np.random.default_rng(seed))
    enc = NormalizedEncoder(CommandScale(1.611824669, 1.611824669, 7.7168, 1.19), ClimbScale(2.5, 1.5), 0.61)
    state, ref = np.zeros(STATE_SIZE), np.zeros(12)
    ref[2] = 1.0
    escaped, bad_estimates, bad_wire, actions = Counter(), 0, 0, Counter()
    t_sim, seq, frame_next = 1000.0, 0, 1000.0
    t0 = time.perf_counter()
    for k in range(n):
        t_sim += 0.002 / 17   # 17 payloads per 2 ms cycle: ~8500 hostile payloads per second of flight
        try:
            if t_sim >= frame_next:   # the genuine 30 Hz stream, hovering at 1 m
                seq += 1
                frame_next += 1.0 / 30.0
                payload = pc.encode(pc.Pose(seq, t_sim - 0.012, np.array([0.0, 0.0, 1.0]) + rng.normal(0, 1e-3, 3),
                                            np.array([1.0, 0, 0, 0])))
                genuine = payload
            else:
                payload = _hostile_payload(rng, genuine if seq else pc.encode(pc.Pose(0, t_sim, np.zeros(3),
                                                                                      np.array([1.0, 0, 0, 0]))),
                                           t_sim)
            got = pi.admit(payload, t_sim)
            if got is not None:
                est.update(got[0], np.array(got[1]))
            if k % 17 == 0:
                out, age = est.output(t_sim)
                if math.isfinite(age) and not np.all(np.isfinite(out)):
                    bad_estimates += 1
                state[0:8] = out
                cmd = law.step(state, ref, 0.002)
                _, _, action = decide(TRACK, age, STALE_POSE_S, LOST_POSE_S, cmd.valid, False, False, True, -1,
                                      False, False, False, False)
                actions[action] += 1
                try:
                    msg = enc.encode(cmd.values, 0.002) if action == LAW else enc.level() if action == LEVEL else None
                except NonFiniteCommand:
                    msg = enc.level()
                if msg is not None and not _wire_ok(msg):
                    bad_wire += 1
        except Exception as e:  # noqa: BLE001 - what escapes here would have stopped the process
            escaped[type(e).__name__] += 1
    wall = time.perf_counter() - t0
    return {"payloads": n, "wall_s": round(wall, 1), "payloads_per_s": round(n / wall),
            "escaped_exceptions": dict(escaped), "non_finite_estimates": bad_estimates,
            "bad_commands_on_the_wire": bad_wire, "accepted": pi.accepted, "genuine_sent": seq,
            "refused_by_reason": dict(pi.rejected), "estimator_refusals": est.refusals,
            "cycle_actions": {("LAW", "LEVEL", "LAND")[a - 1] if a in (1, 2, 3) else str(a): c
                              for a, c in actions.items()}}


def _wire_ok(msg) -> bool:
    values = (*msg.q, *msg.body_rates_frd, msg.thrust)
    return (all(math.isfinite(v) for v in values) and abs(math.sqrt(sum(v * v for v in msg.q)) - 1.0) < 1e-6
            and 0.0 <= msg.thrust <= 1.0 and all(abs(r) < 100.0 for r in msg.body_rates_frd))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=cli.integer(0, 10**9), default=1_000_000)
    ap.add_argument("--poses", type=cli.integer(0, 10**9), default=1_000_000)
    ap.add_argument("--seed", type=cli.integer(0, 2**32), default=0)
    args = ap.parse_args(argv)
    import json

    results = {}
    if args.frames:
        results["mavlink"] = fuzz_mavlink(args.frames, args.seed)
        print(json.dumps({"mavlink": results["mavlink"]}, indent=2), flush=True)
    if args.poses:
        results["poses"] = fuzz_poses(args.poses, args.seed)
        print(json.dumps({"poses": results["poses"]}, indent=2), flush=True)
    m, p = results.get("mavlink", {}), results.get("poses", {})
    bad = (sum(m.get("escaped_exceptions", {}).values()) + sum(m.get("handler_errors", {}).values())
           + m.get("non_finite_steps", 0) + sum(p.get("escaped_exceptions", {}).values())
           + p.get("non_finite_estimates", 0) + p.get("bad_commands_on_the_wire", 0))
    print(f"fuzz_bench: {'PASS' if bad == 0 else 'FAIL'} ({bad} crashes, bugs or bad values)")
    return 0 if bad == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
