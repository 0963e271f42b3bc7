"""Compile the numba kernels once, into their on-disk cache (bridge.kernel), before anything else needs them.

    python -m tools.warm_cache

A fresh checkout has no compiled kernels: the first batch flight, sitl or
outer-loop compiles them. The test suite runs this once, as a process of its
own, while its workers start and collect; each worker's first test waits for
it (tests/conftest.py), so the workers and the processes they spawn load the
cache instead of each compiling the same kernels at once.

Two processes compile at once: this one the batch loop (which compiles nearly every
kernel, as its callees), a second one a tenth of a second of a lockstep flight
(sitl's and outer-loop's live code in one process, tools.flights.lockstep). The two trees
share most kernels; whichever process reaches one first caches it, and the other
loads it from there (numba's cache is safe to share: each entry is written whole).
From an empty cache on 2 idle cores (NUMBA_CACHE_DIR an empty directory): 30.7 s, against 46.9 s for the
batch loop alone in one process.
"""
from __future__ import annotations

import multiprocessing
import signal
import sys
import tempfile
import time
from pathlib import Path

ARDUCOPTER = "arducopter_quad"


def _fly_briefly(names: tuple[str, ...]) -> None:
    """A tenth of a second of each named law's batch flight on the QBall (ARDUCOPTER: ECPD on that vehicle
    class, whose vertical controller and take-off gate the QBall does not fly)."""
    from outer_loop.laws import LAWS
    from outer_loop.references import by_name
    from sitl.scenario import load_scenario
    from sitl.vehicle_profile import load_profile
    from tools.flights.batch_flight import FlightSetup, fly

    lab = load_scenario("lab")
    for name in names:
        if name == ARDUCOPTER:
            fly(FlightSetup(load_profile(ARDUCOPTER), lab, "ecpd_arducopter", by_name("lemniscate"), duration_s=0.1,
                            settle_s=0.0))
        else:
            fly(FlightSetup(load_profile("qball2"), lab, LAWS[name].default_gains, by_name("lemniscate"),
                            duration_s=0.1, settle_s=0.0))


def _fly_lockstep_briefly(scheme: str) -> None:
    """A tenth of a second of trajectory flown by sitl's and outer-loop's own code, in lockstep."""
    from tools.flights.lockstep import fly

    with tempfile.TemporaryDirectory(prefix="warm-cache-") as out:
        fly(scheme, "lemniscate", "lab", 0, Path(out), duration=0.1)


def warm() -> float:
    """Fly the paper's first law's batch flight briefly on every shipped vehicle class (the model, the estimator,
    every law, the command path, the vertical controller: the batch loop is compiled once for all the laws,
    outer_loop.laws.dispatch), and beside it the GRNN's lockstep flight; returns the seconds it took. The
    batch part runs in this process: run it as a program where the caller should not hold the compiler (the
    test suite does)."""
    from outer_loop.laws import PAPER_SCHEMES

    t0 = time.perf_counter()
    # spawn, not fork: this process may hold numba's threads, which a fork would copy half-alive
    live = multiprocessing.get_context("spawn").Process(target=_fly_lockstep_briefly, args=("grnn",),
                                                        name="warm-cache-lockstep")
    live.start()
    try:
        _fly_briefly((PAPER_SCHEMES[0], ARDUCOPTER))
        live.join()
    finally:
        if live.is_alive():   # the batch part failed, or we were stopped: the child is ours to stop
            live.terminate()
            live.join()
    if live.exitcode != 0:
        raise RuntimeError(f"the lockstep part of the warm-up ended with exit code {live.exitcode}")
    return time.perf_counter() - t0


def main() -> int:
    # A SIGTERM (the test suite stopping early) unwinds as an exception does, so warm() stops its child.
    signal.signal(signal.SIGTERM, lambda _sig, _frame: sys.exit(128 + signal.SIGTERM))
    print(f"numba kernels compiled or loaded in {warm():.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
