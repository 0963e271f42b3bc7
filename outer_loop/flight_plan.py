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
vehicle cannot act on (on a vehicle whose climb loop has no integral action,
the QBall's, the climb asked grows by the profile's liftoff_climb_ramp_m_s2
per second until it lifts: a heavier vehicle needs more than the take-off
speed to leave the ground there; an autopilot with a vertical position
controller, ArduCopter's, lifts any vehicle it can on the take-off speed, and
a ramp there only meets the lift-off with a climb far above it: 0.25-0.33 m
of overshoot on ArduPilot's binary); from lift-off the reference starts where the vehicle is,
at its climb rate, and the law flies it. The take-off ends when the reference
arrives; then the start point is held for `settle_s`; then the trajectory runs
for `duration_s` (its own time starts at 0 there, so a live run's RMS window
10-35 s is the batch run's); then its last point is held for `hold_s`, and the
plan asks for LAND. A take-off that has not arrived after `takeoff_timeout_s`
(TAKEOFF_TIMEOUT_S by default: the vehicle never lifted) goes to LAND as well.

The plan is compiled (plan_advance, plan_phase, plan_reference on a PlanData
of arrays): the batch loop (tools.flights.batch_flight) flies these functions, and
FlightPlan, the live process's object, runs the same functions' Python
bodies (no per-call typing cost in a 500 Hz Python loop).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from bridge.frames import wrap_angle
from bridge.kernel import kernel
from outer_loop import cycle
from outer_loop.references import Reference, reference_at

# The live loop samples the reference once per cycle from Python: the plain-Python
# body of the compiled function (same code) avoids numba's per-call argument typing.
_sample = reference_at.py_func

TAKEOFF, SETTLE, TRACK, HOLD, LAND = "takeoff", "settle", "track", "hold", "land"
WAIT = "wait"   # before the plan starts (a shadow run lined up with a replay)
_NAMES = {cycle.TAKEOFF: TAKEOFF, cycle.SETTLE: SETTLE, cycle.TRACK: TRACK, cycle.HOLD: HOLD, cycle.LAND: LAND}
TAKEOFF_SPEED_M_S = 0.5     # within every profile's climb limit (ArduCopter's default is 2.5 m/s up)
TAKEOFF_ACCEL_M_S2 = 0.5    # half ArduCopter's default WPNAV_ACCEL_Z: the vehicle can follow it
TAKEOFF_LEAD_M = 0.15       # the most the reference may lead the vehicle along the take-off line
TAKEOFF_TIMEOUT_S = 30.0
LIFTOFF_M = 0.05            # above its resting height, the vehicle has left the ground
# The plain climb asked for on the ground grows by a ramp per second (the profile's
# outer_loop.liftoff_climb_ramp_m_s2, up to the vehicle's climb limit; this by default): an autopilot whose
# climb loop has no integrator (the QBall's) lifts a heavier-than-nominal vehicle only when asked for more
# than the take-off speed.
LIFTOFF_CLIMB_RAMP_M_S2 = 0.5
HOLD_S = 3.0                # long enough to stop (LAND itself holds no position)

# PlanData.state slots
_LEG, _S, _V, _A, _T, _TAKEOFF_S, _FAILED, _ON_GROUND, _N_LEGS, _DYAW, _FLOOR_SINCE = range(11)
_STATE_SIZE = 11
# On the floor this long after the take-off is a floor contact (plan_floor_contact): longer than a HEARTBEAT's
# period, so that a vehicle someone else disarmed (it falls) is told as that, from the heartbeat, first.
FLOOR_CONTACT_S = 1.0


class PlanData(NamedTuple):
    legs: np.ndarray       # (2, 7): each take-off leg's start (3), direction (3), length
    start_w: np.ndarray    # (4,) where the vehicle rested (x, y, z, psi)
    first: np.ndarray      # (12,) the trajectory at its t = 0
    last: np.ndarray       # (12,) ... and at its end
    times: np.ndarray      # (5,) settle_s, duration_s, hold_s, takeoff_timeout_s, the lift-off climb's ramp [m/s2]
    # (11,) leg, s, v, a, last t, takeoff_s (nan: not yet), failed, on_ground, number of legs, the turn
    # from the resting yaw to the trajectory's, since when it has been down on the floor (nan: it is not)
    state: np.ndarray


def new_plan(trajectory: Reference, duration_s: float = 35.0, settle_s: float = 4.0, hold_s: float = HOLD_S,
             takeoff_timeout_s: float = TAKEOFF_TIMEOUT_S,
             liftoff_ramp_m_s2: float = LIFTOFF_CLIMB_RAMP_M_S2) -> PlanData:
    """A plan for the trajectory, not started (plan_start gives it where the vehicle rests)."""
    first, last = np.zeros(12), np.zeros(12)
    _sample(trajectory, 0.0, first)
    _sample(trajectory, duration_s, last)
    return PlanData(np.zeros((2, 7)), np.zeros(4), first, last,
                    np.array([settle_s, duration_s, hold_s, takeoff_timeout_s, liftoff_ramp_m_s2]),
                    np.zeros(_STATE_SIZE))


@kernel
def plan_start(p, start_w, climb_request):
    """Start the plan from where the vehicle rests (x, y, z, psi): its take-off legs, straight up to the
    trajectory's start height, then level to its t = 0 point. climb_request: the caller asks the autopilot
    for a plain climb until the vehicle has lifted (a normalized law; the reference waits at rest until
    then); a law that commands thrust itself (a direct one) lifts the vehicle by following the reference,
    which then leaves at once (led by at most TAKEOFF_LEAD_M: the thrust it asks stays bounded)."""
    st = p.state
    for i in range(_STATE_SIZE):
        st[i] = 0.0
    st[_FLOOR_SINCE] = math.nan
    for i in range(4):
        p.start_w[i] = start_w[i]
    n = 0
    for k in range(2):
        # leg k from a to b: straight up from the rest, then level to the first point
        a = (start_w[0], start_w[1], start_w[2] if k == 0 else p.first[2])
        b = (start_w[0], start_w[1], p.first[2]) if k == 0 else (p.first[0], p.first[1], p.first[2])
        length = math.sqrt((b[0] - a[0]) ** 2 + (b[1] - a[1]) ** 2 + (b[2] - a[2]) ** 2)
        if length > 1e-6:
            for i in range(3):
                p.legs[n, i] = a[i]
                p.legs[n, 3 + i] = (b[i] - a[i]) / length
            p.legs[n, 6] = length
            n += 1
    st[_N_LEGS] = n
    st[_TAKEOFF_S] = 0.0 if n == 0 else math.nan
    st[_ON_GROUND] = 1.0 if n > 0 and climb_request else 0.0
    st[_DYAW] = wrap_angle(p.first[3] - start_w[3])


@kernel
def plan_advance(p, t, position_w, velocity_w):
    """Move the take-off reference to plan time t, given the vehicle's measured position and velocity (W)."""
    st = p.state
    dt = min(0.1, max(0.0, t - st[_T]))
    st[_T] = max(st[_T], t)
    if not math.isnan(st[_TAKEOFF_S]) or st[_FAILED] != 0.0:
        return
    if t >= p.times[3]:
        st[_FAILED] = 1.0
        return
    if dt <= 0.0:
        return
    k = int(st[_LEG])
    length = p.legs[k, 6]
    progress = 0.0
    rate = 0.0
    for i in range(3):
        progress += (position_w[i] - p.legs[k, i]) * p.legs[k, 3 + i]
        rate += velocity_w[i] * p.legs[k, 3 + i]
    if st[_ON_GROUND] != 0.0:
        if position_w[2] - p.start_w[2] < LIFTOFF_M:
            return
        st[_ON_GROUND] = 0.0    # lifted: the reference starts where the vehicle is, as fast as it climbs
        st[_S] = min(max(0.0, progress), length)
        st[_V] = min(TAKEOFF_SPEED_M_S, max(0.0, rate))
    remaining = length - st[_S]
    v_target = min(TAKEOFF_SPEED_M_S, math.sqrt(2.0 * TAKEOFF_ACCEL_M_S2 * max(0.0, remaining)))
    if st[_S] - progress > TAKEOFF_LEAD_M:
        v_target = 0.0          # the vehicle is not following (yet): wait for it
    st[_A] = max(-TAKEOFF_ACCEL_M_S2, min(TAKEOFF_ACCEL_M_S2, (v_target - st[_V]) / dt))
    st[_V] = max(0.0, st[_V] + st[_A] * dt)
    st[_S] += st[_V] * dt
    if st[_S] >= length - 1e-4 or (remaining < 0.01 and st[_V] < 0.01):
        st[_S] = st[_V] = st[_A] = 0.0
        st[_LEG] += 1.0
        if int(st[_LEG]) == int(st[_N_LEGS]):
            st[_LEG] -= 1.0
            st[_S] = length
            st[_TAKEOFF_S] = t


@kernel
def plan_floor_contact(p, t, phase, usable, z_w, z_ref):
    """Down on the floor after the take-off for FLOOR_CONTACT_S: the measured height z_w [m] below the
    lift-off height over where the vehicle rested, from settle to hold, while the reference z_ref is well
    above it (a trajectory that runs along the floor is no contact); a pose not usable judges nothing."""
    st = p.state
    ground = p.start_w[2]
    down = usable and cycle.SETTLE <= phase <= cycle.HOLD and z_w - ground < LIFTOFF_M \
        and z_ref - ground > 2.0 * LIFTOFF_M
    if not down:
        if usable:
            st[_FLOOR_SINCE] = math.nan
        return False
    if math.isnan(st[_FLOOR_SINCE]):
        st[_FLOOR_SINCE] = t
    return t - st[_FLOOR_SINCE] >= FLOOR_CONTACT_S


@kernel
def plan_on_ground(p):
    """The take-off has not seen the vehicle leave the ground yet (the caller asks for a plain climb)."""
    return p.state[_ON_GROUND] != 0.0


@kernel
def plan_takeoff_failed(p):
    """The vehicle had not reached the start point when the take-off timed out (the plan lands)."""
    return p.state[_FAILED] != 0.0


@kernel
def liftoff_climb(p, t, climb_max_m_s):
    """The plain climb rate to ask for at plan time t while the vehicle is still on the ground."""
    return min(climb_max_m_s, TAKEOFF_SPEED_M_S + p.times[4] * max(0.0, t))


@kernel
def plan_phase(p, t):
    """The phase at plan time t (outer_loop.cycle's numbers)."""
    takeoff_s = p.state[_TAKEOFF_S]
    if p.state[_FAILED] != 0.0:
        return cycle.LAND
    if math.isnan(takeoff_s) or t < takeoff_s:
        return cycle.TAKEOFF
    start = takeoff_s + p.times[0]
    if t < start:
        return cycle.SETTLE
    if t < start + p.times[1]:
        return cycle.TRACK
    if t < start + p.times[1] + p.times[2]:
        return cycle.HOLD
    return cycle.LAND


@kernel
def trajectory_time(p, t):
    """Time on the trajectory's own clock: negative before tracking starts (-settle_s until the take-off
    has ended, when the clock's zero is not known yet)."""
    takeoff_s = p.state[_TAKEOFF_S]
    return -p.times[0] if math.isnan(takeoff_s) else t - takeoff_s - p.times[0]


@kernel
def plan_reference(p, ph, out):
    """The 12-vector (x^w_d, its rate, its acceleration) in phase ph (plan_phase's, now) into out, but
    while tracking: then True, and the caller samples the trajectory at trajectory_time (compiled or not,
    as the caller runs: the phase is the caller's too, so a Python caller never enters compiled code)."""
    if ph == cycle.TRACK:
        return True
    for i in range(12):
        out[i] = 0.0
    if ph == cycle.HOLD or ph == cycle.LAND:
        for i in range(4):
            out[i] = p.last[i]
        return False
    if ph == cycle.SETTLE:
        for i in range(4):
            out[i] = p.first[i]
        return False
    st = p.state
    k = int(st[_LEG])
    n = int(st[_N_LEGS])
    length = p.legs[k, 6]
    # the yaw turns on the level leg (or on the only one)
    turning = k == n - 1 and (n == 1 or k == 1)
    frac = st[_S] / length if turning else 0.0
    for i in range(3):
        out[i] = p.legs[k, i] + p.legs[k, 3 + i] * st[_S]
        out[4 + i] = p.legs[k, 3 + i] * st[_V]
        out[8 + i] = p.legs[k, 3 + i] * st[_A]
    out[3] = p.start_w[3] + st[_DYAW] * frac
    if turning:
        out[7] = st[_DYAW] * st[_V] / length
        out[11] = st[_DYAW] * st[_A] / length
    return False


_start, _advance, _phase, _traj_time, _reference = (plan_start.py_func, plan_advance.py_func, plan_phase.py_func,
                                                    trajectory_time.py_func, plan_reference.py_func)


class FlightPlan:
    """The live process's plan: the compiled functions' bodies on one PlanData."""

    def __init__(self, trajectory: Reference, start_w: np.ndarray, duration_s: float = 35.0, settle_s: float = 4.0,
                 hold_s: float = HOLD_S, takeoff_timeout_s: float = TAKEOFF_TIMEOUT_S, climb_request: bool = True,
                 liftoff_ramp_m_s2: float = LIFTOFF_CLIMB_RAMP_M_S2):
        self.trajectory = trajectory
        self.data = new_plan(trajectory, duration_s, settle_s, hold_s, takeoff_timeout_s, liftoff_ramp_m_s2)
        _start(self.data, np.asarray(start_w, dtype=float), climb_request)
        self.start_w, self.first, self.last = self.data.start_w, self.data.first, self.data.last
        self.duration_s, self.settle_s, self.hold_s = duration_s, settle_s, hold_s
        self._out = np.zeros(12)

    def advance(self, t: float, position_w, velocity_w=(0.0, 0.0, 0.0)) -> None:
        """Move the take-off reference to plan time t, given the vehicle's measured position and velocity (W)."""
        _advance(self.data, t, np.asarray(position_w, dtype=float), np.asarray(velocity_w, dtype=float))

    @property
    def liftoff_ramp_m_s2(self) -> float:
        return float(self.data.times[4])

    @property
    def takeoff_s(self) -> float | None:
        v = self.data.state[_TAKEOFF_S]
        return None if math.isnan(v) else float(v)

    @property
    def takeoff_failed(self) -> bool:
        return bool(plan_takeoff_failed.py_func(self.data))

    @property
    def on_ground(self) -> bool:
        return bool(plan_on_ground.py_func(self.data))

    @property
    def track_start_s(self) -> float | None:
        return None if self.takeoff_s is None else self.takeoff_s + self.settle_s

    def phase(self, t: float) -> str:
        return _NAMES[_phase(self.data, t)]

    def liftoff_climb(self, t: float, climb_max_m_s: float) -> float:
        return liftoff_climb.py_func(self.data, t, climb_max_m_s)

    def trajectory_time(self, t: float) -> float:
        return _traj_time(self.data, t)

    def reference(self, t: float) -> np.ndarray:
        """The 12-vector (x^w_d, its rate, its acceleration) at plan time t."""
        if _reference(self.data, _phase(self.data, t), self._out):
            _sample(self.trajectory, self.trajectory_time(t), self._out)
        return self._out.copy()
