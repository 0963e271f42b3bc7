"""Euler-angle kinematics the direct-torque laws (AMRC, ANNC) share.

ZYX Euler angles eta = (phi, theta, psi) and FLU body rates omega (SPEC §1):
    omega = W(eta) eta_dot,  W = [[1, 0, -s_theta],
                                  [0, c_phi, s_phi c_theta],
                                  [0, -s_phi, c_phi c_theta]]
so d/dt (W x) = W_dot x + W x_dot, with W_dot built from the actual eta_dot.
A torque in Euler coordinates tau_eta relates to the body torque by
tau_eta = W^T tau_body (virtual work), hence tau_body = W^-T tau_eta.
"""
from __future__ import annotations

import math

from numba import njit


@njit(cache=True)
def w_times(eta, x, out):
    """out = W(eta) x."""
    sphi, cphi = math.sin(eta[0]), math.cos(eta[0])
    sth, cth = math.sin(eta[1]), math.cos(eta[1])
    out[0] = x[0] - sth * x[2]
    out[1] = cphi * x[1] + sphi * cth * x[2]
    out[2] = -sphi * x[1] + cphi * cth * x[2]


@njit(cache=True)
def w_times_derivative(eta, eta_dot, x, x_dot, out):
    """out = d/dt (W(eta) x) = W_dot x + W x_dot."""
    sphi, cphi = math.sin(eta[0]), math.cos(eta[0])
    sth, cth = math.sin(eta[1]), math.cos(eta[1])
    dphi, dth = eta_dot[0], eta_dot[1]
    out[0] = x_dot[0] - sth * x_dot[2] - cth * dth * x[2]
    out[1] = (cphi * x_dot[1] + sphi * cth * x_dot[2]
              - sphi * dphi * x[1] + (cphi * cth * dphi - sphi * sth * dth) * x[2])
    out[2] = (-sphi * x_dot[1] + cphi * cth * x_dot[2]
              - cphi * dphi * x[1] + (-sphi * cth * dphi - cphi * sth * dth) * x[2])


@njit(cache=True)
def w_inverse_transpose_times(eta, v, out):
    """out = W(eta)^-T v (theta away from +-90 deg: cos(theta) is floored)."""
    sphi, cphi = math.sin(eta[0]), math.cos(eta[0])
    cth = max(math.cos(eta[1]), 1e-6)
    tth = math.sin(eta[1]) / cth
    out[0] = v[0]
    out[1] = sphi * tth * v[0] + cphi * v[1] + sphi / cth * v[2]
    out[2] = cphi * tth * v[0] - sphi * v[1] + cphi / cth * v[2]


@njit(cache=True)
def wrap(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi
