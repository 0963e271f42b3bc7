"""Compile the numba kernels once, before the workers start.

A fresh clone has no numba cache, and every process the first tests start (the
workers, each sitl and outer-loop) would compile the same kernels at once,
each on its own: on two cores that is most of a minute of CPU spent twice or
more. Done here, in the controller, it is spent once and every later process
loads the cache (cache=True writes it beside the sources). A cached run pays
only the imports.
"""
from __future__ import annotations


def pytest_configure(config):
    if hasattr(config, "workerinput"):    # an xdist worker: the controller has done it
        return
    import numpy as np

    from outer_loop.laws import Law
    from outer_loop.references import by_name
    from sitl.live import LiveSim
    from sitl.scenario import load_scenario
    from sitl.vehicle_profile import load_profile
    from tools.batch_flight import FlightSetup, fly

    profile, lab = load_profile("qball2"), load_scenario("lab")
    sim = LiveSim(profile, lab, 0)
    for _ in range(3):
        sim.step()
    fly(FlightSetup(profile, lab, "grnn_stable", by_name("lemniscate"), seed=0, duration_s=0.1))
    hover = by_name("hover").sample(0.0)
    for gains in ("ecpd_paper", "amrc_paper", "annc_paper", "grnn_stable"):
        Law(gains, np.random.default_rng(0)).step(np.zeros(14), hover, 0.002)
