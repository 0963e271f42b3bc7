"""Suite-wide set-up: the numba cache is filled once, by the controller, before the xdist workers start."""
from __future__ import annotations


def pytest_configure(config):
    if hasattr(config, "workerinput"):   # an xdist worker: the controller has done it
        return
    from tools.warm_cache import warm

    warm()
