"""Euler-angle kinematics the direct-torque laws (AMRC, ANNC) share.

ZYX Euler angles eta = (phi, theta, psi) and FLU body rates omega (docs/MODEL.md):
    omega = W(eta) eta_dot,  W = [[1, 0, -s_theta],
                                  [0, c_phi, s_phi c_theta],
                                  [0, -s_phi, c_phi c_theta]]
so d/dt (W x) = W_dot x + W x_dot, with W_dot built from the actual eta_dot.
A torque in Euler coordinates tau_eta relates to the body torque by
tau_eta = W^T tau_body (virtual work), hence tau_body = W^-T tau_eta.
"""
from __future__ import annotations

import math

from bridge.kernel import kernel


@kernel
def w_times(eta, x, out):
    """out = W(eta) x."""
    sphi, cphi = math.sin(eta[0]), math.cos(eta[0])
    sth, cth = math.sin(eta[1]), math.cos(eta[1])
    out[0] = x[0] - sth * x[2]
    out[1] = cphi * x[1] + sphi * cth * x[2]
    out[2] = -sphi * x[1] + cphi * cth * x[2]


@kernel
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


@kernel
def w_inverse_transpose_times(eta, v, out):
    """out = W(eta)^-T v (theta away from +-90 deg: cos(theta) is floored)."""
    sphi, cphi = math.sin(eta[0]), math.cos(eta[0])
    cth = max(math.cos(eta[1]), 1e-6)
    tth = math.sin(eta[1]) / cth
    out[0] = v[0]
    out[1] = sphi * tth * v[0] + cphi * v[1] + sphi / cth * v[2]
    out[2] = cphi * tth * v[0] - sphi * v[1] + cphi / cth * v[2]


@kernel
def measured_attitude(state, eta):
    """eta = (phi, theta, psi) as the paper's lab measures them (its Section 5): roll and pitch from the IMU
    (state[8:10]), yaw from the motion capture (the estimator's psi, state[3]), as ECPD and GRNN read it.
    The Euler rates stay the IMU's (state[11:14]): the lab's angular velocities are the gyroscope's."""
    eta[0], eta[1], eta[2] = state[8], state[9], state[3]


@kernel
def commanded_attitude(phi_d, theta_d, psi_d, psi_d_dot, dt, tc, last, rates, eta_d, eta_d_dot):
    """eta_d and eta_d' of the commanded attitude, for the direct laws' attitude loops.

    Roll and pitch come from the position loop: their rates by a dirty derivative
    (first-order filter, time constant tc) kept in last = (phi_d, theta_d, started)
    and rates = (their filtered rates); yaw and its rate are the reference's."""
    eta_d[0], eta_d[1], eta_d[2] = phi_d, theta_d, psi_d
    if last[2] == 0.0:
        last[0], last[1], last[2] = phi_d, theta_d, 1.0
    a = dt / (tc + dt)
    for i in range(2):
        raw = (eta_d[i] - last[i]) / dt
        rates[i] += a * (raw - rates[i])
        last[i] = eta_d[i]
        eta_d_dot[i] = rates[i]
    eta_d_dot[2] = psi_d_dot
