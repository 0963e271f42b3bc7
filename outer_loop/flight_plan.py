"""A live flight's plan: take off to the reference's start point, settle, fly the trajectory, hold, land.

Pure (the caller gives the plan time and, for the take-off, the measured
position). The take-off is closed on the measured position: a reference moves
straight up from where the vehicle rests to the trajectory's start height, then
level to the trajectory's t = 0 point (turning to its yaw on the way), each leg
at most TAKEOFF_SPEED_M_S, accelerating and braking at most TAKEOFF_ACCEL_M_S2
(so it arrives with zero velocity, no step for the law to overshoot on), and it
waits whenever it leads the vehicle's own progress along the leg by more than
TAKEOFF_LEAD_M. An autopilot that spools its motors up
before it leaves the ground (ArduCopter takes seconds) therefore never faces a
reference far above it: the law's error, and with it the climb it asks for and
anything it integrates, stays bounded by the lead, and nothing is left to
overshoot with once the vehicle lifts. Until the vehicle is LIFTOFF_M above
where it rested, the reference stays there and `on_ground` is true: the caller
then asks the autopilot for a plain climb at TAKEOFF_SPEED_M_S instead of
stepping its law, so no adaptation or integral action runs on errors the
vehicle cannot act on; from lift-off the reference starts where the vehicle is,
at its climb rate, and the law flies it. The take-off ends when the reference
arrives; then the start point is held for `settle_s`; then the trajectory runs
for `duration_s` (its own time starts at 0 there, so a live run's RMS window
10-35 s is the batch run's); then its last point is held for `hold_s`, and the
plan asks for LAND. A take-off that has not arrived after `takeoff_timeout_s`
(TAKEOFF_TIMEOUT_S by default: the vehicle never lifted) goes to LAND as well.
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
TAKEOFF_SPEED_M_S = 0.5     # within every profile's climb limit (ArduCopter's default is 2.5 m/s up)
TAKEOFF_ACCEL_M_S2 = 0.5    # half ArduCopter's default WPNAV_ACCEL_Z: the vehicle can follow it
TAKEOFF_LEAD_M = 0.15       # the most the reference may lead the vehicle along the take-off line
TAKEOFF_TIMEOUT_S = 30.0
LIFTOFF_M = 0.05            # above its resting height, the vehicle has left the ground


class FlightPlan:
    def __init__(self, trajectory: Reference, start_w: np.ndarray, duration_s: float = 35.0, settle_s: float = 4.0,
                 hold_s: float = 3.0, takeoff_timeout_s: float = TAKEOFF_TIMEOUT_S):
        # hold: long enough to stop (LAND itself holds no position)
        self.trajectory = trajectory
        self.start_w = np.asarray(start_w, dtype=float)
        self.duration_s, self.settle_s, self.hold_s = duration_s, settle_s, hold_s
        self.takeoff_timeout_s = takeoff_timeout_s
        self.first = trajectory.sample(0.0)
        self.last = trajectory.sample(duration_s)
        self._out = np.zeros(12)
        above = np.array([self.start_w[0], self.start_w[1], self.first[2]])
        legs = (_Leg(self.start_w[0:3], above), _Leg(above, self.first[0:3]))
        self._legs = [leg for leg in legs if leg.length > 1e-6]
        self._dyaw = (self.first[3] - self.start_w[3] + math.pi) % (2 * math.pi) - math.pi
        self._leg = 0
        self._s = self._v = self._a = 0.0       # the take-off reference on its leg: progress, speed, acceleration
        self._t = 0.0
        self.takeoff_s: float | None = 0.0 if not self._legs else None   # when the take-off arrived
        self.takeoff_failed = False
        self.on_ground = self.takeoff_s is None

    # -- the take-off, closed on the measured position ------------------------------------
    def advance(self, t: float, position_w, velocity_w=(0.0, 0.0, 0.0)) -> None:
        """Move the take-off reference to plan time t, given the vehicle's measured position and velocity (W)."""
        dt = min(0.1, max(0.0, t - self._t))
        self._t = max(self._t, t)
        if self.takeoff_s is not None or self.takeoff_failed:
            return
        if t >= self.takeoff_timeout_s:
            self.takeoff_failed = True
            return
        if dt <= 0.0:
            return
        leg = self._legs[self._leg]
        progress = float(np.dot(np.asarray(position_w, dtype=float)[0:3] - leg.start, leg.direction))
        if self.on_ground:
            if float(position_w[2]) - self.start_w[2] < LIFTOFF_M:
                return
            self.on_ground = False    # lifted: the reference starts where the vehicle is, as fast as it climbs
            rate = float(np.dot(np.asarray(velocity_w, dtype=float)[0:3], leg.direction))
            self._s = min(max(0.0, progress), leg.length)
            self._v = min(TAKEOFF_SPEED_M_S, max(0.0, rate))
        remaining = leg.length - self._s
        v_target = min(TAKEOFF_SPEED_M_S, math.sqrt(2.0 * TAKEOFF_ACCEL_M_S2 * max(0.0, remaining)))
        if self._s - progress > TAKEOFF_LEAD_M:
            v_target = 0.0          # the vehicle is not following (yet): wait for it
        self._a = max(-TAKEOFF_ACCEL_M_S2, min(TAKEOFF_ACCEL_M_S2, (v_target - self._v) / dt))
        self._v = max(0.0, self._v + self._a * dt)
        self._s += self._v * dt
        if self._s >= leg.length - 1e-4 or (remaining < 0.01 and self._v < 0.01):
            self._s, self._v, self._a = 0.0, 0.0, 0.0
            self._leg += 1
            if self._leg == len(self._legs):
                self._leg -= 1
                self._s = leg.length
                self.takeoff_s = t

    @property
    def track_start_s(self) -> float | None:
        return None if self.takeoff_s is None else self.takeoff_s + self.settle_s

    # -- phases and references --------------------------------------------------------------
    def phase(self, t: float) -> str:
        if self.takeoff_failed:
            return LAND
        if self.takeoff_s is None or t < self.takeoff_s:
            return TAKEOFF
        start = self.takeoff_s + self.settle_s
        if t < start:
            return SETTLE
        if t < start + self.duration_s:
            return TRACK
        if t < start + self.duration_s + self.hold_s:
            return HOLD
        return LAND

    def trajectory_time(self, t: float) -> float:
        """Time on the trajectory's own clock: negative before tracking starts (-settle_s until the take-off
        has ended, when the clock's zero is not known yet)."""
        return -self.settle_s if self.takeoff_s is None else t - self.takeoff_s - self.settle_s

    def reference(self, t: float) -> np.ndarray:
        """The 12-vector (x^w_d, its rate, its acceleration) at plan time t."""
        ph = self.phase(t)
        out = np.zeros(12)
        if ph == TRACK:
            _sample(self.trajectory, self.trajectory_time(t), self._out)
            return self._out.copy()
        if ph in (HOLD, LAND):
            out[0:4] = self.last[0:4]
            return out
        if ph == SETTLE:
            out[0:4] = self.first[0:4]
            return out
        leg = self._legs[self._leg]
        # the yaw turns on the level leg (or on the only one)
        turning = self._leg == len(self._legs) - 1 and (len(self._legs) == 1 or self._leg == 1)
        frac = self._s / leg.length if turning else 0.0
        out[0:3] = leg.start + leg.direction * self._s
        out[3] = self.start_w[3] + self._dyaw * frac
        out[4:7] = leg.direction * self._v
        out[8:11] = leg.direction * self._a
        if turning:
            out[7] = self._dyaw * self._v / leg.length
            out[11] = self._dyaw * self._a / leg.length
        return out


class _Leg:
    """A straight piece of the take-off path."""

    def __init__(self, start: np.ndarray, end: np.ndarray):
        self.start = np.array(start, dtype=float)
        line = np.asarray(end, dtype=float) - self.start
        self.length = float(np.linalg.norm(line))
        self.direction = line / self.length if self.length > 1e-6 else np.zeros(3)
