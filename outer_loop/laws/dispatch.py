"""One compiled entry point for every law: `law_step` picks the kernel from the type of the gains.

Compiled loops (tools.batch_flight) call law_step(gains, memory, state, ref, dt, out)
instead of taking the kernel as a function argument: numba resolves the
overload at compile time from the gains' record class (the registry's: each
law's spec names its record and its kernel), and the loop stays cacheable on
disk (a function-typed argument is not).
"""
from __future__ import annotations

from numba import types
from numba.extending import overload

from outer_loop.laws import LAWS

_BY_RECORD = {spec.gains.record: spec.kernel for spec in LAWS.values()}


def law_step(gains, mem, state, ref, dt, out):
    """Pure-Python form, for callers outside compiled code."""
    return _BY_RECORD[type(gains)](gains, mem, state, ref, dt, out)


@overload(law_step)
def _law_step(gains, mem, state, ref, dt, out):
    if not isinstance(gains, types.BaseNamedTuple) or gains.instance_class not in _BY_RECORD:
        return None
    kernel = _BY_RECORD[gains.instance_class]

    def impl(gains, mem, state, ref, dt, out):
        return kernel(gains, mem, state, ref, dt, out)
    return impl
