"""ANNC's position loop (72) flown through the embedded attitude loop, as ECPD and GRNN are: like for like.

ANNC (outer_loop.laws.annc) closes its own integral sliding-mode attitude loop
(73) and commands thrust and torques. Here the position law is ANNC's, its RBF
network and its adaptation included, and the vehicle's embedded controller
flies the acceleration it asks for through the normalized command (22), as
ECPD's is flown:
    a = f^(X_in) + k_v gamma + xi_d''   (72, gamma = xi~' + Lambda xi~),
    u = (T(psi) K_u)^-1 (a_x, a_y, a_z, psi_d'' - K_p,psi e_psi - K_d,psi e_psi').
Yaw is ECPD's PD (ANNC's yaw is part of its attitude loop, not flown here).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from bridge.config import Num
from bridge.kernel import kernel
from outer_loop.laws.annc import N_NEURONS, POSITION_GAINS, adapted_norm, network_h, position_acceleration
from outer_loop.laws.common import NORMALIZED, inputs_finite, normalized_command, tracking_errors
from outer_loop.laws.contract import AXES, AxisModel, Gain, GainDeclaration, LawSpec, Linearization

GAINS = GainDeclaration("annc_embedded", "AnncEmbeddedGains", __name__, [
    Gain("k_u", Num(1e-3, 1e4, length=4)),          # the embedded controller's scale, as ECPD's
    *POSITION_GAINS,
    Gain("weight_max", Num(0.0, 1e3), fields=("w_max",)),
    Gain("k_p_yaw", Num(0.0, 1e4)),                  # ECPD's yaw PD
    Gain("k_d_yaw", Num(0.0, 1e4)),
])
AnncEmbeddedGains = GAINS.record


class AnncEmbeddedMemory(NamedTuple):
    w: np.ndarray          # (7, 3) network weights
    p: np.ndarray          # (7,) activations
    scratch: np.ndarray    # (6, 6): X_in, gamma, acc, e, e', v


def new_memory(gains, values: dict, rng=None) -> AnncEmbeddedMemory:
    return AnncEmbeddedMemory(np.zeros((N_NEURONS, 3)), np.zeros(N_NEURONS), np.zeros((6, 6)))


@kernel
def annc_embedded_step(gains, mem, state, ref, dt, out):
    if not inputs_finite(state, ref):
        return False
    sc = mem.scratch
    x_in, gamma, acc, e, edot, v = sc[0, :6], sc[1, :3], sc[2, :3], sc[3, :4], sc[4, :4], sc[5, :4]
    position_acceleration(gains, mem.w, mem.p, state, ref, dt, x_in, gamma, acc)
    for i in range(3):
        v[i] = acc[i]
    tracking_errors(state, ref, e, edot)
    v[3] = ref[11] - gains.k_p_yaw * e[3] - gains.k_d_yaw * edot[3]
    return normalized_command(state[3], gains.k_u, v, out)


def linearize(values: dict) -> Linearization:
    """About zero error, the network's weights an integral action of gain A |P(0)|^2 on gamma = e' + lambda e
    (as ANNC's own linearization): u = (k_v s + A h) (s + lambda) e / (s k_u) on x, y, z; ECPD's PD on yaw."""
    v = values
    h = network_h(v)
    k_v, adapt = v["k_v"], v["adapt_gain"]
    axes = {axis: [AxisModel("", (k_v / v["k_u"][i], adapt * h / v["k_u"][i]), (1.0, 0.0), 1.0, v["lambda"][i])]
            for i, axis in enumerate(AXES[:3])}
    axes["psi"] = [AxisModel("", (1.0 / v["k_u"][3],), (1.0,), v["k_d_yaw"], v["k_p_yaw"])]
    return Linearization(axes)



SPEC = LawSpec("annc_embedded", annc_embedded_step, GAINS, new_memory, NORMALIZED, "annc_embedded_paper",
               linearize, adapted_norm)
