"""Suite-wide set-up: the numba cache is filled once, by the controller, before the xdist workers start; the
files run longest first."""
from __future__ import annotations

from pathlib import Path

# The files that take longest (pytest --durations=0 beside tools.cpu_load, 2 cores), longest first: the
# workers take whole files in this order, then the rest in collection order, so no long file starts last and
# leaves the other workers idle. Only the order depends on this list: a stale entry costs time, never a result.
LONGEST_FIRST = ("test_tune_rule_command.py", "test_live_flight.py", "test_sweep.py", "test_live_stress.py",
                 "test_tuners_cli.py", "test_live_flight_circle.py", "test_live_faults.py", "test_tools_cli.py",
                 "test_trajectories.py", "test_tune_rule.py", "test_sitl_clients.py", "test_mocap_bridge.py",
                 "test_mavlink_impairment_proxy.py", "test_sitl_protocol.py", "test_vision_forwarder.py",
                 "test_telemetry_bridge.py", "test_impairment.py")


def pytest_configure(config):
    if hasattr(config, "workerinput"):   # an xdist worker: the controller has done it
        return
    from tools.warm_cache import warm

    warm()


def pytest_collection_modifyitems(session, config, items):
    rank = {name: k for k, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(Path(str(item.fspath)).name, len(rank)))   # stable: files stay whole
