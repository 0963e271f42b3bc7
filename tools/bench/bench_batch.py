"""Batch-speed benchmark: one 35 s flight at 500 Hz, median of N runs.

    python -m tools.bench.bench_batch [--runs 7] [--gains grnn_stable] [--scenario lab]

The first flight compiles (or loads from numba's cache) and is not counted.
Each timed run is a whole `fly()`: drawing the seeded noise, building the law
and the state, and the compiled loop.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time

from outer_loop.references import by_name
from sitl.scenario import load_scenario
from sitl.vehicle_profile import load_profile
from tools.flights.batch_flight import FlightSetup, fly


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--gains", default="grnn_stable")
    ap.add_argument("--scenario", default="lab")
    ap.add_argument("--experiment", default="lemniscate")
    ap.add_argument("--duration", type=float, default=35.0)
    args = ap.parse_args(argv)
    if args.runs < 5:
        ap.error("--runs must be at least 5")
    setup = FlightSetup(load_profile("qball2"), load_scenario(args.scenario), args.gains,
                        by_name(args.experiment), duration_s=args.duration)
    t0 = time.perf_counter()
    fly(setup)
    warm = time.perf_counter() - t0
    times = []
    for seed in range(args.runs):
        setup.seed = seed
        t0 = time.perf_counter()
        r = fly(setup)
        times.append(time.perf_counter() - t0)
        if r.diverged:
            print(f"warning: seed {seed} diverged after {r.steps} steps", file=sys.stderr)
    med = statistics.median(times)
    print(f"batch flight: {args.duration:g} s at {setup.profile.rate_hz:g} Hz, {args.gains}, "
          f"{args.scenario}, {args.experiment}")
    print(f"first call (compile or cache load): {warm * 1e3:.0f} ms")
    print(f"median of {args.runs}: {med * 1e3:.1f} ms  (min {min(times) * 1e3:.1f}, "
          f"max {max(times) * 1e3:.1f})  real-time factor {args.duration / med:.0f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
