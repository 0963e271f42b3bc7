"""The run-book as data: one table that vision-forwarder checks, the ArduPilot tests fly and the docs show;
the MAVLink identities it relies on; the EKF origin's handshake."""
from __future__ import annotations

import pytest

from bridge.lab import runbook
from bridge.config import ConfigError
from bridge.external_nav import OriginSetter
from bridge.frames import LAB_ORIGIN
from bridge.identities import GROUND_STATION_SYSID, SYSTEM_IDS, companion_system
from tests.sitl_harness import ROOT


def test_every_value_passes_its_own_check_and_a_changed_one_is_named():
    params = runbook.load_runbook()
    values = {p.name: p.value for p in params}
    assert runbook.check(values, params) == []
    bad = values | {"FENCE_TYPE": 3, "GUID_TIMEOUT": 3.0}
    bad.pop("MAV_GCS_SYSID")
    warnings = runbook.check(bad, params)
    assert len(warnings) == 3
    assert any(w.startswith("FENCE_TYPE = 3, wanted 1") for w in warnings)
    assert any(w.startswith("GUID_TIMEOUT = 3, wanted 0.1 to 1") for w in warnings)
    assert any(w.startswith("MAV_GCS_SYSID: not reported") for w in warnings)


def test_the_parameter_file_is_the_table_and_the_docs_show_it_as_generated():
    params = runbook.load_runbook()
    lines = runbook.parm_text(params).splitlines()
    assert [ln.split()[0] for ln in lines] == [p.name for p in params]
    assert all(float(ln.split()[1]) == p.value for ln, p in zip(lines, params, strict=True))
    doc = (ROOT / "docs" / "HARDWARE.md").read_text()
    block = doc.split(runbook.BEGIN, 1)[1].split(runbook.END, 1)[0]
    assert block.strip() == runbook.markdown(params).strip()      # `python -m bridge.lab.runbook --update` rewrites it


def test_the_ground_station_failsafe_watches_outer_loop_and_no_one_else_shares_its_id():
    params = {p.name: p for p in runbook.load_runbook()}
    assert params["MAV_GCS_SYSID"].accept == (SYSTEM_IDS["outer-loop"],)
    assert params["MAV_OPTIONS"].accept == (1,)        # only outer-loop and the vehicle's own components heard
    assert SYSTEM_IDS["outer-loop"] != GROUND_STATION_SYSID
    # the companion programs speak as the vehicle's components, and never under outer-loop's id
    assert companion_system(None, 1, "vision-forwarder") == 1 and companion_system(7, 1, "telemetry-bridge") == 7
    with pytest.raises(ValueError, match="mask a dead outer-loop"):
        companion_system(SYSTEM_IDS["outer-loop"], 1, "vision-forwarder")


@pytest.mark.parametrize("text, why", [
    ('[[param]]\nname = "X"\nvalue = 1\nwhy = "w"\n', "exactly one of accept, range"),
    ('[[param]]\nname = "X"\nvalue = 5\nrange = [0, 1]\nwhy = "w"\n', "not accepted by its own check"),
    ('[[param]]\nname = "lower"\nvalue = 1\naccept = [1]\nwhy = "w"\n', "is not a new parameter name"),
    ('[[param]]\nname = "X"\nvalue = inf\naccept = [1]\nwhy = "w"\n', "finite number"),
    ('[[param]]\nname = "X"\nvalue = 1\naccept = [1]\nwhy = "w"\nextra = 2\n', "nothing else"),
    ("[other]\n", "expected only"),
])
def test_a_malformed_runbook_is_refused_by_name(tmp_path, text, why):
    path = tmp_path / "rb.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=why):
        runbook.load_runbook(path)


def test_the_origin_is_asked_for_until_echoed_and_a_foreign_one_is_reported():
    o = OriginSetter(*LAB_ORIGIN)
    assert o.due(0.0) and not o.due(0.5) and o.due(1.0)           # once a second while pending
    assert o.on_echo(o.lat_e7, o.lon_e7, o.alt_mm + 4) == OriginSetter.CONFIRMED   # ArduPilot keeps cm
    assert not o.due(5.0) and o.sent == 2
    other = OriginSetter(*LAB_ORIGIN)
    assert other.on_echo(other.lat_e7 + 1000, other.lon_e7, other.alt_mm) == OriginSetter.MISMATCH
