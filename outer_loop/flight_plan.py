"""A live flight's plan: take off to the reference's start point, settle, fly the trajectory, hold, land.

Pure (the caller gives the plan time). The take-off is a smooth move from
where the vehicle rests to the trajectory's t = 0 point, p(s) = p0 + (p1 - p0)
(1 - cos(pi s)) / 2 over T (velocity and acceleration analytic, zero at both
ends), so the law flies it like any reference; then the start point is held
for `settle_s`; then the trajectory runs for `duration_s` (its own time
starts at 0 there, so a live run's RMS window 10-35 s is the batch run's);
then its last point is held for `hold_s`, and the plan asks for LAND.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from outer_loop.references import Reference, reference_at

# The live loop samples the reference once per cycle from Python: the plain-Python
# body of the compiled function (same code) avoids numba's per-call argument typing.
_sample = reference_at.py_func

TAKEOFF, SETTLE, TRACK, HOLD, LAND = "takeoff", "settle", "track", "hold", "land"
WAIT = "wait"   # before the plan starts (a shadow run lined up with a replay)
TAKEOFF_SPEED_M_S = 0.4   # mean speed of the move to the start point


@dataclass
class FlightPlan:
    trajectory: Reference
    start_w: np.ndarray          # (4,) where the vehicle rests: x, y, z, psi
    duration_s: float = 35.0
    settle_s: float = 4.0
    hold_s: float = 3.0   # long enough to stop: LAND itself holds no position

    def __post_init__(self):
        self.first = self.trajectory.sample(0.0)
        self.last = self.trajectory.sample(self.duration_s)
        self._out = np.zeros(12)
        dist = float(np.linalg.norm(self.first[0:3] - self.start_w[0:3]))
        self.takeoff_s = max(3.0, dist / TAKEOFF_SPEED_M_S)
        self.track_start_s = self.takeoff_s + self.settle_s
        self.track_end_s = self.track_start_s + self.duration_s
        self.land_s = self.track_end_s + self.hold_s

    def phase(self, t: float) -> str:
        if t < self.takeoff_s:
            return TAKEOFF
        if t < self.track_start_s:
            return SETTLE
        if t < self.track_end_s:
            return TRACK
        if t < self.land_s:
            return HOLD
        return LAND

    def trajectory_time(self, t: float) -> float:
        return t - self.track_start_s

    def reference(self, t: float) -> np.ndarray:
        """The 12-vector (x^w_d, its rate, its acceleration) at plan time t."""
        ph = self.phase(t)
        if ph == TRACK:
            _sample(self.trajectory, self.trajectory_time(t), self._out)
            return self._out.copy()
        if ph in (HOLD, LAND):
            out = np.zeros(12)
            out[0:4] = self.last[0:4]
            return out
        if ph == SETTLE:
            out = np.zeros(12)
            out[0:4] = self.first[0:4]
            return out
        s = t / self.takeoff_s
        w = math.pi / self.takeoff_s
        delta = np.zeros(4)
        delta[0:3] = self.first[0:3] - self.start_w[0:3]
        delta[3] = (self.first[3] - self.start_w[3] + math.pi) % (2 * math.pi) - math.pi
        out = np.zeros(12)
        out[0:4] = self.start_w[0:4] + delta * (1 - math.cos(math.pi * s)) / 2
        out[4:8] = delta * w * math.sin(math.pi * s) / 2
        out[8:12] = delta * w * w * math.cos(math.pi * s) / 2
        return out
