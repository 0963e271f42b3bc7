"""How every compiled kernel of the project is compiled: one decorator, so they are all compiled alike.

`kernel` is numba's `njit` with its on-disk cache, and:
- without numba's reference counting (its runtime, NRT). A kernel takes
  arrays its caller owns and writes into them; it allocates nothing (the hot
  loops must not), so there is nothing for the count to free. Counted, every
  array a call passes or a record holds costs an atomic increment on the way
  in and a decrement on the way out, and the batch flight
  (tools.flights.batch_flight) spent most of its time there
  (tools/bench/bench_batch.py measures it). A kernel that does allocate fails
  to compile ("NRT required but not enabled"), so a hot loop cannot start
  allocating unnoticed: allocate in Python (the batch flight's LoopScratch)
  or with plain `njit` outside the loop. numba uses the same switch
  (`_nrt=False`) for its own allocation-free kernels (numba.cpython.unicode).
- inlined into its callers by LLVM (`forceinline`): a call passes each record
  field by field (an array is seven of them), and the inlined body lets LLVM
  share what two kernels compute of the same values. The callers are
  themselves kernels, so a loop such as the batch flight is one function.
`inline="always"` is numba's own inlining (of its typed IR, before LLVM);
cycle_step uses it so its callers see through its tuples of law records.
"""
from __future__ import annotations

from numba import njit

_OPTIONS = {"cache": True, "_nrt": False, "forceinline": True}


def kernel(fn=None, *, inline: str = "never"):
    """@kernel or @kernel(inline="always"): an allocation-free compiled function (see the module)."""
    if fn is None:
        return njit(inline=inline, **_OPTIONS)
    return njit(inline=inline, **_OPTIONS)(fn)
