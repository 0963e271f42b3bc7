"""The QBall 2's embedded controller, (3)-(10), and its rotor mixer.

This is the inner loop the user cannot change. It runs on its own nominal model
(EmbeddedParams: mass, inertia), not the plant's, so a plant that departs from
it (a payload, a heavier battery) is a disturbance the outer loop must absorb.

Targets are (phi_d, theta_d, zdot_d, psidot_d) [rad, rad, m/s, rad/s]. The
normalized command u = (u_theta, u_phi, u_zdot, u_psidot) of (7)-(10) maps onto
them through the profile's scale; the vehicle separately clamps the targets to
its physical limits (total lean, climb/descent rate, yaw rate).

Torque law. (4) is the feedback linearization that makes eta_ddot = tau_tilde,
giving (18)-(20). The paper writes it with its generalized-torque convention;
in body torques, which is what the rotors produce, the same law is
    tau_body = J (W tau_tilde + W_dot eta_dot) + omega x J omega,
because omega = W eta_dot implies omega_dot = W eta_ddot + W_dot eta_dot.
(6) as printed lost the dot on phi in its first row; it is a rate term.
"""
from __future__ import annotations

import math

from bridge.kernel import kernel

ROLL, PITCH, CLIMB, YAW_RATE = 0, 1, 2, 3


@kernel
def targets_from_normalized(u, ep, out):
    """(7)-(10): u = (u_theta, u_phi, u_zdot, u_psidot) -> out = (phi_d, theta_d, zdot_d, psidot_d).

    Scale only: the vehicle (sitl.vehicle.vehicle_step) clamps every target it
    flies to its physical limits, whatever the command's source.
    """
    out[ROLL] = ep.scale[1] * u[1]
    out[PITCH] = ep.scale[0] * u[0]
    out[CLIMB] = ep.scale[2] * u[2]
    out[YAW_RATE] = ep.scale[3] * u[3]


@kernel
def clamp_targets(t, ep):
    """Clamp targets in place to the vehicle's physical limits; NaN becomes level/hold."""
    for i in range(4):
        if not math.isfinite(t[i]):
            t[i] = 0.0
    lean = math.sqrt(t[ROLL] ** 2 + t[PITCH] ** 2)
    if lean > ep.tilt_max_rad:
        s = ep.tilt_max_rad / lean
        t[ROLL] *= s
        t[PITCH] *= s
    t[CLIMB] = min(ep.climb_up_max_m_s, max(-ep.climb_down_max_m_s, t[CLIMB]))
    t[YAW_RATE] = min(ep.yaw_rate_limit_rad_s, max(-ep.yaw_rate_limit_rad_s, t[YAW_RATE]))


@kernel
def shape_lean_targets(ep, targets, shaped, dt):
    """Roll and pitch targets through a first-order filter of time constant ep.input_tc_s, in place.

    ArduCopter shapes every attitude target this way (ATC_INPUT_TC: the linear region of its
    input_shaping_angle, angle error / input_tc as the rate target, then tracked with the rate
    feed-forward), which is most of its lean lag; the QBall's (6) acts on the target directly (0).
    shaped holds the filter's state between calls.
    """
    if ep.input_tc_s <= 0.0:
        return
    a = 1.0 - math.exp(-dt / ep.input_tc_s)
    for k in (ROLL, PITCH):
        shaped[k] += a * (targets[k] - shaped[k])
        targets[k] = shaped[k]


@kernel
def attitude_control(ep, sphi, cphi, sth, cth, eta, omega, zdot, targets, wrench):
    """(3)-(6): thrust and body torques from the IMU's attitude and the targets.

    eta = (phi, theta, psi, dphi, dtheta, dpsi), and sphi ... cth the sines and cosines of its phi and theta
    (the caller has them from its Euler rates: sitl.vehicle); omega: body rates FLU;
    zdot: climb rate [m/s] (the vehicle's own estimate); wrench out = (F, tau_x, tau_y, tau_z).
    """
    phi, theta = eta[0], eta[1]
    dphi, dtheta, dpsi = eta[3], eta[4], eta[5]

    # (3), (5); the tilt compensation is floored so a large tilt cannot ask for infinite thrust.
    zstar = (targets[CLIMB] - zdot) / ep.tau_climb_s
    wrench[0] = ep.mass_kg / max(cphi * cth, 0.5) * (ep.gravity_m_s2 + zstar)

    # (6)
    t_phi = ep.omega_roll ** 2 * (targets[ROLL] - phi) - 2.0 * ep.xi_roll * ep.omega_roll * dphi
    t_theta = ep.omega_pitch ** 2 * (targets[PITCH] - theta) - 2.0 * ep.xi_pitch * ep.omega_pitch * dtheta
    t_psi = (targets[YAW_RATE] - dpsi) / ep.tau_yaw_rate_s

    # omega_dot wanted = W tau_tilde + W_dot eta_dot
    a0 = t_phi - sth * t_psi - cth * dtheta * dpsi
    a1 = (cphi * t_theta + sphi * cth * t_psi
          - sphi * dphi * dtheta + (cphi * cth * dphi - sphi * sth * dtheta) * dpsi)
    a2 = (-sphi * t_theta + cphi * cth * t_psi
          - cphi * dphi * dtheta + (-sphi * cth * dphi - cphi * sth * dtheta) * dpsi)
    j = ep.inertia_kg_m2
    wx, wy, wz = omega[0], omega[1], omega[2]
    jx, jy, jz = j[0] * wx, j[1] * wy, j[2] * wz
    wrench[1] = j[0] * a0 + (wy * jz - wz * jy)
    wrench[2] = j[1] * a1 + (wz * jx - wx * jz)
    wrench[3] = j[2] * a2 + (wx * jy - wy * jx)


@kernel
def mix(ep, wrench, rotor_cmd):
    """Allocate (F, tau_x, tau_y, tau_z) to the four rotors' normalized inputs in [0, 1].

    Inverse of sitl.rigid_body.rotor_wrench for the "+" airframe; saturation is
    left to the rotors (a request beyond their range is clipped there).
    """
    f_total = wrench[0]
    yaw = wrench[3] / ep.rotor_yaw_torque_per_n_m
    front_back = 0.5 * (f_total + yaw)
    left_right = 0.5 * (f_total - yaw)
    arm = ep.arm_length_m
    fmax = ep.rotor_force_max_n
    rotor_cmd[0] = 0.5 * (front_back - wrench[2] / arm) / fmax
    rotor_cmd[2] = 0.5 * (front_back + wrench[2] / arm) / fmax
    rotor_cmd[1] = 0.5 * (left_right + wrench[1] / arm) / fmax
    rotor_cmd[3] = 0.5 * (left_right - wrench[1] / arm) / fmax
    for i in range(4):
        if not math.isfinite(rotor_cmd[i]):
            rotor_cmd[i] = 0.0
        rotor_cmd[i] = min(1.0, max(0.0, rotor_cmd[i]))
