"""Suite-wide set-up: the numba cache is filled once, by a process the controller starts while the xdist workers
start and collect (each worker's first test waits for it); the files run longest first."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import warnings
from pathlib import Path

import pytest

# The files that take longest (pytest --durations=0 beside bridge.lab.cpu_load, 2 cores), longest first: the
# workers take whole files in this order, then the rest in collection order, so no long file starts last and
# leaves the other workers idle. Only the order depends on this list: a stale entry costs time, never a result.
LONGEST_FIRST = ("test_tune_rule_command.py", "test_no_compile_in_loop.py", "test_live_flight.py", "test_sweep.py", "test_live_stress.py",
                 "test_tuners_cli.py", "test_live_flight_circle.py", "test_live_faults.py", "test_tools_cli.py",
                 "test_trajectories.py", "test_tune_rule.py", "test_sitl_clients.py", "test_mocap_bridge.py",
                 "test_mavlink_impairment_proxy.py", "test_sitl_protocol.py", "test_vision_forwarder.py",
                 "test_telemetry_bridge.py", "test_impairment.py")


# The controller tells its workers (and itself, without xdist) where the warm-up's exit code will be written.
WARM_DONE_ENV = "QBALL_TESTS_WARM_DONE"
WARM_WAIT_S = 1800.0    # a bound on the wait only: a warm-up that never reports lets the tests compile for themselves
_WARM_PROC = pytest.StashKey[subprocess.Popen]()


def pytest_configure(config):
    if hasattr(config, "workerinput"):   # an xdist worker: the controller started it
        return
    # In parallel with the workers' start-up and collection (their imports: seconds of CPU each), not before it.
    done = Path(tempfile.mkdtemp(prefix="qball-warm-")) / "returncode"
    log = open(done.with_name("stderr.txt"), "w")
    proc = subprocess.Popen([sys.executable, "-m", "tools.warm_cache"], stdout=subprocess.DEVNULL, stderr=log)
    log.close()

    def report_exit():
        code = proc.wait()
        tmp = done.with_name("returncode.tmp")
        tmp.write_text(str(code))
        tmp.replace(done)      # whole or absent: a worker never reads half a number

    threading.Thread(target=report_exit, name="warm-cache", daemon=True).start()
    config.stash[_WARM_PROC] = proc
    os.environ[WARM_DONE_ENV] = str(done)


def pytest_unconfigure(config):
    proc = config.stash.get(_WARM_PROC, None)
    if proc is None:
        return
    if proc.poll() is None:   # the run ended first (-x, Ctrl-C): stop what we started
        proc.terminate()
        proc.wait(timeout=30)
    shutil.rmtree(Path(os.environ.pop(WARM_DONE_ENV)).parent, ignore_errors=True)


@pytest.fixture(scope="session", autouse=True)
def numba_cache_warm():
    """Before a worker's first test: the warm-up has finished (or failed: the tests then compile and report)."""
    done = os.environ.get(WARM_DONE_ENV)
    if not done:
        return
    done, deadline = Path(done), time.monotonic() + WARM_WAIT_S
    while not done.exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    code = done.read_text() if done.exists() else "no exit code"
    if code != "0":
        warnings.warn(f"tools.warm_cache did not finish ({code}): "
                      f"{done.with_name('stderr.txt').read_text()[-2000:]}", stacklevel=1)


def pytest_collection_modifyitems(session, config, items):
    rank = {name: k for k, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(Path(str(item.fspath)).name, len(rank)))   # stable: files stay whole
