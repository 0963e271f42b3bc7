"""ECPD: the embedded controller plus a PD outer loop, (67)-(68).

u = (T(psi) K_u)^-1 (x_d'' - K_p e - K_d e'). (67) prints R for T; it is the
same T(psi) of (21). The baseline for P_imp%.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from bridge.config import Num
from bridge.kernel import kernel
from outer_loop.laws.common import NORMALIZED, no_adaptation, normalized_command, tracking_errors, inputs_finite
from outer_loop.laws.contract import AXES, AxisModel, Gain, GainDeclaration, LawSpec, Linearization

GAINS = GainDeclaration("ecpd", "EcpdGains", __name__, [
    Gain("k_u", Num(1e-3, 1e4, length=4)),
    Gain("k_p", Num(0.0, 1e4, length=4)),
    Gain("k_d", Num(0.0, 1e4, length=4)),
])
EcpdGains = GAINS.record


class EcpdMemory(NamedTuple):
    scratch: np.ndarray  # (3, 4): e, e', v


def new_memory(gains=None, values=None, rng: np.random.Generator | None = None) -> EcpdMemory:
    return EcpdMemory(np.zeros((3, 4)))


def linearize(values: dict) -> Linearization:
    """About zero error, per axis: u = (k_d s + k_p) e / k_u (the feed-forward does not enter the loop)."""
    return Linearization({axis: [AxisModel("", (1.0 / values["k_u"][i],), (1.0,), values["k_d"][i], values["k_p"][i])]
                          for i, axis in enumerate(AXES)})


@kernel
def ecpd_step(gains, mem, state, ref, dt, out):
    if not inputs_finite(state, ref):
        return False
    e, edot, v = mem.scratch[0], mem.scratch[1], mem.scratch[2]
    tracking_errors(state, ref, e, edot)
    for i in range(4):
        v[i] = ref[8 + i] - gains.k_p[i] * e[i] - gains.k_d[i] * edot[i]
    return normalized_command(state[3], gains.k_u, v, out)


SPEC = LawSpec("ecpd", ecpd_step, GAINS, new_memory, NORMALIZED, "ecpd_paper", linearize, no_adaptation)
