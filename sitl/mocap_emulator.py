"""Motion capture as the scenario describes it: frames captured at its rate, late, noisy, sometimes lost.

Pure (the caller gives the time, the state and the generator). Frame k is
captured at the first simulation step at or after k / rate and stamped with
that step's time (the pose it carries is the state at that instant); it is
released to the wire latency_k later (sitl.sensors.draw_mocap: jitter can
reorder frames, as a real network can); a dropped frame is never released,
so the sequence number (= frame number k) shows the gap. Noise: position in W,
and a small rotation (roll, pitch, yaw noise) applied in the body frame.

One compiled kernel captures (capture_frames, with measured_pose): the live
sitl calls it through MocapEmulator, the batch flight (tools.flights.batch_flight)
from inside its compiled loop, so both capture the same frames at the same
steps with the same noise.
"""
from __future__ import annotations

import numpy as np

from bridge.delay_line import delay_pop, delay_push, new_delay_line
from bridge.frames import quat_of_euler, quat_product
from bridge.kernel import kernel
from bridge.pose_codec import FLAG_TRACKING_VALID, FLAG_TRUTH, FRAME_WORLD_FLU, Pose
from sitl.sensors import MOCAP_BLOCK as _BLOCK, draw_mocap

# Frame k is due at the first step whose time t has k * period <= t + this: the step times and k * period
# are both sums of floats, and an instant that falls on a step must not move to the next one by a rounding.
CAPTURE_TOLERANCE_S = 1e-9
POSE_SIZE = 7   # a captured pose: position (3) and attitude quaternion (w, x, y, z)
CAPTURED, NEED_DRAWS, LINE_FULL = 0, 1, 2   # why capture_frames returned


@kernel
def frame_due(frame, period_s, t):
    """Frame k is captured at the first step whose time t has k * period <= t (within the tolerance)."""
    return frame * period_s <= t + CAPTURE_TOLERANCE_S


@kernel
def measured_pose(x, noise, out):
    """The pose a camera reports of state x: its position plus the position noise, its attitude turned by
    the (roll, pitch, yaw) noise in the body frame, renormalized. out: (POSE_SIZE,)."""
    for k in range(3):
        out[k] = x[k] + noise[k]
    nw, nx, ny, nz = quat_of_euler(noise[3], noise[4], noise[5])
    w, qx, qy, qz = quat_product(x[6], x[7], x[8], x[9], nw, nx, ny, nz)
    norm = np.sqrt(w * w + qx * qx + qy * qy + qz * qz)
    out[3], out[4], out[5], out[6] = w / norm, qx / norm, qy / norm, qz / norm


@kernel
def capture_frames(frame, draw_base, t, x, period_s, latency, dropped, noise, due, order, used, counter,
                   capture_t, seqs, poses, drop_when_full, out):
    """Capture every frame due at step time t into the delay line (due, order, used, counter; the payloads
    in capture_t, seqs and poses by slot), released latency later; a dropped frame is counted, never held.

    The draws (latency, dropped, noise) hold frames draw_base onwards. out[0] is the next frame and out[1]
    the frames dropped so far, updated as they go; returns CAPTURED, or NEED_DRAWS / LINE_FULL with out[0]
    at the frame still to capture (a full line counts the frame as dropped instead when drop_when_full)."""
    while frame_due(frame, period_s, t):
        i = frame - draw_base
        if i >= latency.shape[0]:
            out[0] = frame
            return NEED_DRAWS
        if not dropped[i]:
            slot = delay_push(due, order, used, counter, t + latency[i])
            if slot < 0 and not drop_when_full:
                out[0] = frame
                return LINE_FULL
            if slot < 0:
                out[1] += 1
            else:
                capture_t[slot] = t
                seqs[slot] = frame
                measured_pose(x, noise[i], poses[slot])
        else:
            out[1] += 1
        frame += 1
    out[0] = frame
    return CAPTURED


class MocapEmulator:
    """The live face of capture_frames: draws made MOCAP_BLOCK frames at a time (as the batch flight draws
    them, sitl.sensors.draw_mocap_frames), a delay line that grows when full, poses out as Pose messages."""

    def __init__(self, mocap: dict, rng: np.random.Generator, source_id: int = 0, capacity: int = 64):
        self.mocap = mocap
        self.rng = rng
        self.period_s = 1.0 / mocap["rate_hz"]
        self.source_id = source_id
        self._line = new_delay_line(capacity)
        self._capture_t = np.zeros(capacity)
        self._seqs = np.zeros(capacity, dtype=np.int64)
        self._poses = np.zeros((capacity, POSE_SIZE))
        self._draws = draw_mocap(mocap, rng, _BLOCK)
        self._draw_base = 0
        self._out = np.zeros(2, dtype=np.int64)   # the next frame, frames dropped

    @property
    def next_frame(self) -> int:
        return int(self._out[0])

    @property
    def dropped(self) -> int:
        return int(self._out[1])

    def capture(self, t: float, x: np.ndarray) -> None:
        """Call once per simulation step with the time and the true state."""
        while True:
            d = self._draws
            why = capture_frames(self._out[0], self._draw_base, float(t), x, self.period_s, d.latency_s, d.dropped,
                                 d.noise, *self._line, self._capture_t, self._seqs, self._poses, False, self._out)
            if why == CAPTURED:
                return
            if why == NEED_DRAWS:
                self._draws = draw_mocap(self.mocap, self.rng, _BLOCK)
                self._draw_base += _BLOCK
            else:
                self._grow()

    def due(self, t: float) -> list[Pose]:
        """Frames whose release time has come, in release order."""
        due, order, used, _ = self._line
        out = []
        while True:
            slot = delay_pop(due, order, used, float(t))
            if slot < 0:
                return out
            p = self._poses[slot]
            out.append(Pose(int(self._seqs[slot]), float(self._capture_t[slot]), p[0:3].copy(), p[3:7].copy(),
                            FRAME_WORLD_FLU, FLAG_TRACKING_VALID, self.source_id))

    def _grow(self) -> None:
        n = len(self._capture_t)
        line = new_delay_line(2 * n)
        for new, old in zip(line, self._line, strict=True):   # due, order, used by slot; the push counter as it is
            new[:len(old)] = old
        self._line = line
        self._capture_t = np.concatenate([self._capture_t, np.zeros(n)])
        self._seqs = np.concatenate([self._seqs, np.zeros(n, dtype=np.int64)])
        self._poses = np.concatenate([self._poses, np.zeros((n, POSE_SIZE))])


def truth_pose(seq: int, t: float, x: np.ndarray, source_id: int = 0) -> Pose:
    """The exact state as a pose message (FLAG_TRUTH), for logging and evaluation."""
    return Pose(seq, t, x[0:3].copy(), x[6:10].copy(), FRAME_WORLD_FLU,
                FLAG_TRUTH | FLAG_TRACKING_VALID, source_id)
