"""Which compiled kernels a real-time loop compiled (or loaded from numba's cache) after it started, and the
console warning for a step that overran.

numba compiles a kernel at its first call with a new signature; with its cache
full it still loads it then (tens of milliseconds each). Either inside a 500 Hz
loop is a stall of up to seconds: a fresh machine's first live flight once ended
in the stale-pose failsafe that way. The programs therefore rehearse every
path their loop can take before its clock starts (sitl.rehearsal,
outer_loop.rehearsal), and this module checks that they did:

- KernelWatch snapshots how many signatures every kernel of the project's
  packages has; `compiled_since()` names those that gained one since (the
  programs' reports carry it as `compiled_in_loop`, which must stay empty);
- OverrunWarning prints one WARNING line for a step that took longer than
  its bound (10 ms), with what the loop was doing and any kernel compiled
  since the snapshot, at most once a second.
Reading the counts walks the loaded modules (about 100 kernels): done only at
a snapshot, at an overrun and at the end, never per step.
"""
from __future__ import annotations

import sys

from numba.core.dispatcher import Dispatcher

PACKAGES = ("sitl", "outer_loop", "bridge")
OVERRUN_NS = 10_000_000   # a step this much longer than nothing is worth a line on the console
WARN_EVERY_NS = 1_000_000_000


def project_kernels(packages=PACKAGES) -> dict[str, Dispatcher]:
    """Every compiled kernel defined in the loaded modules of `packages`, by its qualified name."""
    out: dict[str, Dispatcher] = {}
    for name, module in list(sys.modules.items()):
        if module is None or name.split(".")[0] not in packages:
            continue
        for attr in list(vars(module).values()):
            if isinstance(attr, Dispatcher) and attr.py_func.__module__ == name:
                out[f"{name}.{attr.py_func.__name__}"] = attr
    return out


def signature_counts(packages=PACKAGES) -> dict[str, int]:
    return {name: len(d.overloads) for name, d in project_kernels(packages).items()}


def entry_point(kernel: Dispatcher, args: tuple):
    """The compiled specialization of `kernel` for these arguments' types (compiled now if it is not yet),
    to call directly from a loop: a call through the dispatcher types every argument first, which for the
    outer loop's cycle (tuples of records holding arrays) cost 98 us a call against 7 us here."""
    sig = tuple(kernel.typeof_pyval(a) for a in args)
    if sig not in kernel.overloads:
        kernel.compile(sig)
    return kernel.overloads[sig].entry_point


class KernelWatch:
    """The project's kernels' signature counts at a moment (the loop's start), and what was added since."""

    def __init__(self, packages=PACKAGES):
        self.packages = packages
        self.counts = signature_counts(packages)

    def compiled_since(self) -> list[str]:
        """Kernels that gained a signature since the snapshot (compiled or loaded from the cache), sorted."""
        return sorted(name for name, n in signature_counts(self.packages).items() if n > self.counts.get(name, 0))


class OverrunWarning:
    """One console line for a loop step that took more than `bound_ns`, naming what the loop was doing
    (`doing()`, called only then) and the kernels compiled since `watch`'s snapshot; rate-limited."""

    def __init__(self, program: str, watch: KernelWatch, bound_ns: int = OVERRUN_NS, stream=None):
        self.program, self.watch, self.bound_ns = program, watch, bound_ns
        self.stream = stream if stream is not None else sys.stderr
        self.count = 0          # steps over the bound
        self.worst_ns = 0
        self._last_warned_ns: int | None = None
        self._named: set[str] = set()

    def check(self, busy_ns: int, now_ns: int, doing) -> bool:
        """Record one step's busy time; True (and maybe a line) when it overran."""
        if busy_ns <= self.bound_ns:
            return False
        self.count += 1
        self.worst_ns = max(self.worst_ns, busy_ns)
        if self._last_warned_ns is not None and now_ns - self._last_warned_ns < WARN_EVERY_NS:
            return True
        self._last_warned_ns = now_ns
        new = [k for k in self.watch.compiled_since() if k not in self._named]
        self._named.update(new)
        compiled = f"; compiled in the loop: {', '.join(new)}" if new else ""
        print(f"{self.program}: WARNING: a step took {busy_ns / 1e6:.1f} ms (bound {self.bound_ns / 1e6:g} ms) "
              f"while {doing()}{compiled}", file=self.stream, flush=True)
        return True

    def summary(self) -> dict:
        return {"overruns": self.count, "worst_ms": self.worst_ns / 1e6,
                "compiled_in_loop": self.watch.compiled_since()}
