"""Motion capture as the scenario describes it: frames captured at its rate, late, noisy, sometimes lost.

Pure (the caller gives the time, the state and the generator). Frame k is
captured at the first simulation step at or after k / rate and stamped with
that step's time (the pose it carries is the state at that instant); it is
released to the wire latency_k later (sitl.sensors.draw_mocap: jitter can
reorder frames, as a real network can); a dropped frame is never released,
so the sequence number (= frame number k) shows the gap. Noise: position in W,
and a small rotation (roll, pitch, yaw noise) applied in the body frame.
"""
from __future__ import annotations

import numpy as np

from bridge import frames
from bridge.delay_line import DelayLine
from bridge.pose_codec import FLAG_TRACKING_VALID, FLAG_TRUTH, FRAME_WORLD_FLU, Pose
from sitl.sensors import MOCAP_BLOCK as _BLOCK, draw_mocap


class MocapEmulator:
    def __init__(self, mocap: dict, rng: np.random.Generator, source_id: int = 0):
        self.mocap = mocap
        self.rng = rng
        self.period_s = 1.0 / mocap["rate_hz"]
        self.source_id = source_id
        self.next_frame = 0
        self._pending = DelayLine()   # in flight: released at capture + latency, in that order
        self._draws = None
        self._draw_base = 0
        self.dropped = 0

    def _draw(self, k: int):
        if self._draws is None or k - self._draw_base >= _BLOCK:
            self._draws = draw_mocap(self.mocap, self.rng, _BLOCK)
            self._draw_base = k
        i = k - self._draw_base
        return self._draws.latency_s[i], self._draws.dropped[i], self._draws.noise[i]

    def capture(self, t: float, x: np.ndarray) -> None:
        """Call once per simulation step with the time and the true state."""
        while self.next_frame * self.period_s <= t + 1e-9:
            k = self.next_frame
            self.next_frame += 1
            latency, dropped, noise = self._draw(k)
            if dropped:
                self.dropped += 1
                continue
            q = frames.quat_multiply(x[6:10], frames.quat_from_euler(noise[3], noise[4], noise[5]))
            pose = Pose(k, t, x[0:3] + noise[0:3], q / np.linalg.norm(q), FRAME_WORLD_FLU,
                        FLAG_TRACKING_VALID, self.source_id)
            self._pending.push(t + latency, pose)

    def due(self, t: float) -> list[Pose]:
        """Frames whose release time has come, in release order."""
        return self._pending.due(t)


def truth_pose(seq: int, t: float, x: np.ndarray, source_id: int = 0) -> Pose:
    """The exact state as a pose message (FLAG_TRUTH), for logging and evaluation."""
    return Pose(seq, t, x[0:3].copy(), x[6:10].copy(), FRAME_WORLD_FLU,
                FLAG_TRUTH | FLAG_TRACKING_VALID, source_id)
