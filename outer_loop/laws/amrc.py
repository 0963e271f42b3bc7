"""AMRC: adaptive model-regressor control, (69)-(71) (the paper's [14]); thrust and body torques.

Position loop (69), p~ = p_d - p (the paper's sign):
    f = m^ (p_d'' + g e_z) + K_p p~ + K_d p~',   F = f_z / (c_phi c_theta),
    theta_d = atan((f_y s_psid + f_x c_psid) / f_z),
    phi_d = atan(c_thetad (f_x s_psid - f_y c_psid) / f_z),
    m^' = gamma_p Y_p^T p~' + gamma_p eps Y_p^T p~,  Y_p = p_d'' + g e_z.
(The OCR prints the first term's error as a second derivative; p~' is what
makes the Lyapunov argument of [14] close, and what we use.)

Attitude loop (70): tau = Y_eta chi^ + K_s s. The paper references the
regressor without printing it. We write the Slotine-Li form in body rates,
the one whose proof closes for a rigid body with rotational damping (2):
    J omega' + omega x J omega + J D omega = tau,  J = diag(Jx, Jy, Jz), D = diag(c)
is linear in chi = (Jx, Jy, Jz, Jx cx, Jy cy, Jz cz) (six parameters, as
chi^ in R^6). With eta_r' = eta_d' + Lambda eta~ (eta~ = eta_d - eta),
omega_r = W(eta) eta_r', s = omega_r - omega = W(eta) (eta~' + Lambda eta~):
    Y(omega, omega_r, omega_r') chi = J omega_r' - (J omega) x omega_r + J D omega_r,
    tau = Y chi^ + K_s s,   chi^' = Gamma Y^T s.
Then J s' = Y chi~ - (K_s + J D) s + (J omega) x s and, since
s^T ((J omega) x s) = 0, V = s^T J s / 2 + chi~^T Gamma^-1 chi~ / 2 has
V' = -s^T (K_s + J D) s <= 0. With omega_r = omega, Y chi is exactly the
left side of (2) (tested against the model).

The angles are measured as in the paper's lab (outer_loop.laws.attitude.measured_attitude): roll and
pitch from the IMU, yaw from the motion capture, the rates from the gyroscope.

Reconstructed where the paper is silent (documented in the gain file too):
eta_d' of the commanded roll and pitch comes from a dirty derivative
(time constant `derivative_tc_s`), eta_d'' is taken as zero, psi_d' is the
reference's; Gamma prints five entries for six parameters, so all six get
the printed 1.5e-3; chi^(0) and m^(0) are the nominal model's; m^ and the
inertias are kept inside bounds (a projection; the paper has none).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from bridge.frames import wrap_angle

from bridge.config import Num
from bridge.kernel import kernel
from outer_loop.laws.attitude import commanded_attitude, measured_attitude, w_times, w_times_derivative
from outer_loop.laws.common import DIRECT, inputs_finite, sum_of_squares
from outer_loop.laws.contract import (AttitudeModel, AxisModel, Gain, GainDeclaration, LawSpec, Linearization,
                                      mass_inside_bounds)

GAINS = GainDeclaration("amrc", "AmrcGains", __name__, [
    Gain("mass_kg", Num(0.1, 100.0), fields=()),                  # m^(0), the nominal model (the memory's)
    Gain("gravity_m_s2", Num(0.0, 20.0), fields=("g",)),
    Gain("inertia_kg_m2", Num(1e-5, 10.0, length=3), fields=()),   # chi^(0) part 1
    Gain("damping_per_s", Num(0.0, 100.0, length=3), fields=()),   # chi^(0) part 2 (J c)
    Gain("k_p", Num(0.0, 1e4, length=3)),
    Gain("k_d", Num(0.0, 1e4, length=3)),
    Gain("k_s", Num(0.0, 1e3, length=3)),
    Gain("lambda", Num(0.0, 1e3, length=3), fields=("lam",)),
    Gain("gamma_p", Num(0.0, 1e3)),
    Gain("epsilon", Num(0.0, 1e3)),
    Gain("gamma_eta", Num(0.0, 1e3, length=6)),
    Gain("mass_bounds_kg", Num(0.01, 100.0, length=2), fields=("mass_lo", "mass_hi"), to_record=tuple),
    Gain("inertia_floor_kg_m2", Num(1e-7, 1.0), fields=("inertia_floor",)),
    Gain("thrust_max_n", Num(0.1, 1e4), fields=("thrust_max",)),
    Gain("tilt_max_rad", Num(0.01, 1.5), fields=("tilt_max",)),
    Gain("derivative_tc_s", Num(1e-4, 1.0), fields=("derivative_tc",)),
], check_values=mass_inside_bounds)
AmrcGains = GAINS.record


class AmrcMemory(NamedTuple):
    m_hat: np.ndarray      # (1,)
    chi_hat: np.ndarray    # (6,)
    att_d: np.ndarray      # (3,) last commanded (phi_d, theta_d) and a started flag
    att_d_dot: np.ndarray  # (2,) their filtered rates
    scratch: np.ndarray    # (9, 6)
    y: np.ndarray          # (3, 6) the regressor, kept so the step allocates nothing


def new_memory(gains, values: dict, rng=None) -> AmrcMemory:
    j = np.array(values["inertia_kg_m2"])
    chi = np.concatenate([j, j * np.array(values["damping_per_s"])])
    return AmrcMemory(np.array([values["mass_kg"]]), chi, np.zeros(3), np.zeros(2), np.zeros((9, 6)),
                      np.zeros((3, 6)))


@kernel
def regressor(omega, omega_r, omega_r_dot, y):
    """Y (3x6) with Y chi = J omega_r' - (J omega) x omega_r + J D omega_r, chi = (J, J c)."""
    wx, wy, wz = omega[0], omega[1], omega[2]
    rx, ry, rz = omega_r[0], omega_r[1], omega_r[2]
    for i in range(3):
        for k in range(6):
            y[i, k] = 0.0
    y[0, 0], y[0, 1], y[0, 2], y[0, 3] = omega_r_dot[0], -wy * rz, wz * ry, rx
    y[1, 0], y[1, 1], y[1, 2], y[1, 4] = wx * rz, omega_r_dot[1], -wz * rx, ry
    y[2, 0], y[2, 1], y[2, 2], y[2, 5] = -wx * ry, wy * rx, omega_r_dot[2], rz


