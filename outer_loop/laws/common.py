"""Pieces every outer-loop law of the paper shares: errors (24) and the inverse of T(psi) K_u.

The contract of a law (see outer_loop.laws): a compiled kernel
    kernel(gains, memory, state, reference, dt, out) -> bool
with state = float64[14]: the estimator's x^w and its rate (0:8), then the
vehicle's own attitude (phi, theta, psi) and Euler rates (8:14) from its IMU
(laws that only command u read 0:8; the direct laws read roll, pitch and the rates there, and yaw
from 0:8, as the paper's lab does), reference = the references layout
(float64[12]), dt the measured period [s], out the command
(float64[4]); False means the output must not be flown (non-finite), and the
caller substitutes its failsafe. Kernels never allocate, read a clock or draw
random numbers.
"""
from __future__ import annotations

import math

import numpy as np

from bridge.frames import wrap_angle
from bridge.kernel import kernel

NORMALIZED = 0   # out = u in [-1, 1]^4 for the embedded controller, (22)
DIRECT = 1       # out = (F [N], tau_x, tau_y, tau_z [N m], FLU body) bypassing it (AMRC, ANNC)
STATE_SIZE = 14


@kernel
def tracking_errors(state, ref, e, edot):
    """(24): e = x^w - x^w_d and its rate; the yaw error is wrapped to [-pi, pi)."""
    for i in range(4):
        e[i] = state[i] - ref[i]
        edot[i] = state[4 + i] - ref[4 + i]
    e[3] = wrap_angle(e[3])


@kernel
def normalized_command(psi, k_u, v, u):
    """u = (T(psi) K_u)^-1 v = K_u^-1 T(psi) v (T^-1 = T), clamped to [-1, 1]^4. False if non-finite."""
    c, s = math.cos(psi), math.sin(psi)
    u[0] = (c * v[0] + s * v[1]) / k_u[0]
    u[1] = (s * v[0] - c * v[1]) / k_u[1]
    u[2] = v[2] / k_u[2]
    u[3] = v[3] / k_u[3]
    ok = True
    for i in range(4):
        if not math.isfinite(u[i]):
            ok = False
        u[i] = min(1.0, max(-1.0, u[i]))
    return ok


@kernel
def inputs_finite(state, ref):
    """A kernel checks this first: a non-finite input must neither be flown nor reach the law's memory."""
    for i in range(state.shape[0]):
        if not math.isfinite(state[i]):
            return False
    for i in range(ref.shape[0]):
        if not math.isfinite(ref[i]):
            return False
    return True


@kernel
def sum_of_squares(a) -> float:
    """The sum of a's entries squared, in C order: np.sum(a * a) without its temporary (kernels do not
    allocate), to the same bits (numba's np.sum adds in that order too)."""
    total = 0.0
    for v in np.nditer(a):
        x = v.item()
        total += x * x
    return total


@kernel
def no_adaptation(mem) -> float:
    """adapted_norm of a law that adapts nothing."""
    return 0.0
