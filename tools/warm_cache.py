"""Compile the numba kernels once, into their on-disk cache (__pycache__), before anything else needs them.

    python -m tools.warm_cache

A fresh checkout has no compiled kernels: the first batch flight, sitl or
outer-loop compiles them. The test suite runs this once before its workers
start (tests/conftest.py), so three workers and the processes they spawn load
the cache instead of each compiling the same kernels at once.
"""
from __future__ import annotations

import sys
import time


def warm() -> float:
    """Fly a tenth of a second of every law's batch flight on every shipped vehicle class (the model, the
    estimator, the laws, the command path, the vertical controller); returns the seconds it took."""
    from outer_loop.laws import LAWS
    from outer_loop.references import by_name
    from sitl.scenario import load_scenario
    from sitl.vehicle_profile import load_profile
    from tools.batch_flight import FlightSetup, fly

    t0 = time.perf_counter()
    qball, lab = load_profile("qball2"), load_scenario("lab")
    for spec in LAWS.values():
        fly(FlightSetup(qball, lab, spec.default_gains, by_name("lemniscate"), duration_s=0.1, settle_s=0.0))
    fly(FlightSetup(load_profile("arducopter_quad"), lab, "ecpd_arducopter", by_name("lemniscate"), duration_s=0.1,
                    settle_s=0.0, control_rate_hz=400.0))
    return time.perf_counter() - t0


def main() -> int:
    print(f"numba kernels compiled or loaded in {warm():.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
