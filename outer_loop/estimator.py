"""Pose estimator: timestamped mocap samples -> x^w and its rate at the controller's rate.

Per axis (x, y, z, psi) a two-state Kalman filter (position, velocity) with a
white-noise-acceleration model runs on the samples' capture times. Its state
is kept at the newest capture time; the output for "now" is the open-loop
prediction from there (p + v (t_now - t_capture)), so latency is compensated
and a sample that arrives late never rewinds the filter. A sample older than
the newest one accepted is rejected (counted by the caller); yaw innovations
are wrapped, so the yaw estimate is continuous (unwrapped) through +-pi.

Innovation gate: a sample is refused, whole, when on any axis its innovation
exceeds gate_sigma innovation standard deviations plus what the vehicle's
largest acceleration could add over the time since the last accepted sample
(1/2 a_max h^2; a_max from the vehicle profile: thrust over mass, yaw torque
over inertia). A pose the vehicle cannot have reached (a second publisher
0.3 m off, a glitch 9 km away) never moves the estimate; after a gap the gate
widens with h, so a real stream is taken up again.

State layout (float64[8]) handed to the laws: [0:4] x^w = (x, y, z, psi),
[4:8] its rate.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import NamedTuple

import numpy as np

from bridge.config import Num, Text, load
from bridge.frames import wrap_angle
from bridge.kernel import kernel
from bridge.kernel_watch import entry_point

DEFAULT_FILE = Path(__file__).parent / "estimator.toml"

ESTIMATOR_SCHEMA = {
    "description": Text(),
    "accel_psd": Num(1e-6, 1e6, length=4),
    "measurement_sigma": Num(1e-7, 10.0, length=4),
    "initial_velocity_sigma": Num(1e-6, 100.0, length=4),
    "gate_sigma": Num(3.0, 100.0),
}


class EstimatorParams(NamedTuple):
    q: np.ndarray      # (4,) acceleration PSD per axis [m^2/s^3 or rad^2/s^3]
    r: np.ndarray      # (4,) measurement variance per axis
    p0_vel: np.ndarray  # (4,) initial velocity variance
    gate_sigma: float  # innovation gate [innovation standard deviations]
    accel_max: np.ndarray  # (4,) the vehicle's largest acceleration per axis [m/s^2, rad/s^2]


# estimator_update's answers (the caller counts the refusals by reason).
ACCEPTED, NON_FINITE, NOT_NEWER, INNOVATION = 0, 1, 2, 3
REFUSAL_NAMES = {NON_FINITE: "non_finite", NOT_NEWER: "not_newer", INNOVATION: "innovation_gate"}


class EstimatorMemory(NamedTuple):
    """The filter's mutable state (arrays changed in place)."""

    x: np.ndarray      # (4, 2) position, velocity per axis at t_state
    p: np.ndarray      # (4, 3) covariance [P00, P01, P11] per axis
    meta: np.ndarray   # (2,) t_state [s], initialized (0/1)


def accel_bound(profile: dict) -> np.ndarray:
    """The largest acceleration a vehicle can have on (x, y, z, psi), from its profile's values (the
    file sitl flies, read as data): all four rotors' thrust over the mass, all their yaw torque over
    the yaw inertia."""
    body, rotors = profile["body"], profile["rotors"]
    a = 4.0 * rotors["force_max_n"] / body["mass_kg"]
    return np.array([a, a, a, 4.0 * rotors["yaw_torque_max_nm"] / body["inertia_kg_m2"][2]])


def _default_profile() -> dict:
    from bridge.vehicle_profile import load_profile

    return load_profile("qball2").values


def load_estimator(path: str | Path = DEFAULT_FILE, profile: dict | None = None) -> EstimatorParams:
    """The filter of `path`, its gate sized for `profile`'s vehicle (default: the QBall 2's)."""
    v = load(path, ESTIMATOR_SCHEMA)
    accel_max = accel_bound(profile if profile is not None else _default_profile())
    return EstimatorParams(np.array(v["accel_psd"]), np.array(v["measurement_sigma"]) ** 2,
                           np.array(v["initial_velocity_sigma"]) ** 2, float(v["gate_sigma"]),
                           np.asarray(accel_max, dtype=float))


def new_memory() -> EstimatorMemory:
    return EstimatorMemory(np.zeros((4, 2)), np.zeros((4, 3)), np.zeros(2))


