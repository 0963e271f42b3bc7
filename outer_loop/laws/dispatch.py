"""One compiled entry point for every law: `law_step` picks the kernel from the type of the gains.

Compiled loops (tools.batch_flight) call law_step(gains, memory, state, ref, dt, out)
instead of taking the kernel as a function argument: numba resolves the
overload at compile time from the gains' NamedTuple class, and the loop stays
cacheable on disk (a function-typed argument is not).
"""
from __future__ import annotations

from numba import types
from numba.extending import overload

from outer_loop.laws.amrc import AmrcGains, amrc_step
from outer_loop.laws.annc import AnncGains, annc_step
from outer_loop.laws.ecpd import EcpdGains, ecpd_step
from outer_loop.laws.grnn import GrnnGains, grnn_step

KERNELS = {EcpdGains: ecpd_step, GrnnGains: grnn_step, AmrcGains: amrc_step, AnncGains: annc_step}


def law_step(gains, mem, state, ref, dt, out):
    """Pure-Python form, for callers outside compiled code."""
    return KERNELS[type(gains)](gains, mem, state, ref, dt, out)


@overload(law_step)
def _law_step(gains, mem, state, ref, dt, out):
    if not isinstance(gains, types.BaseNamedTuple) or gains.instance_class not in KERNELS:
        return None
    kernel = KERNELS[gains.instance_class]

    def impl(gains, mem, state, ref, dt, out):
        return kernel(gains, mem, state, ref, dt, out)
    return impl
