"""Rigid-body model of the quadrotor, (1)-(2) in body rates with a unit quaternion.

Pure compiled functions (numba): no clock, no I/O, no random state. Everything
is in the world frame W (z up) and the FLU body frame; see bridge.frames.

State vector x (float64[17]):
    0:3   p      position in W [m]
    3:6   v      velocity in W [m/s]
    6:10  q      attitude quaternion (w, x, y, z), body -> W
    10:13 omega  body rates, FLU [rad/s]
    13:17 f      rotor thrusts [N] (first-order lag of each rotor)

Rotor layout ("+" airframe): 0 front (+x), 1 left (+y), 2 back (-x), 3 right (-y).
Front/back react +k*f about body z, left/right -k*f (they spin the other way).
"""
from __future__ import annotations

import math

import numpy as np

from bridge.kernel import kernel

N_STATE = 17
P, V, Q, W, F = 0, 3, 6, 10, 13


@kernel
def rotor_wrench(f, arm, k_yaw, out):
    """Total thrust [N] and body torques [N m] from the four rotor thrusts -> out[0:4]."""
    out[0] = f[0] + f[1] + f[2] + f[3]
    out[1] = arm * (f[1] - f[3])
    out[2] = arm * (f[2] - f[0])
    out[3] = k_yaw * (f[0] + f[2] - f[1] - f[3])


@kernel
def derivative(x, rotor_cmd, params, mass, wind_w, force_w, torque_b, dx):
    """dx/dt of the rigid body.

    rotor_cmd: normalized rotor inputs in [0, 1]; mass: current mass [kg]
    (payload steps change it); wind_w: air velocity in W [m/s]; force_w: an
    extra force in W [N]; torque_b: an extra body torque [N m].
    """
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    wx, wy, wz = x[10], x[11], x[12]
    f0, f1, f2, f3 = x[13], x[14], x[15], x[16]
    thrust = f0 + f1 + f2 + f3
    arm = params.arm_length_m
    tx = arm * (f1 - f3) + torque_b[0]
    ty = arm * (f2 - f0) + torque_b[1]
    tz = params.rotor_yaw_torque_per_n_m * (f0 + f2 - f1 - f3) + torque_b[2]

    # R e_z: the thrust direction in W.
    bx = 2.0 * (qx * qz + qw * qy)
    by = 2.0 * (qy * qz - qw * qx)
    bz = 1.0 - 2.0 * (qx * qx + qy * qy)
    d = params.drag_per_s
    g = params.gravity_m_s2
    dx[0] = x[3]
    dx[1] = x[4]
    dx[2] = x[5]
    dx[3] = thrust * bx / mass - d[0] * (x[3] - wind_w[0]) + force_w[0] / mass
    dx[4] = thrust * by / mass - d[1] * (x[4] - wind_w[1]) + force_w[1] / mass
    dx[5] = thrust * bz / mass - g - d[2] * (x[5] - wind_w[2]) + force_w[2] / mass

    # q_dot = 1/2 q (x) (0, omega)
    dx[6] = 0.5 * (-qx * wx - qy * wy - qz * wz)
    dx[7] = 0.5 * (qw * wx + qy * wz - qz * wy)
    dx[8] = 0.5 * (qw * wy - qx * wz + qz * wx)
    dx[9] = 0.5 * (qw * wz + qx * wy - qy * wx)

    # J w_dot = tau - w x J w - J D w
    j = params.inertia_kg_m2
    c = params.rot_damping_per_s
    jx, jy, jz = j[0] * wx, j[1] * wy, j[2] * wz
    dx[10] = (tx - (wy * jz - wz * jy)) / j[0] - c[0] * wx
    dx[11] = (ty - (wz * jx - wx * jz)) / j[1] - c[1] * wy
    dx[12] = (tz - (wx * jy - wy * jx)) / j[2] - c[2] * wz

    bw = params.rotor_bandwidth_rad_s
    fmax = params.rotor_force_max_n
    for i in range(4):
        u = min(1.0, max(0.0, rotor_cmd[i]))
        dx[13 + i] = bw * (fmax * u - x[13 + i])


@kernel
def rk4_step(x, rotor_cmd, params, mass, wind_w, force_w, torque_b, h, work):
    """Advance x in place by h seconds (classical RK4, inputs held); renormalize q.

    work: float64[5, 17] scratch, so the hot loop allocates nothing.
    """
    k1, k2, k3, k4, xt = work[0], work[1], work[2], work[3], work[4]
    derivative(x, rotor_cmd, params, mass, wind_w, force_w, torque_b, k1)
    for i in range(N_STATE):
        xt[i] = x[i] + 0.5 * h * k1[i]
    derivative(xt, rotor_cmd, params, mass, wind_w, force_w, torque_b, k2)
    for i in range(N_STATE):
        xt[i] = x[i] + 0.5 * h * k2[i]
    derivative(xt, rotor_cmd, params, mass, wind_w, force_w, torque_b, k3)
    for i in range(N_STATE):
        xt[i] = x[i] + h * k3[i]
    derivative(xt, rotor_cmd, params, mass, wind_w, force_w, torque_b, k4)
    for i in range(N_STATE):
        x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    n = math.sqrt(x[6] ** 2 + x[7] ** 2 + x[8] ** 2 + x[9] ** 2)
    for i in range(6, 10):
        x[i] /= n


@kernel
def euler_angles(x, out):
    """ZYX Euler angles of the state's attitude -> out[0:3] = (phi, theta, psi)."""
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    out[0] = math.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
    s = 2.0 * (qw * qy - qz * qx)
    out[1] = math.asin(min(1.0, max(-1.0, s)))
    out[2] = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


@kernel
def euler_and_rates(x, out):
    """ZYX Euler angles and their rates from the state -> out[0:6] = (phi, theta, psi, dphi, dtheta, dpsi)."""
    euler_angles(x, out)
    out[3], out[4], out[5] = euler_rates(out[0], out[1], x[10], x[11], x[12])


@kernel
def euler_rates(phi, theta, wx, wy, wz):
    """eta_dot = W(eta)^-1 omega: (dphi, dtheta, dpsi) of body rates (wx, wy, wz) FLU at attitude (phi, theta).
    cos(theta) is floored near +-90 deg so the value stays finite (the rates are undefined there; the
    quaternion state is fine)."""
    return euler_rates_of(math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta), wx, wy, wz)


@kernel
def euler_rates_of(sphi, cphi, sth, cos_theta, wx, wy, wz):
    """euler_rates from the angles' sines and cosines, for a caller that needs them too (sitl.vehicle: the
    embedded controller takes the same ones)."""
    cth = max(cos_theta, 1e-6)
    tth = sth / cth
    return wx + sphi * tth * wy + cphi * tth * wz, cphi * wy - sphi * wz, (sphi * wy + cphi * wz) / cth


def hover_state(position_w, yaw_rad: float, params) -> np.ndarray:
    """A state at rest at position_w with heading yaw, rotors at hover thrust."""
    x = np.zeros(N_STATE)
    x[0:3] = position_w
    x[6] = math.cos(yaw_rad / 2.0)
    x[9] = math.sin(yaw_rad / 2.0)
    x[13:17] = params.mass_kg * params.gravity_m_s2 / 4.0
    return x
