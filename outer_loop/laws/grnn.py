"""GRNN: the paper's adaptive generalized-regression-network outer loop (docs/MODEL.md).

Law (25), (30), (34):
    r = e' + alpha e
    u = (T(psi) K_u)^-1 (x_d'' - b1 tanh(b2 r) - delta_hat - K_r sign(r))
    (b1 per axis, diag(b1): the paper's scalar is the same b1 on every axis; the
    tuning rule holds the yaw axis's at its base's, as every scheme's yaw gains)
    delta_hat = Phi^T H(rbar),  rbar = [1, r, e, x^w']  (13 inputs)
Activation (33), read as the normalized Gaussian (the OCR lost the minus sign
and the squares): a_i = -|rbar - c_i|^2 / (2 rho_i^2), H = softmax(a),
computed with the max subtracted so it never overflows.
Adaptation (48)-(50), with g = Phi tanh(b2 r) (one entry per neuron):
    dPhi[:, j]/dt = b3 H tanh(b2 r_j)
    dc_i/dt      = b4 H_i (g_i - H.g) (rbar - c_i) / rho_i^2
    drho_i/dt    = b5 H_i (g_i - H.g) |rbar - c_i|^2 / rho_i^3
(the Jacobian sums of (49)-(50) collapsed through dH_k/da_i = H_k (d_ki - H_i)),
integrated by explicit Euler with the measured dt. rho is kept above a floor
(`rho_floor`, our safeguard: the paper has none) so a_i stays finite.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from bridge.config import Num
from bridge.kernel import kernel
from outer_loop.laws.common import NORMALIZED, normalized_command, tracking_errors, inputs_finite, sum_of_squares
from outer_loop.laws.contract import AXES, AxisModel, Gain, GainDeclaration, LawSpec, Linearization

N_IN = 13  # [1, r (4), e (4), x^w' (4)]

GAINS = GainDeclaration("grnn", "GrnnGains", __name__, [
    Gain("k_u", Num(1e-3, 1e4, length=4)),
    Gain("alpha", Num(1e-3, 1e3, length=4)),
    Gain("k_r", Num(0.0, 1e3, length=4)),
    Gain("b1", Num(0.0, 1e4, length=4)),      # (30)'s b1 per axis: diag(b1), the paper's scalar on every axis
    Gain("b2", Num(1e-6, 1e4)),
    Gain("b3", Num(0.0, 1e4)),
    Gain("b4", Num(0.0, 1e4)),
    Gain("b5", Num(0.0, 1e4)),
    # the network's initialization: read by the memory, not by the kernel
    Gain("neurons", Num(1, 1000, integer=True), fields=()),
    Gain("init_weight_range", Num(0.0, 100.0), fields=()),
    Gain("init_centre_range", Num(0.0, 100.0), fields=()),
    Gain("init_rho", Num(1e-3, 1e3), fields=()),
    Gain("rho_floor", Num(1e-6, 1e3)),
])
GrnnGains = GAINS.record


class GrnnMemory(NamedTuple):
    phi: np.ndarray      # (m, 4) output weights Phi_hat
    c: np.ndarray        # (m, 13) centres c_hat
    rho: np.ndarray      # (m,) widths rho_hat
    rbar: np.ndarray     # (13,) scratch
    h: np.ndarray        # (m,) scratch: activations
    g: np.ndarray        # (m,) scratch: Phi tanh(b2 r)
    d2: np.ndarray       # (m,) scratch: |rbar - c_i|^2 (activation's, reused by jacobian_products)
    dc: np.ndarray       # (m, 13) scratch: Delta H_c^T g
    drho: np.ndarray     # (m,) scratch: Delta H_rho^T g
    vec: np.ndarray      # (5, 4) scratch: e, e', r, tanh(b2 r), v
    delta_hat: np.ndarray  # (4,) the last disturbance estimate (for logs)


def new_memory(gains, rng: np.random.Generator, neurons: int = 5,
               weight_range: float = 1.0, centre_range: float = 1.0, rho0: float = 1.0) -> GrnnMemory:
    """Initial network: Phi, c uniform in [-range, range] from the caller's generator; rho = rho0."""
    return GrnnMemory(
        phi=rng.uniform(-weight_range, weight_range, (neurons, 4)),
        c=rng.uniform(-centre_range, centre_range, (neurons, N_IN)),
        rho=np.full(neurons, rho0),
        rbar=np.zeros(N_IN), h=np.zeros(neurons), g=np.zeros(neurons), d2=np.zeros(neurons),
        dc=np.zeros((neurons, N_IN)), drho=np.zeros(neurons),
        vec=np.zeros((5, 4)), delta_hat=np.zeros(4),
    )


def memory_from_values(gains, values: dict, rng: np.random.Generator) -> GrnnMemory:
    return new_memory(gains, rng, values["neurons"], values["init_weight_range"],
                      values["init_centre_range"], values["init_rho"])


TYPICAL = "h typical"


def typical_h(values: dict, draws: int = 200) -> float:
    """Mean |H|^2 of the GRNN at its initialization (the file's centre range and rho(0)), on the reference.

    The network's integral gain is b3 b2 |H|^2; |H|^2 lies in [1/m, 1] (uniform to one
    neuron winning). Its value where the flight starts (r-bar = (1, 0, ..., 0), the
    centres drawn as the law draws them, a fixed generator) is what the
    linearization uses for the verdict; both bounds are reported beside it."""
    rng = np.random.default_rng(0)
    m = int(values["neurons"])
    rbar = np.zeros(N_IN)
    rbar[0] = 1.0
    total = 0.0
    for _ in range(draws):
        c = rng.uniform(-values["init_centre_range"], values["init_centre_range"], (m, N_IN))
        a = -np.sum((rbar - c) ** 2, axis=1) / (2.0 * values["init_rho"] ** 2)
        h = np.exp(a - a.max())
        h /= h.sum()
        total += float(h @ h)
    return total / draws


