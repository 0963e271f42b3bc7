"""One compiled entry point for every law: law_step(law_id, gains, memories, state, ref, dt, out).

The batch loop (tools.flights.batch_flight) is compiled once for all the laws: it takes every law's gains record and
memory as two tuples (`slots`: the flown law's own, and a placeholder for each of the others that is never
stepped) with the flown law's index, and law_step calls that law's kernel. Typed on the flown law's record
instead, the loop was compiled again for each law (about 8 s apiece on 2 cores); a function-typed argument
would not be cacheable on disk.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np
from numba import types
from numba.extending import overload

from outer_loop.laws import LAWS, Law

ORDER = tuple(LAWS)   # law_id -> the law's name


def index_of(name: str) -> int:
    """The law's law_id."""
    return ORDER.index(name)


@lru_cache(maxsize=None)
def _placeholders() -> tuple[tuple, tuple]:
    """Every law's default gains and a memory for them: the loop's argument types, never stepped."""
    laws = [Law(LAWS[name].default_gains, np.random.default_rng(0)) for name in ORDER]
    return tuple(law.gains for law in laws), tuple(law.memory for law in laws)


def slots(law: Law) -> tuple[int, tuple, tuple]:
    """(law_id, gains, memories) for the batch loop: the law's own record and memory in its slot."""
    k = index_of(law.name)
    gains, memories = _placeholders()
    return k, gains[:k] + (law.gains,) + gains[k + 1:], memories[:k] + (law.memory,) + memories[k + 1:]


def law_step(law_id, gains, memories, state, ref, dt, out):
    """Pure-Python form, for callers outside compiled code."""
    return LAWS[ORDER[law_id]].kernel(gains[law_id], memories[law_id], state, ref, dt, out)


def adapted_norm(law_id, memories) -> float:
    """The flown law's adapted_norm (outer_loop.laws.contract), pure-Python form."""
    return float(LAWS[ORDER[law_id]].adapted_norm(memories[law_id]))


def _chain(kernels, args: str = "gains, memories, state, ref, dt, out",
           call: str = "gains[{i}], memories[{i}], state, ref, dt, out", otherwise: str = "False"):
    """impl(law_id, ...): `if law_id == i: return kernel_i(gains[i], memories[i], ...)` for every law. A tuple
    of records of different types is indexed by constants only, hence the generated branches."""
    lines = [f"def impl(law_id, {args}):"]
    for i in range(len(kernels)):
        lines += [f"    if law_id == {i}:",
                  f"        return kernel_{i}({call.format(i=i)})"]
    lines.append(f"    return {otherwise}")
    namespace = {f"kernel_{i}": k for i, k in enumerate(kernels)}
    exec("\n".join(lines), namespace)   # noqa: S102 (our own text, built from the registry above)
    return namespace["impl"]


@overload(law_step, inline="always")
def _law_step(law_id, gains, memories, state, ref, dt, out):
    if not (isinstance(law_id, types.Integer) and isinstance(gains, types.BaseTuple) and len(gains) == len(ORDER)):
        return None
    return _chain([LAWS[name].kernel for name in ORDER])


@overload(adapted_norm, inline="always")
def _adapted_norm(law_id, memories):
    if not (isinstance(law_id, types.Integer) and isinstance(memories, types.BaseTuple) and len(memories) == len(ORDER)):
        return None
    return _chain([LAWS[name].adapted_norm for name in ORDER], "memories", "memories[{i}]", "0.0")
