"""Where a multi-flight tool's jobs run: in this process, in a local pool of processes, or on a Dask cluster.

Every multi-flight tool (experiment, sweep, tune, tune_rule, report) takes `--workers N` and `--cluster
ADDRESS`; both end here as one value, `workers`: an int (a local pool of that many spawned processes;
1: this process), None (one process a core) or a scheduler address (`tcp://host:8786`: a running
dask.distributed scheduler and its workers, docs/CLUSTER.md). The tools hand the executor jobs that
are data (gains, scenario or ensemble draw, trajectory, seed) to module-level functions, and read
the results in job order, so a cluster run writes what a local one writes, bit for bit.

On a cluster: the client refuses workers that run other code than its own (the package version and a
digest of every source and data file of its packages, compared on each worker before any job is sent);
each worker loads the compiled kernels once, when it joins (a worker plugin flies a short batch flight),
never per job; a worker that dies has its jobs re-run on the others by the scheduler.
"""
from __future__ import annotations

import contextlib
import functools
import importlib.metadata
import itertools
import multiprocessing
import os
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed

from bridge.kernel import PACKAGES, sources_digest

CONNECT_TIMEOUT_S = 30


class ClusterMismatch(RuntimeError):
    """Workers that would compute with other code than the client's."""


def is_cluster(workers) -> bool:
    return isinstance(workers, str)


def add_executor_args(ap, default_workers=None) -> None:
    """--workers and --cluster; resolve them with `workers_of(args)`."""
    ap.add_argument("--workers", type=int, default=default_workers,
                    help="local worker processes (default: one a core; 1: this process)")
    ap.add_argument("--cluster", metavar="ADDRESS",
                    help="run the flights on a dask.distributed cluster instead (tcp://host:8786; docs/CLUSTER.md)")


def workers_of(args):
    """The one value the tools pass around: the cluster's address, or the local worker count."""
    return args.cluster if getattr(args, "cluster", None) else args.workers


def code_identity() -> dict:
    """This installation's package version and a digest of its packages' files (*.py, *.toml)."""
    try:
        version = importlib.metadata.version("qball-sitl")
    except importlib.metadata.PackageNotFoundError:
        version = "not installed"
    return {"version": version, "digest": sources_digest((".py", ".toml"), PACKAGES)}


def warm_kernels() -> None:
    """Load (or compile into numba's cache) the batch flight's kernels: a second of one flight per command kind."""
    from outer_loop.references import by_name
    from sitl.scenario import load_scenario
    from sitl.vehicle_profile import load_profile
    from tools.flights.batch_flight import FlightSetup, fly

    profile, scenario = load_profile("qball2"), load_scenario("lab")
    for gains in ("ecpd_paper", "amrc_paper"):
        fly(FlightSetup(profile, scenario, gains, by_name("lemniscate"), duration_s=1.0))


try:   # the [cluster] extra; without it only the local executors exist
    from distributed import WorkerPlugin as _WorkerPlugin
except ImportError:
    _WorkerPlugin = object


class WarmKernels(_WorkerPlugin):
    """warm_kernels once in each worker as it starts (and in every worker that joins later)."""

    name = "qball-warm-kernels"
    idempotent = True

    def setup(self, worker) -> None:
        warm_kernels()


def check_cluster(client) -> dict:
    """The workers' code identity against ours; ClusterMismatch names every worker that differs."""
    mine = code_identity()
    theirs = client.run(code_identity)
    if not theirs:
        raise ClusterMismatch(f"the cluster at {client.scheduler.address} has no workers")
    wrong = {w: ident for w, ident in theirs.items() if ident != mine}
    if wrong:
        lines = [f"{w}: version {i['version']}, digest {i['digest'][:12]}" for w, i in sorted(wrong.items())]
        raise ClusterMismatch(f"{len(wrong)} of {len(theirs)} workers run other code than this client (version "
                              f"{mine['version']}, digest {mine['digest'][:12]}): " + "; ".join(lines)
                              + ": install the same commit on every host (pip install 'qball-sitl[cluster]')")
    return {"workers": len(theirs)} | mine


