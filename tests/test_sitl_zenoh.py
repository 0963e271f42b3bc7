"""Mocap and ground truth from the live `sitl`, received by a second Zenoh peer on an explicit loopback endpoint."""
from __future__ import annotations

import itertools
import json
import threading
import time

import numpy as np
import pytest

from bridge import pose_codec as pc
from bridge.keys import VehicleKeys
from bridge.zenoh_session import ZenohFlags, open_session
from sitl.scenario import load_scenario
from tests.sitl_harness import sitl


def collect(endpoint: str, keys: list[str], seconds: float) -> dict[str, list[tuple[int, bytes]]]:
    got: dict[str, list] = {k: [] for k in keys}
    lock = threading.Lock()
    session = open_session(ZenohFlags(listen=(), connect=(endpoint,)))
    try:
        subs = []
        for k in keys:
            def on_sample(sample, k=k):
                with lock:
                    got[k].append((time.time_ns(), bytes(sample.payload.to_bytes())))
            subs.append(session.declare_subscriber(k, on_sample))
        time.sleep(seconds)
        for s in subs:
            s.undeclare()
    finally:
        session.close()
    return got


# sitl stamps each pose on CLOCK_REALTIME, reading its offset from the monotonic clock at every stamp (sitl.main,
# _realtime_offset_ns): the offset moves with the realtime clock's slew (NTP slews at most 500 ppm) and by the
# time between the two reads (a preemption on a busy machine). A stamp may sit off the monotonic grid by that much.
STEP_S, SLEW, READ_JITTER_S = 0.002, 500e-6, 50e-6


def _steady_stretches(seq: np.ndarray, cap: np.ndarray, rate_hz: float, slips: int) -> list[slice]:
    """The stretches between sitl's loop slips: frame k is captured at the first 2 ms step at or after k / rate
    on a clock whose zero moves forward at each slip (bridge.realtime.DeadlineClock re-anchors once it is too
    far behind to catch up: a busy machine's doing, counted in sitl's report, not an error). Within a stretch
    the stamps sit within one step of the grid (and the realtime clock's slew and read jitter: STEP_S above);
    between stretches they only move forward, and never more often than sitl slipped."""
    offset = cap - seq / rate_hz
    jumps = np.nonzero(np.abs(np.diff(offset)) > STEP_S + SLEW / rate_hz + READ_JITTER_S)[0]
    assert np.all(np.diff(offset)[jumps] > 0), "a capture stamp went back in time"
    assert len(jumps) <= slips, (len(jumps), slips)
    edges = [0, *(jumps + 1), len(seq)]
    stretches = [slice(a, b) for a, b in itertools.pairwise(edges) if b - a >= 2]
    for st in stretches:
        assert np.ptp(offset[st]) < STEP_S + SLEW * (cap[st][-1] - cap[st][0]) + READ_JITTER_S
    return stretches


def _rate(seq, cap, stretches) -> float:
    return sum(seq[st][-1] - seq[st][0] for st in stretches) / sum(cap[st][-1] - cap[st][0] for st in stretches)


def test_poses_arrive_at_the_scenario_rate_with_rising_sequence_numbers(tmp_path):
    lab = load_scenario("lab").mocap
    keys = VehicleKeys()
    rep = tmp_path / "sitl.json"
    with sitl(tmp_path, "--report", str(rep), scenario="lab") as v:
        got = collect(v.zenoh_endpoint, [keys.mocap_pose, keys.truth_pose], 4.0)
    slips = json.loads(rep.read_text())["timing"]["slips"]
    poses = [pc.decode(p) for _, p in got[keys.mocap_pose]]
    assert len(poses) > 60
    assert all(len(p) == pc.SIZE for _, p in got[keys.mocap_pose])
    assert all(p.frame == pc.FRAME_WORLD_FLU and p.flags == pc.FLAG_TRACKING_VALID for p in poses)
    seq = np.array([p.seq for p in poses])
    cap = np.array([p.capture_time_s for p in poses])
    assert np.all(np.diff(seq) > 0)   # 1 ms jitter cannot reorder 33 ms frames
    stretches = _steady_stretches(seq, cap, lab["rate_hz"], slips)
    assert abs(cap[-1] - time.time()) < 10.0
    # frames captured per second of the vehicle's clock (drops included), and received per second
    assert _rate(seq, cap, stretches) == pytest.approx(lab["rate_hz"], rel=0.01)
    # Received: at most what the emulator kept (its dropouts), and most of it; how many a busy machine's Zenoh
    # drops on the way (congestion control DROP: 28.0 of 29.7 per second once beside bridge.lab.cpu_load) is a
    # benchmark's figure, not this test's.
    received = sum(len(seq[st]) - 1 for st in stretches) / sum(cap[st][-1] - cap[st][0] for st in stretches)
    kept = lab["rate_hz"] * (1 - lab["dropout_probability"])
    assert 0.5 * kept < received < 1.05 * kept, received
    # At rest on the floor, with the scenario's noise.
    pos = np.array([p.position for p in poses])
    assert np.abs(pos).max() < 10 * lab["position_noise_m"] + 1e-9
    assert pos.std(axis=0).max() == pytest.approx(lab["position_noise_m"], rel=0.35)

    truth = [pc.decode(p) for _, p in got[keys.truth_pose]]
    assert all(t.is_truth for t in truth)
    t_cap = np.array([t.capture_time_s for t in truth])
    t_seq = np.array([t.seq for t in truth])
    # captured at 100 Hz of simulated time; a busy machine may drop one on the way (congestion control DROP)
    assert _rate(t_seq, t_cap, _steady_stretches(t_seq, t_cap, 100.0, slips)) == pytest.approx(100.0, rel=0.01)
    assert 0.5 * (t_seq[-1] - t_seq[0] + 1) <= len(truth) <= t_seq[-1] - t_seq[0] + 1
    assert all(np.allclose(t.position, 0.0) for t in truth)


def test_pose_stamps_follow_a_slewed_realtime_clock():
    """The loop runs on the monotonic clock, a client judges a pose's age on its realtime clock: when
    realtime is slewed or stepped (NTP), the stamps follow it, so a pose's age stays the mocap latency (a
    fixed boot-time offset aged every pose by the drift: 5 ms/s was seen on a fresh VM)."""
    from bridge.local_session import LocalSession
    from tools.flights.lockstep import LockstepSitl

    v = LockstepSitl(("--scenario", "nominal"))
    ages: list[float] = []
    sub = LocalSession(v.router)
    sub.declare_subscriber(v.keys.mocap_pose,
                           lambda s: ages.append(v.clock.time() - pc.decode(s.payload.to_bytes()).capture_time_s))
    v.advance(1.0)
    calm = max(ages)
    assert 0.0 <= calm < 0.1
    for _ in range(20):   # realtime gains 25 ms on monotonic every 0.1 s, then a 0.3 s step back
        v.clock.realtime_offset_ns += 25_000_000
        v.advance(0.1)
    v.clock.realtime_offset_ns -= 300_000_000
    ages.clear()
    v.advance(1.0)
    assert len(ages) > 20 and max(ages) <= calm + 1e-6 and min(ages) >= 0.0