@kernel
def position_force(gains, m_hat, state, ref, dt, f):
    """Position loop (69): the force f asked for (world frame, N), and the mass adaptation of m_hat[0] (kept
    inside its bounds). Shared by AMRC and its position loop flown through the embedded attitude loop
    (outer_loop.laws.amrc_embedded)."""
    g = gains.g
    m = m_hat[0]
    yp_ptd, yp_pt = 0.0, 0.0
    for i in range(3):
        yp = ref[8 + i] + (g if i == 2 else 0.0)
        pt = ref[i] - state[i]
        ptd = ref[4 + i] - state[4 + i]
        f[i] = m * yp + gains.k_p[i] * pt + gains.k_d[i] * ptd
        yp_ptd += yp * ptd
        yp_pt += yp * pt
    m += dt * gains.gamma_p * (yp_ptd + gains.epsilon * yp_pt)
    m_hat[0] = min(gains.mass_hi, max(gains.mass_lo, m))


@kernel
def amrc_step(gains, mem, state, ref, dt, out):
    if not inputs_finite(state, ref):
        return False
    g = gains.g
    sc = mem.scratch
    f, eta_d, eta_d_dot, eta_r_dot, eta_r_ddot = sc[0, :3], sc[1, :3], sc[2, :3], sc[3, :3], sc[4, :3]
    omega, omega_r, omega_r_dot, eta = sc[5, :3], sc[6, :3], sc[7, :3], sc[8, :3]
    measured_attitude(state, eta)
    eta_dot = state[11:14]
    psi_d = ref[3]

    position_force(gains, mem.m_hat, state, ref, dt, f)
    fz = max(f[2], 0.1 * mem.m_hat[0] * g)  # never ask to fly upside down
    spd, cpd = math.sin(psi_d), math.cos(psi_d)
    lim = gains.tilt_max
    theta_d = min(lim, max(-lim, math.atan((f[1] * spd + f[0] * cpd) / fz)))
    phi_d = min(lim, max(-lim, math.atan(math.cos(theta_d) * (f[0] * spd - f[1] * cpd) / fz)))
    cc = max(math.cos(eta[0]) * math.cos(eta[1]), 0.5)
    thrust = min(gains.thrust_max, fz / cc)

    commanded_attitude(phi_d, theta_d, psi_d, ref[7], dt, gains.derivative_tc, mem.att_d, mem.att_d_dot,
                       eta_d, eta_d_dot)

    # Attitude loop (70), Slotine-Li in body rates.
    for i in range(3):
        err = wrap_angle(eta_d[i] - eta[i]) if i == 2 else eta_d[i] - eta[i]
        err_dot = eta_d_dot[i] - eta_dot[i]
        eta_r_dot[i] = eta_d_dot[i] + gains.lam[i] * err
        eta_r_ddot[i] = gains.lam[i] * err_dot     # eta_d'' taken as zero
    w_times(eta, eta_dot, omega)
    w_times(eta, eta_r_dot, omega_r)
    w_times_derivative(eta, eta_dot, eta_r_dot, eta_r_ddot, omega_r_dot)
    y = mem.y
    regressor(omega, omega_r, omega_r_dot, y)
    chi = mem.chi_hat
    out[0] = thrust
    for i in range(3):
        s_i = omega_r[i] - omega[i]
        tau = gains.k_s[i] * s_i
        for k in range(6):
            tau += y[i, k] * chi[k]
        out[1 + i] = tau
    for k in range(6):
        grad = 0.0
        for i in range(3):
            grad += y[i, k] * (omega_r[i] - omega[i])
        chi[k] += dt * gains.gamma_eta[k] * grad
        if k < 3:
            chi[k] = max(gains.inertia_floor, chi[k])
    ok = True
    for i in range(4):
        if not math.isfinite(out[i]):
            ok = False
    return ok


