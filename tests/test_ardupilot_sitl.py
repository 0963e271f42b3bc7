"""outer-loop against the real ArduCopter SITL binary (tools.flights.ardupilot_flight), both layouts of docs/HARDWARE.md.

Run by hand: ARDUPILOT_SITL=/path/to/arducopter python -m pytest -m ardupilot tests/test_ardupilot_sitl.py
(about 90 s a flight). Without ARDUPILOT_SITL every test here is skipped, saying so. The bounds are issue
13's: z~ at most 5 cm, a take-off at most 10 cm above the start height, x~ and y~ no worse than outer-loop
flew before that issue, exit 0; killed mid-flight, the vehicle levels and its ground-station failsafe
lands it."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

from bridge.lab import runbook
from tools.flights.ardupilot_flight import fly

BINARY = os.environ.get("ARDUPILOT_SITL")
pytestmark = [pytest.mark.ardupilot,
              pytest.mark.skipif(not BINARY or not Path(BINARY).is_file(),
                                 reason="no ArduCopter SITL binary: set ARDUPILOT_SITL to one")]

# x~, y~ [m] outer-loop flew on this binary before issue 13 (its table; GRNN was not flown mocap-only then).
# Those poses were the simulator's state at 50 Hz with no camera model: flown alike here (--mocap ideal);
# the lab camera's latency and noise are docs/HARDWARE.md's other rows.
BEFORE = {("gps", "ecpd"): (0.0339, 0.0393), ("gps", "grnn"): (0.0174, 0.0413),
          ("mocap", "ecpd"): (0.0305, 0.0391), ("mocap", "grnn"): (0.0305, 0.0391)}


@pytest.mark.parametrize("layout, scheme", sorted(BEFORE))
def test_the_lemniscate_on_the_real_autopilot(tmp_path, layout, scheme):
    r = fly(Path(BINARY), layout, scheme, tmp_path, mocap="ideal")
    assert r["returncode"] == 0, r["stdout"]
    s = r["score"]
    assert s["z"] <= 0.05
    assert r["takeoff_overshoot_m"] <= 0.1
    x_before, y_before = BEFORE[(layout, scheme)]
    assert s["x"] <= x_before and s["y"] <= y_before
    if layout == "mocap":     # the run-book as written: no parameter warning, the origin set by the forwarder
        assert r["vision_forwarder"]["parameter_warnings"] == []
        assert r["vision_forwarder"]["origin"]["state"] == "confirmed"


def test_killed_mid_flight_the_vehicle_levels_and_its_failsafe_lands_it(tmp_path):
    params = {p.name: p.value for p in runbook.load_runbook()}
    r = fly(Path(BINARY), "mocap", "ecpd", tmp_path, kill_after_s=25.0)
    k = r["after_kill"]
    assert k["level_s"] is not None and k["level_s"] <= params["GUID_TIMEOUT"] + 0.5   # + the lean's settling
    assert k["land_mode_s"] is not None and k["land_mode_s"] <= params["FS_GCS_TIMEOUT"] + 0.5
    assert k["disarmed_s"] is not None
