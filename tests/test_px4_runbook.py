"""PX4's run-book as data (bridge/lab/px4_runbook.toml): the table the tests marked px4 set on the binary and the
docs show; every parameter in it exists in sitl's PX4 table with a value PX4 would take; and the profile's own
pose/accelerometer check limits are what outer-loop checks with."""
from __future__ import annotations

import pytest

from bridge.lab import runbook
from bridge.vehicle_profile import load_profile
from outer_loop.inertial_check import SCALES
from sitl.params import ParamStore
from sitl.px4_params import px4_vehicle_params
from sitl.vehicle_profile import load_profile as load_sim_profile
from tests.sitl_harness import ROOT
from tools.flights.px4_flight import STAND_INS, layout_params


def test_the_docs_show_the_px4_runbook_as_generated():
    params = runbook.load_runbook(runbook.PX4_RUNBOOK)
    begin, end = runbook.markers(runbook.PX4_RUNBOOK)
    assert (begin, end) != (runbook.BEGIN, runbook.END)
    doc = (ROOT / "docs" / "HARDWARE.md").read_text()
    block = doc.split(begin, 1)[1].split(end, 1)[0]
    assert block.strip() == runbook.markdown(params).strip()   # python -m bridge.lab.runbook --runbook ... --update


def test_every_runbook_value_is_one_px4_in_sitl_takes():
    """sitl's PX4 table has each run-book parameter, its range admits the value; the gps layout's stand-ins replace
    only run-book entries, the mocap layout's only add the simulator's own GPS switch."""
    store = ParamStore(px4_vehicle_params(load_sim_profile("px4_quad")))
    params = runbook.load_runbook(runbook.PX4_RUNBOOK)
    for p in params:
        assert p.name in store.specs, p.name
        assert store.set(p.name, p.value) == pytest.approx(p.value, rel=1e-6)
    assert set(STAND_INS["gps"]) <= {p.name for p in params}
    assert layout_params("gps")["EKF2_EV_CTRL"] == 0 and layout_params("gps")["COM_OBL_RC_ACT"] == 4
    assert layout_params("mocap") == {p.name: p.value for p in params} | {"SENS_EN_GPSSIM": 0}


def test_a_profiles_inertial_limits_replace_the_checks_own():
    assert load_profile("qball2").inertial_scales is None
    scales = load_profile("px4_quad").inertial_scales
    assert [h for h, _ in scales] == [h for h, _ in SCALES]
    assert all(a > b for (_, mine), (_, own) in zip(scales, SCALES, strict=True) for a, b in zip(mine, own, strict=True))
