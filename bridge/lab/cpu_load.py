"""A real competitor for the CPU: N busy worker processes, each busy for `duty` of every 10 ms.

    python -m bridge.lab.cpu_load --workers 2 --duty 0.8 --seconds 60
    python -m bridge.lab.cpu_load --impairment loaded_cpu --seconds 60    # the profile's workers and duty

Workers spin in plain Python (SCHED_OTHER); the loops under test measure
their own lateness and misses while it runs. Stop it with SIGINT/SIGTERM or
--seconds; it stops its workers by PID.
"""
from __future__ import annotations

import argparse
import multiprocessing
import sys
import time

from bridge.impairment import load_impairment
from bridge.realtime import on_stop_signals

PERIOD_S = 0.01


def _worker(duty: float, seconds: float) -> None:
    t_end = time.monotonic() + seconds
    x = 0
    while time.monotonic() < t_end:
        t0 = time.monotonic()
        while time.monotonic() - t0 < duty * PERIOD_S:
            x += 1
        time.sleep(max(0.0, PERIOD_S - (time.monotonic() - t0)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--duty", type=float, default=0.8)
    ap.add_argument("--impairment", help="take workers and duty from an impairment file's [process]")
    ap.add_argument("--seconds", type=float, default=3600.0)
    args = ap.parse_args(argv)
    workers, duty = args.workers, args.duty
    if args.impairment:
        imp = load_impairment(args.impairment)
        workers, duty = imp.cpu_load_workers, imp.cpu_load_duty
    if not 0.0 <= duty <= 1.0:
        raise SystemExit("cpu_load: --duty must be in [0, 1]")
    procs = [multiprocessing.Process(target=_worker, args=(duty, args.seconds), daemon=True) for _ in range(workers)]
    for p in procs:
        p.start()
    print(f"cpu-load: {workers} workers at {duty:.0%} duty, pids {[p.pid for p in procs]}", flush=True)
    stopped = []
    on_stop_signals(stopped.append)
    t_end = time.monotonic() + args.seconds
    while not stopped and time.monotonic() < t_end and any(p.is_alive() for p in procs):
        time.sleep(0.1)
    for p in procs:
        if p.is_alive():
            p.terminate()
        p.join(2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
