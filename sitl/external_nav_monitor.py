"""What `sitl` does with an external navigation source (VISION_POSITION_ESTIMATE, ATT_POS_MOCAP): count it
and measure it against its own truth at the pose's capture time (pure: the caller gives times and states).

The simulated autopilot flies on the simulator's state, so an external pose
changes nothing it does; what a hardware set-up needs from it is the check
that the pose reaching the autopilot is the vehicle's pose: right frame,
right sign, right time. The truth of the last HISTORY_S is kept at every
simulation step; each received pose is compared with the truth at its capture
time (a pose older than that, or from the future, is counted, not compared).
"""
from __future__ import annotations

import math

import numpy as np

from bridge.frames import wrap_angle

HISTORY_S = 2.0


class TruthHistory:
    """Ring of (t, x, y, z, yaw) at every step (steps are dt apart, so a time maps to a slot directly)."""

    def __init__(self, dt: float, span_s: float = HISTORY_S):
        self.dt = dt
        self.n = int(math.ceil(span_s / dt)) + 1
        self.buf = np.full((self.n, 5), np.nan)
        self.i = 0

    def record(self, t: float, position_w, yaw: float) -> None:
        row = self.buf[self.i % self.n]
        row[0] = t
        row[1:4] = position_w
        row[4] = yaw
        self.i += 1

    def at(self, t: float) -> np.ndarray | None:
        """(x, y, z, yaw) at t, linearly interpolated (yaw along the short way); None outside the span.
        O(1): it runs inside sitl's loop for every external pose."""
        if self.i == 0:
            return None
        kept = min(self.i, self.n)
        t_new = self.buf[(self.i - 1) % self.n, 0]
        back = (t_new - t) / self.dt          # steps before the newest
        if not 0.0 <= back <= kept - 1:
            return None
        k = int(math.floor(back))
        b = self.buf[(self.i - 1 - k) % self.n]
        if back == k:
            return b[1:5].copy()
        a = self.buf[(self.i - 2 - k) % self.n]    # one step older
        w = (t - a[0]) / (b[0] - a[0])
        out = a[1:5] + w * (b[1:5] - a[1:5])
        out[3] = a[4] + w * wrap_angle(b[4] - a[4])
        return out


class ExternalNavMonitor:
    def __init__(self, history: TruthHistory):
        self.history = history
        self.counts = {"received": 0, "compared": 0, "outside_history": 0}
        self._err = []          # (position error [m], yaw error [rad]) of the last comparisons
        self.last_age_s = math.nan

    def receive(self, kind: str, t_capture_sim: float, position_w: np.ndarray, yaw: float, t_now_sim: float) -> None:
        self.counts["received"] += 1
        self.counts[kind] = self.counts.get(kind, 0) + 1
        self.last_age_s = t_now_sim - t_capture_sim
        truth = self.history.at(t_capture_sim)
        if truth is None:
            self.counts["outside_history"] += 1
            return
        self.counts["compared"] += 1
        self._err.append((float(np.linalg.norm(position_w - truth[0:3])), abs(wrap_angle(yaw - truth[3]))))
        if len(self._err) > 10_000:
            del self._err[:5_000]

    def summary(self) -> dict:
        e = np.array(self._err) if self._err else np.zeros((0, 2))
        def stats(col):
            if not len(e):
                return None
            return {"mean": float(e[:, col].mean()), "rms": float(np.sqrt(np.mean(e[:, col] ** 2))),
                    "max": float(e[:, col].max())}
        return {"counts": dict(self.counts), "position_error_m": stats(0), "yaw_error_rad": stats(1),
                "last_age_s": None if math.isnan(self.last_age_s) else self.last_age_s}
