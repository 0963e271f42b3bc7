"""ECPD: the embedded controller plus a PD outer loop, (67)-(68).

u = (T(psi) K_u)^-1 (x_d'' - K_p e - K_d e'). (67) prints R for T; it is the
same T(psi) of (21). The baseline for P_imp%.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from bridge.config import Num, Text, load
from outer_loop.laws.common import normalized_command, tracking_errors, inputs_finite

GAINS_SCHEMA = {
    "law": Text(("ecpd",)),
    "name": Text(),
    "source": Text(),
    "k_u": Num(1e-3, 1e4, length=4),
    "k_p": Num(0.0, 1e4, length=4),
    "k_d": Num(0.0, 1e4, length=4),
}


class EcpdGains(NamedTuple):
    k_u: np.ndarray
    k_p: np.ndarray
    k_d: np.ndarray


class EcpdMemory(NamedTuple):
    scratch: np.ndarray  # (3, 4): e, e', v


def load_gains(path) -> tuple[EcpdGains, dict]:
    v = load(path, GAINS_SCHEMA)
    return EcpdGains(np.array(v["k_u"]), np.array(v["k_p"]), np.array(v["k_d"])), v


def new_memory(gains: EcpdGains, rng: np.random.Generator | None = None) -> EcpdMemory:
    return EcpdMemory(np.zeros((3, 4)))


@njit(cache=True)
def ecpd_step(gains, mem, state, ref, dt, out):
    if not inputs_finite(state, ref):
        return False
    e, edot, v = mem.scratch[0], mem.scratch[1], mem.scratch[2]
    tracking_errors(state, ref, e, edot)
    for i in range(4):
        v[i] = ref[8 + i] - gains.k_p[i] * e[i] - gains.k_d[i] * edot[i]
    return normalized_command(state[3], gains.k_u, v, out)