@kernel
def estimator_reset(mem):
    mem.x[:] = 0.0
    mem.p[:] = 0.0
    mem.meta[:] = 0.0


@kernel
def _innovation(ep, mem, i, dt, zi):
    """Axis i predicted dt ahead: (the sample's innovation, on the circle for yaw; the predicted variance)."""
    a, b, c = mem.p[i, 0], mem.p[i, 1], mem.p[i, 2]
    a1 = a + 2.0 * dt * b + dt * dt * c + ep.q[i] * dt ** 3 / 3.0
    innov = zi - (mem.x[i, 0] + mem.x[i, 1] * dt)
    if i == 3:
        innov = wrap_angle(innov)
    return innov, a1


@kernel
def estimator_update(ep, mem, t_capture, z):
    """Fuse one sample z = (x, y, z, psi) captured at t_capture: ACCEPTED, or why not (nothing changes then)."""
    for i in range(4):
        if not math.isfinite(z[i]):
            return NON_FINITE
    if not math.isfinite(t_capture):
        return NON_FINITE
    if mem.meta[1] == 0.0:
        for i in range(4):
            mem.x[i, 0] = z[i]
            mem.x[i, 1] = 0.0
            mem.p[i, 0] = ep.r[i]
            mem.p[i, 1] = 0.0
            mem.p[i, 2] = ep.p0_vel[i]
        mem.meta[0] = t_capture
        mem.meta[1] = 1.0
        return ACCEPTED
    dt = t_capture - mem.meta[0]
    if dt <= 0.0:
        return NOT_NEWER
    for i in range(4):   # the gate first: a refused sample changes nothing
        innov, a1 = _innovation(ep, mem, i, dt, z[i])
        if abs(innov) > ep.gate_sigma * math.sqrt(a1 + ep.r[i]) + 0.5 * ep.accel_max[i] * dt * dt:
            return INNOVATION
    for i in range(4):
        innov, a1 = _innovation(ep, mem, i, dt, z[i])
        b, c, q = mem.p[i, 1], mem.p[i, 2], ep.q[i]
        b1 = b + dt * c + q * dt * dt / 2.0
        c1 = c + q * dt
        pp, v0 = mem.x[i, 0] + mem.x[i, 1] * dt, mem.x[i, 1]
        s = a1 + ep.r[i]
        k0, k1 = a1 / s, b1 / s
        mem.x[i, 0] = pp + k0 * innov
        mem.x[i, 1] = v0 + k1 * innov
        mem.p[i, 0] = (1.0 - k0) * a1
        mem.p[i, 1] = (1.0 - k0) * b1
        mem.p[i, 2] = c1 - k1 * b1
    mem.meta[0] = t_capture
    return ACCEPTED


@kernel
def estimator_output(mem, t_now, out):
    """x^w and its rate predicted to t_now -> out[0:8]; returns the age of the newest sample [s] (inf if none)."""
    if mem.meta[1] == 0.0:
        return math.inf
    h = t_now - mem.meta[0]
    for i in range(4):
        out[i] = mem.x[i, 0] + mem.x[i, 1] * h
        out[4 + i] = mem.x[i, 1]
    return h


class PoseEstimator:
    """The estimator as an object, for the live process and for tests."""

    def __init__(self, params: EstimatorParams):
        self.params = params
        self.mem = new_memory()
        self.refusals = {name: 0 for name in REFUSAL_NAMES.values()}
        self._output = None

    @property
    def rejected(self) -> int:
        return sum(self.refusals.values())

    def reset(self) -> None:
        estimator_reset(self.mem)
        self.refusals = {name: 0 for name in REFUSAL_NAMES.values()}

    def update(self, t_capture: float, pose: np.ndarray) -> bool:
        code = estimator_update(self.params, self.mem, float(t_capture), np.asarray(pose, dtype=float))
        if code != ACCEPTED:
            self.refusals[REFUSAL_NAMES[code]] += 1
        return code == ACCEPTED

    def output(self, t_now: float) -> tuple[np.ndarray, float]:
        out = np.zeros(8)
        args = (self.mem, float(t_now), out)
        if self._output is None:
            # Call the compiled specialization directly (the live loop runs this at 500 Hz; the
            # dispatcher's per-call argument typing costs more than the filter).
            self._output = entry_point(estimator_output, args)
        return out, self._output(*args)
