"""After GUID_TIMEOUT the vehicle holds its altitude, as ArduCopter's position controller does (issue 12, defect 6)."""
from __future__ import annotations

import numpy as np
import pytest

from bridge.attitude_target import DecodedTarget
from sitl.autopilot import GUIDED_NOGPS
from sitl.simulation import Simulation
from sitl.scenario import load_scenario
from sitl.vehicle_profile import load_profile

SCENARIOS = ("nominal", "lab", "gusty", "payload")


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_altitude_held_within_a_quarter_metre_for_10_s_after_the_timeout(scenario):
    sim = Simulation(load_profile("qball2"), load_scenario(scenario), seed=3, warmup_s=0.0)
    ap = sim.autopilot
    ap.set_mode(GUIDED_NOGPS, 0.0)
    ap.arm(0.0)
    steps = lambda s: range(int(round(s / sim.dt)))   # noqa: E731
    # A client flies it up to 1.2 m and holds it there (closing the loop on the height itself, as an outer
    # loop does) for 10 s; then its setpoints stop.
    for _ in steps(10.0):
        climb = float(np.clip(1.5 * (1.2 - sim.vehicle.x[2]), -0.5, 0.5))
        ap.attitude_target(DecodedTarget((0.0, 0.0, 0.0), None, climb, None), sim.t)
        sim.step()
    while not ap.timed_out:
        sim.step()
    z0 = sim.vehicle.x[2]
    assert z0 > 0.5
    z = []
    for _ in steps(10.0):
        sim.step()
        z.append(sim.vehicle.x[2])
    # today: lab sinks ~0.27 m/s and reaches the floor ~4 s after the timeout
    print(f"{scenario}: max |z - z0| over 10 s after the timeout {np.abs(np.array(z) - z0).max():.3f} m")
    assert np.abs(np.array(z) - z0).max() < 0.25, (scenario, np.abs(np.array(z) - z0).max())
    assert ap.mode == GUIDED_NOGPS and ap.armed
