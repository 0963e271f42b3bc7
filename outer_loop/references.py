"""Reference trajectories x_d^w(t) = (x_d, y_d, z_d, psi_d) with analytic rates.

Every reference of the paper is one Lissajous form in W (z up):
    x_d = x0 + ax sin(wx t),  y_d = y0 + ay cos(wy t),  z_d = z0,  psi_d = psi0
- lemniscate (75)-(76): ax = 0.5, wx = 2 pi/4, ay = 1, wy = 2 pi/8, z0 = 1
- circle (77)-(78):     ax = ay = 0.75, wx = wy = 2 pi/5, z0 = 1
- hover: ax = ay = 0 at (x0, y0, z0).
Output layout (float64[12]): [0:4] position and yaw, [4:8] their rates,
[8:12] their accelerations (m, m/s, m/s^2; rad, rad/s, rad/s^2).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit


class Reference(NamedTuple):
    name: str
    origin: np.ndarray     # (4,) x0, y0, z0 [m], psi0 [rad]
    amplitude: np.ndarray  # (2,) ax, ay [m]
    omega: np.ndarray      # (2,) wx, wy [rad/s]

    def sample(self, t: float) -> np.ndarray:
        out = np.empty(12)
        reference_at(self, t, out)
        return out


@njit(cache=True)
def reference_at(ref, t, out):
    """Sample the reference at time t [s] into out[0:12]."""
    ax, ay = ref.amplitude[0], ref.amplitude[1]
    wx, wy = ref.omega[0], ref.omega[1]
    sx, cx = math.sin(wx * t), math.cos(wx * t)
    sy, cy = math.sin(wy * t), math.cos(wy * t)
    for i in range(12):
        out[i] = 0.0
    for i in range(4):
        out[i] = ref.origin[i]
    out[0] += ax * sx
    out[1] += ay * cy
    out[4] = ax * wx * cx
    out[5] = -ay * wy * sy
    out[8] = -ax * wx * wx * sx
    out[9] = -ay * wy * wy * cy


def lemniscate() -> Reference:
    """Experiment 1, (75)-(76)."""
    return Reference("lemniscate", np.array([0.0, 0.0, 1.0, 0.0]),
                     np.array([0.5, 1.0]), np.array([2 * math.pi / 4, 2 * math.pi / 8]))


def circle() -> Reference:
    """Experiment 2, (77)-(78)."""
    return Reference("circle", np.array([0.0, 0.0, 1.0, 0.0]),
                     np.array([0.75, 0.75]), np.array([2 * math.pi / 5, 2 * math.pi / 5]))


def hover(x: float = 0.0, y: float = 0.0, z: float = 1.0, yaw: float = 0.0) -> Reference:
    return Reference("hover", np.array([x, y, z, yaw]), np.zeros(2), np.zeros(2))


def slow_circle(radius: float = 0.5, period_s: float = 20.0, z: float = 1.0) -> Reference:
    """A gentle circle for checking that a law tracks at all."""
    w = 2 * math.pi / period_s
    return Reference("slow_circle", np.array([0.0, 0.0, z, 0.0]),
                     np.array([radius, radius]), np.array([w, w]))


REFERENCES = {"lemniscate": lemniscate, "circle": circle, "hover": hover,
              "slow_circle": slow_circle}


def by_name(name: str) -> Reference:
    try:
        return REFERENCES[name]()
    except KeyError:
        raise ValueError(f"unknown trajectory {name!r}; known: {sorted(REFERENCES)}") from None
