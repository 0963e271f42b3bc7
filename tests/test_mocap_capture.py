"""Motion capture is one kernel (sitl.mocap_emulator.capture_frames): the live emulator and the batch flight
capture the same frames at the same steps with the same noise, at any camera rate."""
from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from bridge.delay_line import delay_pop, new_delay_line
from bridge.frames import euler_from_quat
from sitl.mocap_emulator import POSE_SIZE, capture_frames, MocapEmulator
from sitl.scenario import load_scenario
from sitl.sensors import draw_mocap_frames

STEP_HZ = 500
DT = 1.0 / STEP_HZ   # step times as sitl and the batch flight make them: tick * dt
STEPS = 30_000   # 60 s


def _state(i: int) -> np.ndarray:
    """A moving, turning vehicle: the pose a frame carries tells the step it was captured at."""
    x = np.zeros(17)
    t = i * DT
    x[0:3] = (np.sin(t), np.cos(0.7 * t), 0.01 * i)
    x[6:10] = (np.cos(0.3 * t), 0.0, 0.0, np.sin(0.3 * t))
    return x


def _live(mocap, seed):
    emu = MocapEmulator(mocap, np.random.default_rng(seed))
    got = []
    for i in range(STEPS):
        t = i * DT
        emu.capture(t, _state(i))
        got += [(i, p.seq, p.capture_time_s, *p.position, *p.quaternion) for p in emu.due(t)]
    return np.array(got), emu.dropped


def _batch(mocap, seed):
    """The batch loop's use of the kernel (tools.flights.batch_flight._fly): every frame drawn up front, one
    call per step, a full line counting as a drop."""
    period = 1.0 / mocap["rate_hz"]
    d = draw_mocap_frames(mocap, np.random.default_rng(seed), int(STEPS / STEP_HZ / period) + 2)
    cap = 64
    line = new_delay_line(cap)
    capture_t, seqs, poses = np.zeros(cap), np.zeros(cap, dtype=np.int64), np.zeros((cap, POSE_SIZE))
    out = np.zeros(2, dtype=np.int64)
    got = []
    for i in range(STEPS):
        t = i * DT
        capture_frames(out[0], 0, t, _state(i), period, d.latency_s, d.dropped, d.noise, *line, capture_t, seqs,
                       poses, True, out)
        while (slot := delay_pop(line[0], line[1], line[2], t)) >= 0:
            got.append((i, seqs[slot], capture_t[slot], *poses[slot]))
    return np.array(got), int(out[1])


@pytest.mark.parametrize("rate_hz", [30.0, 120.0, 360.0])
def test_live_and_batch_capture_the_same_frames_at_the_same_steps(rate_hz):
    mocap = dict(load_scenario("lab").mocap, rate_hz=rate_hz, dropout_probability=0.05)
    live, live_dropped = _live(mocap, seed=7)
    batch, batch_dropped = _batch(mocap, seed=7)
    assert live_dropped == batch_dropped > 0
    assert live.shape == batch.shape and len(live) > 0.9 * rate_hz * STEPS / STEP_HZ
    assert np.array_equal(live, batch)   # release step, frame, capture time, position and quaternion, bit for bit


@pytest.mark.parametrize("rate_hz", [30, 120, 360])
def test_frame_k_is_captured_at_the_first_step_at_or_after_k_over_the_rate(rate_hz):
    """In exact arithmetic: a frame whose instant falls on a step is captured at that step (the batch's old
    float comparison moved some of them a step later)."""
    mocap = dict(load_scenario("lab").mocap, rate_hz=float(rate_hz), dropout_probability=0.0, latency_s=0.0,
                 latency_jitter_s=0.0)
    live, _ = _live(mocap, seed=1)
    for step, seq, capture_t in live[:, 0:3]:
        first = -(-Fraction(int(seq), rate_hz) * STEP_HZ // 1)   # ceil(k / rate * step rate)
        assert step == first and capture_t == step * DT, (seq, step, first)


def test_a_pose_carries_the_noise_as_a_body_rotation():
    mocap = dict(load_scenario("lab").mocap, rate_hz=100.0, dropout_probability=0.0, latency_s=0.0,
                 latency_jitter_s=0.0, yaw_noise_rad=0.01, tilt_noise_rad=0.0, position_noise_m=0.0)
    live, _ = _live(mocap, seed=3)
    d = draw_mocap_frames(mocap, np.random.default_rng(3), len(live))
    for row in live[:50]:
        seq, step = int(row[1]), int(row[0])
        yaw_true = euler_from_quat(_state(step)[6:10])[2]
        assert euler_from_quat(row[6:10])[2] == pytest.approx(yaw_true + d.noise[seq, 5], abs=1e-12)
        assert np.allclose(row[3:6], _state(step)[0:3])
