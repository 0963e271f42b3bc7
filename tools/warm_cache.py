"""Compile the numba kernels once, into their on-disk cache (__pycache__), before anything else needs them.

    python -m tools.warm_cache

A fresh checkout has no compiled kernels: the first batch flight, sitl or
outer-loop compiles them. The test suite runs this once before its workers
start (tests/conftest.py), so three workers and the processes they spawn load
the cache instead of each compiling the same kernels at once.
"""
from __future__ import annotations

import multiprocessing
import sys
import time
from concurrent.futures import ProcessPoolExecutor

ARDUCOPTER = "arducopter_quad"


def _fly_briefly(names: tuple[str, ...]) -> None:
    """A tenth of a second of each named law's batch flight on the QBall (ARDUCOPTER: ECPD on that vehicle
    class, whose vertical controller and take-off gate the QBall does not fly)."""
    from outer_loop.laws import LAWS
    from outer_loop.references import by_name
    from sitl.scenario import load_scenario
    from sitl.vehicle_profile import load_profile
    from tools.batch_flight import FlightSetup, fly

    lab = load_scenario("lab")
    for name in names:
        if name == ARDUCOPTER:
            fly(FlightSetup(load_profile(ARDUCOPTER), lab, "ecpd_arducopter", by_name("lemniscate"), duration_s=0.1,
                            settle_s=0.0, control_rate_hz=400.0))
        else:
            fly(FlightSetup(load_profile("qball2"), lab, LAWS[name].default_gains, by_name("lemniscate"),
                            duration_s=0.1, settle_s=0.0))


def warm(workers: int = 2) -> float:
    """Fly each of the paper's laws' batch flight briefly on every shipped vehicle class (the model, the estimator,
    the laws, the command path, the vertical controller), split over `workers` processes; returns the seconds
    it took.
    The batch loop is compiled once per law (it is typed on the law's gains), so the laws are what is split:
    with an empty cache, two processes took 37-41 s here where one took 58 s."""
    from outer_loop.laws import PAPER_SCHEMES

    # The like-for-like variants (amrc_embedded, annc_embedded) compile on first use: only the tuner and the
    # report fly them, and each law costs this warm-up about 9 s of compiling.
    names = [*PAPER_SCHEMES, ARDUCOPTER]
    groups = [tuple(names[i::workers]) for i in range(workers)]
    t0 = time.perf_counter()
    if workers <= 1:
        _fly_briefly(tuple(names))
    else:   # spawn: the caller (pytest's controller, say) may hold threads a fork would copy half-alive
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            list(pool.map(_fly_briefly, groups))
    return time.perf_counter() - t0


def main() -> int:
    print(f"numba kernels compiled or loaded in {warm():.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