def condition_51(values: dict) -> list[bool]:
    """(51): alpha_i (2 b1_i - alpha_i^3) > 1 / b2^2, per axis."""
    return [a * (2 * b1 - a ** 3) > 1.0 / values["b2"] ** 2
            for a, b1 in zip(values["alpha"], values["b1"], strict=True)]


def linearize(values: dict) -> Linearization:
    """About zero error (tanh(b2 r) ~ b2 r, sign(r) left out: K_r = 0 in every set we fly), per axis:
    u = (b1_i b2 + b3 b2 |H|^2 / s) (e' + alpha e) / k_u, the network an integral action whose gain
    depends on |H|^2: at its typical value and at both bounds (1/m, 1)."""
    cases = ((TYPICAL, typical_h(values)), ("h=1/m", 1.0 / values["neurons"]), ("h=1", 1.0))
    b1, b2, b3, k_u = values["b1"], values["b2"], values["b3"], values["k_u"]
    axes = {axis: [AxisModel(name, (b1[i] * b2 / k_u[i], b3 * b2 * h / k_u[i]), (1.0, 0.0), 1.0, values["alpha"][i])
                   for name, h in cases]
            for i, axis in enumerate(AXES)}
    notes = ("(51) alpha_i (2 b1 - alpha_i^3) > 1/b2^2: " + ", ".join(
        f"{a}: {'holds' if ok else 'violated'}" for a, ok in zip(AXES, condition_51(values), strict=True)),)
    return Linearization(axes, notes=notes)


@kernel
def activation(rbar, c, rho, h, d2sq):
    """(33) as a softmax of a_i = -|rbar - c_i|^2 / (2 rho_i^2) -> h; the |rbar - c_i|^2 -> d2sq."""
    m = c.shape[0]
    amax = -math.inf
    for i in range(m):
        d2 = 0.0
        for k in range(rbar.shape[0]):
            d = rbar[k] - c[i, k]
            d2 += d * d
        d2sq[i] = d2
        a = -d2 / (2.0 * rho[i] * rho[i])
        h[i] = a
        amax = max(amax, a)
    total = 0.0
    for i in range(m):
        h[i] = math.exp(h[i] - amax)
        total += h[i]
    for i in range(m):
        h[i] /= total


@kernel
def jacobian_products(rbar, c, rho, h, d2sq, g, dc, drho):
    """(Delta H_c^T g) -> dc (m, 13) and (Delta H_rho^T g) -> drho (m,), in O(13 m); d2sq: activation's
    |rbar - c_i|^2 (the same c and rbar)."""
    m = c.shape[0]
    hg = 0.0
    for i in range(m):
        hg += h[i] * g[i]
    for i in range(m):
        w = h[i] * (g[i] - hg)
        inv2 = 1.0 / (rho[i] * rho[i])
        for k in range(rbar.shape[0]):
            dc[i, k] = w * (rbar[k] - c[i, k]) * inv2
        drho[i] = w * d2sq[i] * inv2 / rho[i]


@kernel
def grnn_step(gains, mem, state, ref, dt, out):
    if not inputs_finite(state, ref):
        return False
    e, edot, r, th, v = mem.vec[0], mem.vec[1], mem.vec[2], mem.vec[3], mem.vec[4]
    tracking_errors(state, ref, e, edot)
    rbar = mem.rbar
    rbar[0] = 1.0
    for j in range(4):
        r[j] = edot[j] + gains.alpha[j] * e[j]
        th[j] = math.tanh(gains.b2 * r[j])
        rbar[1 + j] = r[j]
        rbar[5 + j] = e[j]
        rbar[9 + j] = state[4 + j]
    m = mem.c.shape[0]
    activation(rbar, mem.c, mem.rho, mem.h, mem.d2)
    for j in range(4):
        d = 0.0
        for i in range(m):
            d += mem.phi[i, j] * mem.h[i]
        mem.delta_hat[j] = d
        sgn = 0.0
        if r[j] > 0.0:
            sgn = 1.0
        elif r[j] < 0.0:
            sgn = -1.0
        v[j] = ref[8 + j] - gains.b1[j] * th[j] - d - gains.k_r[j] * sgn
    ok = normalized_command(state[3], gains.k_u, v, out)
    if not ok:
        return False  # do not adapt on garbage either

    # Adaptation (48)-(50), from the values the command was computed with.
    for i in range(m):
        gi = 0.0
        for j in range(4):
            gi += mem.phi[i, j] * th[j]
        mem.g[i] = gi
    jacobian_products(rbar, mem.c, mem.rho, mem.h, mem.d2, mem.g, mem.dc, mem.drho)
    for i in range(m):
        for k in range(N_IN):
            mem.c[i, k] += dt * gains.b4 * mem.dc[i, k]
        mem.rho[i] = max(gains.rho_floor, mem.rho[i] + dt * gains.b5 * mem.drho[i])
        for j in range(4):
            mem.phi[i, j] += dt * gains.b3 * mem.h[i] * th[j]
    return True


@kernel
def adapted_norm(mem) -> float:
    """|Phi_hat|_F, the output weights Proposition 1 bounds."""
    return math.sqrt(sum_of_squares(mem.phi))


SPEC = LawSpec("grnn", grnn_step, GAINS, memory_from_values, NORMALIZED, "grnn_stable", linearize, adapted_norm)
