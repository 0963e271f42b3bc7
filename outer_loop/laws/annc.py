"""ANNC: RBF-network position loop plus integral sliding-mode attitude loop, (72)-(74) (the paper's [66]).

Position (72), xi~ = xi_d - xi, gamma = xi~' + Lambda xi~:
    u_A = (u1 F, u2 F, F) = M(eta)^-1 (g e3 + f^(X_in) + k_v gamma + xi_d''),
    M(eta) = diag(1/m, 1/m, c_phi c_theta / m),
    f^ = W^T P(X_in),  P_i = exp(-sum_j (X_in,j - c_i)^2 / sigma_j^2),  W^' = A P gamma^T.
With u1 = c_psi s_theta c_phi + s_psi s_phi, u2 = s_psi s_theta c_phi - c_psi s_phi
(the first two components of the thrust direction R e_z) the desired tilt is
    s_phi_d = u1 s_psi - u2 c_psi,   s_theta_d = (u1 c_psi + u2 s_psi) / c_phi_d.
Attitude (73), eta~ = eta_d - eta:
    v_eta = eta_d' + k_w eta~ + rho_w sign(s_w),  v~ = v_eta - eta',
    s_w = eta~ + k_w int eta~,  s_eta = v~ + k_eta int v~,
    tau_eta = M(eta) v_eta' + C(eta, eta') eta' + rho_eta sign(s_eta) + k_eta M v~.
M, C are the Euler-coordinate inertia and Coriolis matrices; we apply (73) in
body torques through the identity M a + C eta' = W^T (J (W a + W' eta') +
omega x J omega) (the form of (4) in docs/MODEL.md), so
    tau_body = J (W a + W' eta') + omega x J omega + W^-T rho_eta sign(s_eta),
    a = v_eta' + k_eta v~.
Reconstructed where the paper is partial (documented in the gain file too):
X_in = (xi~, xi~') in R^6 (the six widths sigma of (74)); the seven scalar
centres c_i of (74) are points c_i (1, ..., 1) in R^6; W^(0) = 0; A = 0.15 I;
the tilt uses the measured psi (the motion capture's, as the yaw loop:
outer_loop.laws.attitude.measured_attitude); eta_d' of roll and pitch is a
dirty derivative, eta_d'' and the derivative of the sign term are taken as zero; psi_d' is the
reference's. Safeguards the paper does not have: the integrals are bounded
(anti-windup), the weights are kept inside |W_ij| <= w_max (projection).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from bridge.frames import wrap_angle

from bridge.config import Num
from bridge.kernel import kernel
from outer_loop.laws.attitude import (commanded_attitude, measured_attitude, w_inverse_transpose_times, w_times,
                                      w_times_derivative)
from outer_loop.laws.common import DIRECT, inputs_finite, sum_of_squares
from outer_loop.laws.contract import AttitudeModel, AxisModel, Gain, GainDeclaration, LawSpec, Linearization

# The position loop's gains (72), (74): ANNC's and those of its position loop through the embedded attitude
# loop (outer_loop.laws.annc_embedded).
POSITION_GAINS = [
    Gain("centres", Num(-100.0, 100.0, length=7)),
    Gain("sigma", Num(1e-3, 1e3, length=6), fields=("inv_sigma2",),
         to_record=lambda sigma: (1.0 / np.array(sigma) ** 2,)),
    Gain("adapt_gain", Num(0.0, 1e3), fields=("adapt",)),
    Gain("lambda", Num(0.0, 1e3, length=3), fields=("lam",)),
    Gain("k_v", Num(0.0, 1e3)),
]
GAINS = GainDeclaration("annc", "AnncGains", __name__, [
    Gain("mass_kg", Num(0.1, 100.0), fields=("m",)),
    Gain("gravity_m_s2", Num(0.0, 20.0), fields=("g",)),
    Gain("inertia_kg_m2", Num(1e-5, 10.0, length=3), fields=("j",)),
    *POSITION_GAINS,
    Gain("k_w", Num(0.0, 1e3, length=3)),   # per angle (roll, pitch, yaw): (74) prints one, on every angle
    Gain("rho_w", Num(0.0, 10.0)),
    Gain("k_eta", Num(0.0, 1e3)),
    Gain("rho_eta", Num(0.0, 10.0)),
    Gain("weight_max", Num(0.0, 1e3), fields=("w_max",)),
    Gain("integral_max", Num(0.0, 100.0), fields=("int_max",)),
    Gain("thrust_max_n", Num(0.1, 1e4), fields=("thrust_max",)),
    Gain("tilt_max_rad", Num(0.01, 1.5), fields=("tilt_max",)),
    Gain("derivative_tc_s", Num(1e-4, 1.0), fields=("derivative_tc",)),
])
AnncGains = GAINS.record
N_NEURONS = 7
N_INPUT = 6


class AnncMemory(NamedTuple):
    w: np.ndarray          # (7, 3) network weights
    int_eta: np.ndarray    # (3,) int eta~
    int_v: np.ndarray      # (3,) int v~
    att_d: np.ndarray      # (3,) last (phi_d, theta_d) and a started flag
    att_d_dot: np.ndarray  # (2,)
    p: np.ndarray          # (7,) activations
    scratch: np.ndarray    # (11, 6)


def new_memory(gains, values: dict, rng=None) -> AnncMemory:
    return AnncMemory(np.zeros((N_NEURONS, 3)), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(2),
                      np.zeros(N_NEURONS), np.zeros((11, 6)))


@kernel
def activations(gains, x_in, p):
    """P_i = exp(-sum_j (x_j - c_i)^2 / sigma_j^2) for the 7 neurons."""
    for i in range(N_NEURONS):
        d = 0.0
        for j in range(N_INPUT):
            d += (x_in[j] - gains.centres[i]) ** 2 * gains.inv_sigma2[j]
        p[i] = math.exp(-d)


@kernel
def _sign(v):
    return 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)


@kernel
def position_acceleration(gains, w, p, state, ref, dt, x_in, gamma, acc):
    """Position loop (72): the acceleration asked for, acc = f^(X_in) + k_v gamma + xi_d'' (world frame,
    without gravity), and the weights' adaptation (kept inside |W_ij| <= w_max). Shared by ANNC and its
    position loop flown through the embedded attitude loop (outer_loop.laws.annc_embedded)."""
    for i in range(3):
        e = ref[i] - state[i]
        ed = ref[4 + i] - state[4 + i]
        x_in[i], x_in[3 + i] = e, ed
        gamma[i] = ed + gains.lam[i] * e
    activations(gains, x_in, p)
    for k in range(3):
        f_hat = 0.0
        for i in range(N_NEURONS):
            f_hat += w[i, k] * p[i]
        acc[k] = f_hat + gains.k_v * gamma[k] + ref[8 + k]
    for i in range(N_NEURONS):
        for k in range(3):
            wik = w[i, k] + dt * gains.adapt * p[i] * gamma[k]
            w[i, k] = min(gains.w_max, max(-gains.w_max, wik))


@kernel
def annc_step(gains, mem, state, ref, dt, out):
    if not inputs_finite(state, ref):
        return False
    sc = mem.scratch
    x_in, gamma, acc = sc[0, :6], sc[1, :3], sc[2, :3]
    eta_d, eta_d_dot, v_eta, v_err, a = sc[3, :3], sc[4, :3], sc[5, :3], sc[6, :3], sc[7, :3]
    wa, wdot, torque, eta = sc[8, :3], sc[9, :3], sc[9, 3:6], sc[10, :3]
    measured_attitude(state, eta)
    eta_dot = state[11:14]
    m, g = gains.m, gains.g

    position_acceleration(gains, mem.w, mem.p, state, ref, dt, x_in, gamma, acc)
    az = max(g + acc[2], 0.1 * g)   # never ask to fly upside down
    cc = max(math.cos(eta[0]) * math.cos(eta[1]), 0.5)
    thrust = min(gains.thrust_max, m * az / cc)
    # u1 F = m acc_x, u2 F = m acc_y with F c_phi c_theta = m az: u1 = acc_x cc / az.
    u1, u2 = acc[0] * cc / az, acc[1] * cc / az
    spsi, cpsi = math.sin(eta[2]), math.cos(eta[2])
    slim = math.sin(gains.tilt_max)
    sphi = min(slim, max(-slim, u1 * spsi - u2 * cpsi))
    phi_d = math.asin(sphi)
    sth = min(slim, max(-slim, (u1 * cpsi + u2 * spsi) / math.cos(phi_d)))
    theta_d = math.asin(sth)

    commanded_attitude(phi_d, theta_d, ref[3], ref[7], dt, gains.derivative_tc, mem.att_d, mem.att_d_dot,
                       eta_d, eta_d_dot)

    # Attitude loop (73), integral sliding mode, applied in body torques.
    lim = gains.int_max
    for i in range(3):
        err = wrap_angle(eta_d[i] - eta[i]) if i == 2 else eta_d[i] - eta[i]
        err_dot = eta_d_dot[i] - eta_dot[i]
        mem.int_eta[i] = min(lim, max(-lim, mem.int_eta[i] + err * dt))
        s_w = err + gains.k_w[i] * mem.int_eta[i]
        v_eta[i] = eta_d_dot[i] + gains.k_w[i] * err + gains.rho_w * _sign(s_w)
        v_err[i] = v_eta[i] - eta_dot[i]
        mem.int_v[i] = min(lim, max(-lim, mem.int_v[i] + v_err[i] * dt))
        # v_eta' with eta_d'' = 0 and the sign term's derivative dropped
        a[i] = gains.k_w[i] * err_dot + gains.k_eta * v_err[i]
    w_times_derivative(eta, eta_dot, eta_dot, a, wa)      # W a + W' eta'
    w_times(eta, eta_dot, wdot)                            # omega
    j = gains.j
    wx, wy, wz = wdot[0], wdot[1], wdot[2]
    gyro0 = wy * j[2] * wz - wz * j[1] * wy
    gyro1 = wz * j[0] * wx - wx * j[2] * wz
    gyro2 = wx * j[1] * wy - wy * j[0] * wx
    for i in range(3):
        s_eta = v_err[i] + gains.k_eta * mem.int_v[i]
        acc[i] = gains.rho_eta * _sign(s_eta)
    w_inverse_transpose_times(eta, acc, torque)
    out[0] = thrust
    out[1] = j[0] * wa[0] + gyro0 + torque[0]
    out[2] = j[1] * wa[1] + gyro1 + torque[1]
    out[3] = j[2] * wa[2] + gyro2 + torque[2]
    ok = True
    for i in range(4):
        if not math.isfinite(out[i]):
            ok = False
    return ok


def network_h(values: dict) -> float:
    """|P(0)|^2 of the RBF network at zero error (the operating point of the linearization)."""
    c = np.array(values["centres"])
    inv_s2 = 1.0 / np.array(values["sigma"]) ** 2
    p = np.exp(-np.outer(c ** 2, inv_s2).sum(axis=1))
    return float(p @ p)


def linearize(values: dict) -> Linearization:
    """About hover, with the network's weights an integral action of gain A |P(0)|^2 on gamma = e' +
    lambda e: z, the thrust per unit error, m (k_v s + A h) / s; x, y, the tilt asked, (k_v s + A h) / (g s).
    The attitude loop per angle (tau = J (k_w (eta_d' - eta') + k_eta (eta_d' + k_w eta~ - eta')), the sign
    terms left out, eta_d' through the dirty derivative on roll and pitch) as feedback and feed-forward."""
    v = values
    h = network_h(v)
    k_v, adapt = v["k_v"], v["adapt_gain"]
    axes = {axis: [AxisModel("", (k_v / v["gravity_m_s2"], adapt * h / v["gravity_m_s2"]), (1.0, 0.0), 1.0,
                             v["lambda"][i])] for i, axis in enumerate(("x", "y"))}
    axes["z"] = [AxisModel("", (k_v * v["mass_kg"], adapt * h * v["mass_kg"]), (1.0, 0.0), 1.0, v["lambda"][2])]
    ke = v["k_eta"]
    attitude = []
    for i in range(3):
        kw = v["k_w"][i]
        j = v["inertia_kg_m2"][i]
        den = np.poly1d([v["derivative_tc_s"] if i < 2 else 0.0, 1.0])
        ff = np.poly1d([j * (kw + ke), 0.0]) + np.poly1d([j * ke * kw]) * den
        attitude.append(AttitudeModel((j * (kw + ke), j * ke * kw), tuple(ff.coeffs), tuple(den.coeffs)))
    return Linearization(axes, tuple(attitude))


@kernel
def adapted_norm(mem) -> float:
    """|W_hat|_F, the network's weights."""
    return math.sqrt(sum_of_squares(mem.w))


SPEC = LawSpec("annc", annc_step, GAINS, new_memory, DIRECT, "annc_paper", linearize, adapted_norm)
