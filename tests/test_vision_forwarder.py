"""The pose reaches the autopilot's estimator: `vision-forwarder` sends sitl's own mocap poses back to it as
VISION_POSITION_ESTIMATE or ATT_POS_MOCAP, sitl counts them and measures them against its truth at each
pose's capture time, and a mis-set external-navigation parameter is named at start."""
from __future__ import annotations

import json
import math
import signal
import subprocess
import sys

import numpy as np
import pytest

from bridge import external_nav
from bridge.lab import runbook
from bridge.pose_codec import Pose
from sitl.params import vehicle_params
from sitl.vehicle_profile import load_profile
from tests.sitl_harness import ROOT, sitl


# The program pair in real time for the message ArduPilot's own documentation uses; sitl's reading of the
# other one is checked in lockstep below (and both run by hand with -m slow).
@pytest.mark.parametrize("message", [pytest.param(m, marks=() if m == external_nav.VISION_POSITION_ESTIMATE
                                                  else pytest.mark.slow) for m in external_nav.MESSAGES])
def test_forwarded_poses_match_sitls_truth_and_bad_parameters_are_named(tmp_path, message):
    report, fwd_report = tmp_path / "sitl.json", tmp_path / "fwd.json"
    with sitl(tmp_path, "--report", str(report), "--start", "0.5,-1.0,0,1.0", scenario="lab") as v:
        m = v.connect()
        m.mav.param_set_send(1, 1, b"EK3_SRC1_POSXY", 3, 2)          # GPS, not ExternalNAV
        assert m.recv_match(type="PARAM_VALUE", blocking=True, timeout=3).param_value == 3
        fwd = subprocess.Popen([sys.executable, "-m", "bridge.lab.vision_forwarder", "--mavlink", v.url,
                                "--message", message, "--rate-hz", "30", "--position-sigma-m", "0.001",
                                "--attitude-sigma-rad", "0.01", "--zenoh-connect", v.zenoh_endpoint,
                                "--duration", "4", "--report", str(fwd_report)],
                               cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        out, err = fwd.communicate(timeout=40)
        m.close()
        v.proc.send_signal(signal.SIGTERM)
        v.proc.wait(20)
    assert fwd.returncode == 0, err
    assert "WARNING EK3_SRC1_POSXY = 3, wanted 6" in err
    # every other warning is a run-book parameter sitl reports otherwise, or lacks (it models no fence)
    vehicle = {spec.name: spec.default for spec in vehicle_params(load_profile("qball2"))} | {"EK3_SRC1_POSXY": 3}
    assert sorted(w for w in err.splitlines() if "WARNING" in w and "origin" not in w) == sorted(
        f"vision-forwarder: WARNING {w}" for w in runbook.check(vehicle))
    fw = json.loads(fwd_report.read_text())
    nav = json.loads(report.read_text())["external_nav"]
    assert fw["origin"]["state"] == "confirmed"          # sitl answers REQUEST_MESSAGE with its own origin
    # How many of 4 s at 30 Hz get out depends on how busy the machine is while the two start (the rate is
    # a benchmark's business): enough for the statistics below.
    assert fw["counts"]["sent"] >= 10
    assert nav["counts"]["received"] >= fw["counts"]["sent"] - 2
    assert nav["counts"][message.upper()] == nav["counts"]["received"]
    assert nav["counts"]["compared"] >= 0.95 * nav["counts"]["received"]
    assert nav["position_error_m"]["rms"] < 0.003        # lab mocap noise 0.5 mm, float32 on the wire
    assert nav["yaw_error_rad"]["max"] < 0.02            # yaw noise 2 mrad
    assert 0.0 < nav["last_age_s"] < 1.0                 # 12 ms of mocap latency, then Zenoh and MAVLink


@pytest.mark.parametrize("message", external_nav.MESSAGES)
def test_sitl_reads_either_message_and_measures_it_against_its_truth(message):
    """sitl's own code in lockstep (tools.flights.lockstep): its truth poses, turned into the message as
    vision-forwarder turns them (external_nav.message_fields) and sent back at 30 Hz, are counted by kind
    and compared with its truth at their capture times."""
    from bridge import pose_codec
    from tools.flights.lockstep import LockstepSitl

    v = LockstepSitl(("--start", "0.5,-1.0,0,1.0", "--scenario", "lab"))
    m = v.client()
    poses = []
    v.session().declare_subscriber(v.keys.truth_pose, lambda s: poses.append(pose_codec.decode(s.payload.to_bytes())))
    cov = external_nav.covariance(None, None)
    send = getattr(m.mav, f"{message.lower()}_send")
    sent = 0
    for _ in range(60):
        v.advance(1 / 30)
        send(**external_nav.message_fields(poses[-1], message, cov, 0))
        sent += 1
    v.advance(0.05)
    nav = v.sitl.status()["external_nav"]
    assert nav["counts"]["received"] == sent and nav["counts"][message.upper()] == sent
    assert nav["counts"]["compared"] == sent
    assert nav["position_error_m"]["rms"] < 1e-5 and nav["yaw_error_rad"]["max"] < 1e-5   # float32 on the wire


def test_message_fields_are_ned_frd_with_the_capture_time_and_round_trip():
    from bridge import frames

    q = frames.quat_from_euler(0.05, -0.1, 1.2)
    pose = Pose(7, 1700000000.123456, np.array([1.0, 2.0, 0.5]), q)
    f = external_nav.message_fields(pose, external_nav.VISION_POSITION_ESTIMATE, external_nav.covariance(None, None),
                                    3)
    assert (f["x"], f["y"], f["z"]) == (1.0, -2.0, -0.5)
    assert f["usec"] == 1700000000123456 and f["reset_counter"] == 3 and math.isnan(f["covariance"][0])
    assert f["roll"] == pytest.approx(0.05) and f["pitch"] == pytest.approx(0.1) and f["yaw"] == pytest.approx(-1.2)
    cov = external_nav.covariance(0.01, 0.1)
    assert [cov[i] for i in (0, 6, 11, 15, 18, 20)] == pytest.approx([1e-4] * 3 + [1e-2] * 3) and sum(cov) == \
        pytest.approx(3e-4 + 3e-2)
    with pytest.raises(ValueError, match="not one of"):
        external_nav.message_fields(pose, "odometry", cov, 0)
    r = external_nav.ResetCounter(gap_s=0.5, jump_m=0.5)
    seq = [(0.0, 0.0), (0.03, 0.01), (0.06, 1.0), (1.0, 1.0), (1.03, 1.01)]
    counts = [r.update(Pose(k, t, np.array([x, 0.0, 1.0]), q)) for k, (t, x) in enumerate(seq)]
    assert counts == [0, 0, 1, 2, 2]                     # a jump, then a gap
