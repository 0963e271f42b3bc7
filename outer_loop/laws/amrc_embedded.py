"""AMRC's position loop (69) flown through the embedded attitude loop, as ECPD and GRNN are: like for like.

AMRC (outer_loop.laws.amrc) closes its own attitude loop (70) on the IMU and
commands thrust and torques; the paper's comparison therefore mixes two
changes, the position law and the attitude loop. Here the position law is
AMRC's, with its mass adaptation, and the vehicle's embedded controller flies
the result, through the same normalized command (22) as ECPD's:
    f = m^ (p_d'' + g e_z) + K_p p~ + K_d p~'   (69, p~ = p_d - p),
    a = f / m^ - g e_z = p_d'' + (K_p p~ + K_d p~') / m^,
    u = (T(psi) K_u)^-1 (a_x, a_y, a_z, psi_d'' - K_p,psi e_psi - K_d,psi e_psi').
The weight is the embedded climb loop's to carry, so m^ only scales the PD
gains here; its adaptation is (69)'s. Yaw is ECPD's PD (AMRC's yaw is part of
its attitude loop, which this variant does not fly).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from bridge.config import Num
from bridge.kernel import kernel
from outer_loop.laws.amrc import position_force
from outer_loop.laws.common import NORMALIZED, inputs_finite, normalized_command, tracking_errors
from outer_loop.laws.contract import (AXES, AxisModel, Gain, GainDeclaration, LawSpec, Linearization,
                                      mass_inside_bounds)

GAINS = GainDeclaration("amrc_embedded", "AmrcEmbeddedGains", __name__, [
    Gain("k_u", Num(1e-3, 1e4, length=4)),                        # the embedded controller's scale, as ECPD's
    Gain("mass_kg", Num(0.1, 100.0), fields=()),                  # m^(0), the memory's
    Gain("gravity_m_s2", Num(0.0, 20.0), fields=("g",)),
    Gain("k_p", Num(0.0, 1e4, length=4)),                         # x, y, z [N/m] as (69); yaw as ECPD's
    Gain("k_d", Num(0.0, 1e4, length=4)),
    Gain("gamma_p", Num(0.0, 1e3)),
    Gain("epsilon", Num(0.0, 1e3)),
    Gain("mass_bounds_kg", Num(0.01, 100.0, length=2), fields=("mass_lo", "mass_hi"), to_record=tuple),
], check_values=mass_inside_bounds)
AmrcEmbeddedGains = GAINS.record


class AmrcEmbeddedMemory(NamedTuple):
    m_hat: np.ndarray      # (1,)
    scratch: np.ndarray    # (4, 4): e, e', v, f


def new_memory(gains, values: dict, rng=None) -> AmrcEmbeddedMemory:
    return AmrcEmbeddedMemory(np.array([values["mass_kg"]]), np.zeros((4, 4)))


@kernel
def amrc_embedded_step(gains, mem, state, ref, dt, out):
    if not inputs_finite(state, ref):
        return False
    e, edot, v, f = mem.scratch[0], mem.scratch[1], mem.scratch[2], mem.scratch[3]
    position_force(gains, mem.m_hat, state, ref, dt, f)
    m = mem.m_hat[0]
    for i in range(3):
        v[i] = f[i] / m - (gains.g if i == 2 else 0.0)
    tracking_errors(state, ref, e, edot)
    v[3] = ref[11] - gains.k_p[3] * e[3] - gains.k_d[3] * edot[3]
    return normalized_command(state[3], gains.k_u, v, out)


def linearize(values: dict) -> Linearization:
    """About zero error with m^ at its initial value, per axis: u = (k_d s + k_p) e / (m k_u) on x, y, z and
    ECPD's (k_d s + k_p) e / k_u on yaw."""
    v = values
    m = v["mass_kg"]
    return Linearization({axis: [AxisModel("", (1.0 / (v["k_u"][i] * (m if i < 3 else 1.0)),), (1.0,),
                                           v["k_d"][i], v["k_p"][i])]
                          for i, axis in enumerate(AXES)})


@kernel
def adapted_norm(mem) -> float:
    """|m_hat|: the mass it estimates."""
    return abs(mem.m_hat[0])


SPEC = LawSpec("amrc_embedded", amrc_embedded_step, GAINS, new_memory, NORMALIZED, "amrc_embedded_paper",
               linearize, adapted_norm)