def linearize(values: dict) -> Linearization:
    """About hover: z, the thrust per unit height error, PD: (k_d s + k_p); x, y, the tilt asked per unit
    error, (k_d s + k_p) / (m g) (the adaptive m^ at its nominal value). The attitude loop per angle
    (tau = J lam (eta_d' - eta') + J c (eta_d' + lam eta~) + K_s (eta_d' + lam eta~ - eta'), eta_d' through
    the dirty derivative of time constant tc on roll and pitch) as feedback and feed-forward."""
    v = values
    mg = v["mass_kg"] * v["gravity_m_s2"]
    axes = {axis: [AxisModel("", (1.0 / mg,), (1.0,), v["k_d"][i], v["k_p"][i])] for i, axis in enumerate(("x", "y"))}
    axes["z"] = [AxisModel("", (1.0,), (1.0,), v["k_d"][2], v["k_p"][2])]
    attitude = []
    for i in range(3):
        j, lam, ks = v["inertia_kg_m2"][i], v["lambda"][i], v["k_s"][i]
        jc = j * v["damping_per_s"][i]
        den = np.poly1d([v["derivative_tc_s"] if i < 2 else 0.0, 1.0])
        ff = np.poly1d([j * lam + jc + ks, 0.0]) + np.poly1d([(jc + ks) * lam]) * den
        attitude.append(AttitudeModel((j * lam + ks, jc * lam + ks * lam), tuple(ff.coeffs), tuple(den.coeffs)))
    return Linearization(axes, tuple(attitude))


@kernel
def adapted_norm(mem) -> float:
    """|(m_hat, chi_hat)|: the mass and the attitude parameters it estimates."""
    return math.sqrt(mem.m_hat[0] ** 2 + sum_of_squares(mem.chi_hat))


SPEC = LawSpec("amrc", amrc_step, GAINS, new_memory, DIRECT, "amrc_paper", linearize, adapted_norm)
