"""PID: ECPD (67)-(68) with integral action, the baseline that isolates what GRNN's network adds.

    u = (T(psi) K_u)^-1 (x_d'' - K_p e - K_d e' - K_i int e),   e = x^w - x^w_d (24).

Not one of the paper's schemes. Near r = 0 GRNN is a PD (b1 b2 (e' + alpha e)) plus
the network acting as integral action (b3 b2 |H|^2 int r: tools.study.stability);
flown beside it, tuned by the same rule and budget, this law says how much of
GRNN's lead an integrator alone gives. The integral is clamped to
+-integral_max per axis (anti-windup: the take-off's climb must not wind it up);
the rule holds yaw at its base's (K_i,psi = 0: ECPD's printed yaw PD).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from bridge.config import Num
from bridge.kernel import kernel
from outer_loop.laws.common import NORMALIZED, inputs_finite, no_adaptation, normalized_command, tracking_errors
from outer_loop.laws.contract import AXES, AxisModel, Gain, GainDeclaration, LawSpec, Linearization

GAINS = GainDeclaration("pid", "PidGains", __name__, [
    Gain("k_u", Num(1e-3, 1e4, length=4)),
    Gain("k_p", Num(0.0, 1e4, length=4)),
    Gain("k_d", Num(0.0, 1e4, length=4)),
    Gain("k_i", Num(0.0, 1e4, length=4)),
    Gain("integral_max", Num(0.0, 100.0, length=4), fields=("i_max",)),   # [m s], yaw [rad s]
])
PidGains = GAINS.record


class PidMemory(NamedTuple):
    integral: np.ndarray   # (4,) int e dt, each inside +-integral_max
    scratch: np.ndarray    # (3, 4): e, e', v


def new_memory(gains=None, values=None, rng: np.random.Generator | None = None) -> PidMemory:
    return PidMemory(np.zeros(4), np.zeros((3, 4)))


@kernel
def pid_step(gains, mem, state, ref, dt, out):
    if not inputs_finite(state, ref):
        return False
    e, edot, v = mem.scratch[0], mem.scratch[1], mem.scratch[2]
    tracking_errors(state, ref, e, edot)
    for i in range(4):
        mem.integral[i] = min(gains.i_max[i], max(-gains.i_max[i], mem.integral[i] + e[i] * dt))
        v[i] = ref[8 + i] - gains.k_p[i] * e[i] - gains.k_d[i] * edot[i] - gains.k_i[i] * mem.integral[i]
    return normalized_command(state[3], gains.k_u, v, out)


def linearize(values: dict) -> Linearization:
    """About zero error, inside the clamp, per axis: u = (k_d s + k_p + k_i / s) e / k_u."""
    return Linearization({axis: [AxisModel("", (1.0 / values["k_u"][i],), (1.0,), values["k_d"][i],
                                           values["k_p"][i], values["k_i"][i])]
                          for i, axis in enumerate(AXES)})


SPEC = LawSpec("pid", pid_step, GAINS, new_memory, NORMALIZED, "pid_base", linearize, no_adaptation)
