"""`telemetry-bridge`: the vehicle's telemetry on Zenoh (a dashboard needs no MAVLink client of its own), and
commands bridged back only when --allow-commands says so."""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest

from bridge.keys import VehicleKeys
from tests.sitl_harness import ROOT, free_port, mavutil, sitl
from tests.test_mocap_bridge import Collector

KEYS = VehicleKeys()


# CI runs the bridge with commands allowed (one allowed, one not on its list: forwarded, refused); without
# --allow-commands nothing is forwarded (by hand, -m slow; the verdicts are checked in process below).
@pytest.mark.parametrize("allow", [pytest.param(False, marks=pytest.mark.slow), True])
def test_telemetry_topics_and_commands_only_when_allowed(tmp_path, allow):
    own = f"tcp/127.0.0.1:{free_port()}"
    report = tmp_path / "tb.json"
    with sitl(tmp_path, "--warmup", "0.2", "--start", "0.2,0.3,0,0") as v:
        tb = subprocess.Popen([sys.executable, "-m", "bridge.lab.telemetry_bridge", "--mavlink", v.url, "--zenoh-listen",
                               own, "--report", str(report),
                               *(["--allow-commands", "--allow-command", "COMPONENT_ARM_DISARM"] if allow else [])],
                              cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            assert tb.stdout.readline().startswith("telemetry-bridge: "), tb.stderr.read()
            col = Collector((own,), [KEYS.telemetry(t) for t in ("attitude", "position", "mode", "armed", "battery",
                                                                 "statustext")])
            m = v.connect()
            time.sleep(1.0)
            # Something to see: GUIDED_NOGPS, armed, one setpoint, then GUID_TIMEOUT's STATUSTEXT.
            m.mav.param_set_send(1, 1, b"GUID_TIMEOUT", 0.2, 9)
            m.set_mode(20)
            m.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            assert m.recv_match(type="COMMAND_ACK", blocking=True, timeout=3).result == 0
            m.mav.set_attitude_target_send(0, 1, 1, 0b00000111, [1, 0, 0, 0], 0, 0, 0, 0.5)
            time.sleep(2.5)
            # A disarm put on the command key, as a raw frame from another component.
            sender = mavutil.mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
            frame = sender.command_long_encode(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196,
                                               0, 0, 0, 0, 0).pack(sender)
            col.session.put(f"{KEYS.root}/command/mavlink", frame)
            col.session.put(f"{KEYS.root}/command/mavlink", b"not a frame")
            col.session.put(f"{KEYS.root}/command/mavlink", sender.command_long_encode(   # not on the allow list
                1, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 9, 0, 0, 0, 0, 0).pack(sender))   # LAND
            hb, t_end = None, time.monotonic() + 2.5      # the newest HEARTBEAT (older ones are queued)
            while time.monotonic() < t_end:
                hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5) or hb
            armed_after = bool(hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            m.close()
            col.close()
        finally:
            tb.send_signal(signal.SIGTERM)
            tb.wait(20)
    assert tb.returncode == 0, tb.stderr.read()
    got = {t.rsplit("/", 1)[1]: [json.loads(b) for _, b in v] for t, v in col.got.items()}
    assert len(got["attitude"]) > 150 and len(got["position"]) > 150      # ~50 Hz for over 4 s
    assert got["position"][-1]["frame"] == "W" and got["position"][-1]["x_m"] == pytest.approx(0.2, abs=0.05)
    assert got["position"][-1]["y_m"] == pytest.approx(0.3, abs=0.05)     # W, not NED: y is not negated
    assert {"STABILIZE", "GUIDED_NOGPS"} <= {p["name"] for p in got["mode"]}
    assert any(p["armed"] for p in got["armed"])
    assert got["battery"] and "voltage_v" in got["battery"][-1]
    assert any("no setpoint" in p["text"] for p in got["statustext"]), got["statustext"]
    counts = json.loads(report.read_text())["counts"]
    if allow:
        assert not armed_after and counts["commands_forwarded"] == 1 and counts["commands_refused"] == 2
        assert {"STABILIZE", "GUIDED_NOGPS"} == {p["name"] for p in got["mode"]}   # LAND never reached it
    else:
        assert armed_after and counts["commands_forwarded"] == 0


def test_the_default_allow_list_refuses_arming_modes_parameter_writes_and_setpoints():
    from bridge.lab.telemetry_bridge import command_verdict

    M = mavutil.mavlink
    enc = M.MAVLink(None)
    deny = [enc.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0),
            enc.command_long_encode(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 20, 0, 0, 0, 0, 0),
            enc.set_mode_encode(1, 1, 20), enc.param_set_encode(1, 1, b"GUID_OPTIONS", 8, 9),
            enc.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.9)]
    assert [command_verdict(m, 1) for m in deny] == ["command_denied", "command_denied", "message_denied",
                                                      "message_denied", "message_denied"]
    allow = [enc.command_long_encode(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 30, 1e5, 0, 0, 0, 0, 0),
             enc.param_request_read_encode(1, 1, b"ANGLE_MAX", -1)]
    assert [command_verdict(m, 1) for m in allow] == [None, None]
    assert command_verdict(enc.param_request_read_encode(7, 1, b"ANGLE_MAX", -1), 1) == "not_for_the_vehicle"
