"""Pose estimator: timestamped mocap samples -> x^w and its rate at the controller's rate.

Per axis (x, y, z, psi) a two-state Kalman filter (position, velocity) with a
white-noise-acceleration model runs on the samples' capture times. Its state
is kept at the newest capture time; the output for "now" is the open-loop
prediction from there (p + v (t_now - t_capture)), so latency is compensated
and a sample that arrives late never rewinds the filter. A sample older than
the newest one accepted is rejected (counted by the caller); yaw innovations
are wrapped, so the yaw estimate is continuous (unwrapped) through +-pi.

State layout (float64[8]) handed to the laws: [0:4] x^w = (x, y, z, psi),
[4:8] its rate.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import NamedTuple

import numpy as np
from numba import njit

from bridge.config import Num, Text, load

DEFAULT_FILE = Path(__file__).parent / "estimator.toml"

ESTIMATOR_SCHEMA = {
    "description": Text(),
    "accel_psd": Num(1e-6, 1e6, length=4),
    "measurement_sigma": Num(1e-7, 10.0, length=4),
    "initial_velocity_sigma": Num(1e-6, 100.0, length=4),
}


class EstimatorParams(NamedTuple):
    q: np.ndarray      # (4,) acceleration PSD per axis [m^2/s^3 or rad^2/s^3]
    r: np.ndarray      # (4,) measurement variance per axis
    p0_vel: np.ndarray  # (4,) initial velocity variance


class EstimatorMemory(NamedTuple):
    """The filter's mutable state (arrays changed in place)."""

    x: np.ndarray      # (4, 2) position, velocity per axis at t_state
    p: np.ndarray      # (4, 3) covariance [P00, P01, P11] per axis
    meta: np.ndarray   # (2,) t_state [s], initialized (0/1)


def load_estimator(path: str | Path = DEFAULT_FILE) -> EstimatorParams:
    v = load(path, ESTIMATOR_SCHEMA)
    return EstimatorParams(np.array(v["accel_psd"]), np.array(v["measurement_sigma"]) ** 2,
                           np.array(v["initial_velocity_sigma"]) ** 2)


def new_memory() -> EstimatorMemory:
    return EstimatorMemory(np.zeros((4, 2)), np.zeros((4, 3)), np.zeros(2))


@njit(cache=True)
def estimator_reset(mem):
    mem.x[:] = 0.0
    mem.p[:] = 0.0
    mem.meta[:] = 0.0


@njit(cache=True)
def estimator_update(ep, mem, t_capture, z):
    """Fuse one sample z = (x, y, z, psi) captured at t_capture. False if rejected (stale/non-finite)."""
    for i in range(4):
        if not math.isfinite(z[i]):
            return False
    if not math.isfinite(t_capture):
        return False
    if mem.meta[1] == 0.0:
        for i in range(4):
            mem.x[i, 0] = z[i]
            mem.x[i, 1] = 0.0
            mem.p[i, 0] = ep.r[i]
            mem.p[i, 1] = 0.0
            mem.p[i, 2] = ep.p0_vel[i]
        mem.meta[0] = t_capture
        mem.meta[1] = 1.0
        return True
    dt = t_capture - mem.meta[0]
    if dt <= 0.0:
        return False
    for i in range(4):
        # predict
        p0, v0 = mem.x[i, 0], mem.x[i, 1]
        a, b, c = mem.p[i, 0], mem.p[i, 1], mem.p[i, 2]
        q = ep.q[i]
        pp = p0 + v0 * dt
        a1 = a + 2.0 * dt * b + dt * dt * c + q * dt ** 3 / 3.0
        b1 = b + dt * c + q * dt * dt / 2.0
        c1 = c + q * dt
        # update
        innov = z[i] - pp
        if i == 3:  # yaw: innovation on the circle
            innov = (innov + math.pi) % (2.0 * math.pi) - math.pi
        s = a1 + ep.r[i]
        k0, k1 = a1 / s, b1 / s
        mem.x[i, 0] = pp + k0 * innov
        mem.x[i, 1] = v0 + k1 * innov
        mem.p[i, 0] = (1.0 - k0) * a1
        mem.p[i, 1] = (1.0 - k0) * b1
        mem.p[i, 2] = c1 - k1 * b1
    mem.meta[0] = t_capture
    return True


@njit(cache=True)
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
        self.rejected = 0
        self._output = None

    def reset(self) -> None:
        estimator_reset(self.mem)
        self.rejected = 0

    def update(self, t_capture: float, pose: np.ndarray) -> bool:
        ok = estimator_update(self.params, self.mem, float(t_capture), np.asarray(pose, dtype=float))
        self.rejected += not ok
        return ok

    def output(self, t_now: float) -> tuple[np.ndarray, float]:
        out = np.zeros(8)
        if self._output is None:
            age = estimator_output(self.mem, float(t_now), out)
            # Call the compiled specialization directly from now on (the live loop runs this at 500 Hz;
            # the dispatcher's per-call argument typing costs more than the filter).
            sig = tuple(estimator_output.typeof_pyval(a) for a in (self.mem, float(t_now), out))
            self._output = estimator_output.overloads[sig].entry_point
        else:
            age = self._output(self.mem, float(t_now), out)
        return out, age
