"""Mocap and ground truth from the live `sitl`, received by a second Zenoh peer on an explicit loopback endpoint."""
from __future__ import annotations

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


def test_poses_arrive_at_the_scenario_rate_with_rising_sequence_numbers(tmp_path):
    lab = load_scenario("lab").mocap
    keys = VehicleKeys()
    with sitl(tmp_path, scenario="lab") as v:
        got = collect(v.zenoh_endpoint, [keys.mocap_pose, keys.truth_pose], 4.0)
    poses = [pc.decode(p) for _, p in got[keys.mocap_pose]]
    assert len(poses) > 60
    assert all(len(p) == pc.SIZE for _, p in got[keys.mocap_pose])
    assert all(p.frame == pc.FRAME_WORLD_FLU and p.flags == pc.FLAG_TRACKING_VALID for p in poses)
    seq = np.array([p.seq for p in poses])
    cap = np.array([p.capture_time_s for p in poses])
    assert np.all(np.diff(seq) > 0)   # 1 ms jitter cannot reorder 33 ms frames
    # Frame k is captured at the first 2 ms step at or after k / rate, stamped on the realtime clock.
    offset = cap - seq / lab["rate_hz"]
    assert np.ptp(offset) < 0.002 + 1e-6
    assert abs(cap[-1] - time.time()) < 10.0
    span = cap[-1] - cap[0]
    rate = (seq[-1] - seq[0]) / span            # frames captured per second, drops included
    received = (len(poses) - 1) / span
    assert rate == pytest.approx(lab["rate_hz"], rel=0.01)
    assert received == pytest.approx(lab["rate_hz"] * (1 - lab["dropout_probability"]), rel=0.05)
    # At rest on the floor, with the scenario's noise.
    pos = np.array([p.position for p in poses])
    assert np.abs(pos).max() < 10 * lab["position_noise_m"] + 1e-9
    assert pos.std(axis=0).max() == pytest.approx(lab["position_noise_m"], rel=0.35)

    truth = [pc.decode(p) for _, p in got[keys.truth_pose]]
    assert all(t.is_truth for t in truth)
    t_cap = np.array([t.capture_time_s for t in truth])
    t_seq = np.array([t.seq for t in truth])
    # captured at 100 Hz of simulated time; a busy machine may drop one on the way (congestion control DROP)
    assert (t_seq[-1] - t_seq[0]) / (t_cap[-1] - t_cap[0]) == pytest.approx(100.0, rel=0.01)
    assert len(truth) >= 0.95 * (t_seq[-1] - t_seq[0] + 1)
    assert all(np.allclose(t.position, 0.0) for t in truth)
