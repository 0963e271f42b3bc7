"""Scaling of the multi-flight tools: the local pool against a Dask LocalCluster, 1 and 2 workers, same jobs.

    python -m tools.bench.bench_cluster [--flights 96] [--repeats 3]

Each run flies the same jobs (experiment's flight jobs: two schemes on the lemniscate, 35 s at 500 Hz, seeds
0..) through tools.study.executor, as `experiment --workers N` and `--cluster ADDRESS` do, and reports the
wall time per flight (median of the repeats) after the executor is up (a pool's or a cluster's start-up is
said apart: it is paid once per command, not per flight). The cluster runs on this host's loopback; what a
remote worker adds is the network's round trip per job (a job and its result are a few kB).
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time

from tools.study.executor import flight_pool, run_map
from tools.study.experiment import _fly_one, flight_jobs, scheme_of


def timed(workers, jobs, repeats: int) -> tuple[float, list[float]]:
    t0 = time.perf_counter()
    with flight_pool(workers) as pool:
        list(run_map(pool, _fly_one, jobs[:4]))   # every worker up and its kernels loaded
        start = time.perf_counter() - t0
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            rows = list(run_map(pool, _fly_one, jobs))
            times.append((time.perf_counter() - t) / len(rows))
    return start, times


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", type=int, default=96)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    from distributed import LocalCluster

    jobs = flight_jobs([scheme_of("ecpd_paper"), scheme_of("grnn_stable")], ["lemniscate"], "lab",
                       range(args.flights // 2))
    print(f"{len(jobs)} flights a run, {args.repeats} runs; wall time per flight after start-up (median)")
    base = None
    for n in (1, 2):
        start, times = timed(n, jobs, args.repeats)
        base = base or statistics.median(times)
        print(f"local pool, {n} worker(s):   {statistics.median(times) * 1e3:6.1f} ms/flight  "
              f"(x{base / statistics.median(times):.2f}; start-up {start:.1f} s)", flush=True)
        with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1", scheduler_port=0,
                          dashboard_address=None) as cluster:
            start, times = timed(cluster.scheduler_address, jobs, args.repeats)
        print(f"LocalCluster, {n} worker(s): {statistics.median(times) * 1e3:6.1f} ms/flight  "
              f"(x{base / statistics.median(times):.2f}; start-up {start:.1f} s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