@contextlib.contextmanager
def flight_pool(workers):
    """An Executor for the jobs (None where they run in this process), closed on exit."""
    if is_cluster(workers):
        try:
            from distributed import Client
        except ImportError:
            raise RuntimeError("--cluster needs the [cluster] extra: pip install 'qball-sitl[cluster]'") from None
        client = Client(workers, timeout=CONNECT_TIMEOUT_S)
        try:
            info = check_cluster(client)
            client.register_plugin(WarmKernels())
            yield ClusterPool(client.get_executor(), info["workers"])
        finally:
            client.close()
        return
    n = workers or os.cpu_count() or 1
    if n <= 1:
        yield None
        return
    # spawn, not fork: the parent may hold Zenoh or numba threads that fork would copy half-alive
    with ProcessPoolExecutor(n, mp_context=multiprocessing.get_context("spawn")) as pool:
        yield pool


# Dask schedules each job as a task of its own and its executor ignores chunksize; a task and its result cost
# the scheduler and the worker milliseconds, not small against a flight (python -m tools.bench.bench_cluster
# prints both), so run_map sends a cluster its jobs in chunks: at most CLUSTER_CHUNK a task, and at least
# TASKS_PER_WORKER tasks a worker, so the last tasks still spread over every worker.
CLUSTER_CHUNK = 8
TASKS_PER_WORKER = 4


class ClusterPool:
    """Dask's concurrent.futures executor and its cluster's worker count (run_map sizes its chunks by it)."""

    def __init__(self, executor: Executor, workers: int):
        self._executor, self.workers = executor, workers

    def submit(self, fn, *args, **kwargs):
        return self._executor.submit(fn, *args, **kwargs)

    def map(self, fn, *iterables):
        return self._executor.map(fn, *iterables)


def _apply_each(fn, jobs: list) -> list:
    return [fn(job) for job in jobs]


def run_map(pool: Executor | ClusterPool | None, fn, jobs: list, chunksize: int = 1):
    """fn over the jobs, results in job order (an iterator): in the pool, or here. chunksize: jobs a local pool
    ships to a process at once; a cluster's chunks are sized as above (at least chunksize)."""
    if pool is None:
        return map(fn, jobs)
    if not isinstance(pool, ClusterPool):
        return pool.map(fn, jobs, chunksize=chunksize)
    jobs = list(jobs)
    chunks = _cluster_chunks(pool, jobs, chunksize)
    if chunks is None:
        return pool.map(fn, jobs)
    return itertools.chain.from_iterable(pool.map(functools.partial(_apply_each, fn), chunks))


def run_as_finished(pool: Executor | ClusterPool | None, fn, jobs: list):
    """fn over the jobs, results as they finish (any order; a caller that stores them as they come keys them
    by their job): in the pool, or here in job order. A cluster gets its jobs in chunks, as run_map's."""
    if pool is None:
        yield from map(fn, jobs)
        return
    jobs = list(jobs)
    chunks = _cluster_chunks(pool, jobs, 1) if isinstance(pool, ClusterPool) else None
    if chunks is None:
        for fut in as_completed([pool.submit(fn, job) for job in jobs]):
            yield fut.result()
        return
    for fut in as_completed([pool.submit(_apply_each, fn, chunk) for chunk in chunks]):
        yield from fut.result()


def _cluster_chunks(pool: ClusterPool, jobs: list, chunksize: int) -> list[list] | None:
    """The jobs in chunks for a cluster (sized as above), or None where one job a task is as good."""
    size = max(chunksize, min(CLUSTER_CHUNK, len(jobs) // (TASKS_PER_WORKER * max(1, pool.workers))))
    return None if size <= 1 else [jobs[i:i + size] for i in range(0, len(jobs), size)]
