"""The hardware layout on loopback: sitl as the autopilot with its Zenoh poses off, its NatNet mocap server
read by mocap-bridge, the pose forwarded to it as VISION_POSITION_ESTIMATE, telemetry on Zenoh, and
outer-loop flying GRNN from the bridged poses (tools.flights.live_experiment.fly_live, layout "hardware").

Each flight is about a minute, so these run by hand: pytest -m slow tests/test_hil_layout.py"""
from __future__ import annotations

import json

import numpy as np
import pytest

from outer_loop.flight_log import COL, FAILSAFES, PHASES, read_log
from tools.flights.live_experiment import fly_live


@pytest.mark.slow
def test_grnn_flies_the_lemniscate_in_the_hardware_layout_as_well_as_directly(tmp_path):
    hw = fly_live("grnn", "lemniscate", "lab", 0, tmp_path / "hw", layout="hardware")
    direct = fly_live("grnn", "lemniscate", "lab", 0, tmp_path / "direct")
    assert hw["returncode"] == 0 and direct["returncode"] == 0, hw["stderr"] + direct["stderr"]
    assert hw["score"]["pos"] == pytest.approx(direct["score"]["pos"], rel=0.25)
    h = hw["hardware"]
    assert h["vision_forwarder"]["parameter_warnings"] == []
    nav = h["external_nav"]
    assert nav["counts"]["compared"] >= 0.95 * h["vision_forwarder"]["counts"]["sent"] > 1000
    assert nav["position_error_m"]["rms"] < 0.003 and nav["yaw_error_rad"]["rms"] < 0.01
    assert h["mocap_bridge"]["counts"]["converted"] > 1000 and h["natnet"]["bad_packets"] == 0
    assert min(h["telemetry_bridge"]["counts"][t] for t in ("attitude", "position", "mode", "armed")) > 10


@pytest.mark.slow
def test_a_mocap_outage_mid_flight_levels_then_lands(tmp_path):
    """The NatNet stream stops 12 s into the simulation (during the trajectory): the bridge says stale then
    lost, the outer loop levels (stale pose) and then lands (pose lost), the vehicle disarms."""
    r = fly_live("grnn", "lemniscate", "lab", 0, tmp_path, layout="hardware", duration=35.0,
                 extra_sitl=("--natnet-stop-s", "12"), extra_outer=("--report", str(tmp_path / "outer.json")))
    assert r["returncode"] == 0, r["stderr"]
    rep = json.loads((tmp_path / "outer.json").read_text())
    assert {"stale_pose", "pose_lost"} <= set(rep["failsafe_events"])
    _, log = read_log(r["log"])
    fs = [FAILSAFES[int(v)] for v in log[:, COL["failsafe"]]]
    first_stale, first_lost = fs.index("stale_pose"), fs.index("pose_lost")
    assert first_stale < first_lost
    assert PHASES[int(log[first_lost, COL["phase"]])] == "land"
    bridge_log = (tmp_path / "mocap_bridge.log").read_text() if (tmp_path / "mocap_bridge.log").exists() else ""
    assert r["hardware"]["mocap_bridge"]["state"] == "lost", bridge_log
    assert np.isfinite(log).all()
