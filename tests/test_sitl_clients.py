"""Ground-station software against the live `sitl`, used as a new user would: MAVProxy and MAVSDK."""
from __future__ import annotations

import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from sitl.params import vehicle_params
from sitl.vehicle_profile import load_profile
from tests.sitl_harness import sitl

MAVPROXY = Path(sys.executable).with_name("mavproxy.py")


class Console:
    """MAVProxy's console over a pipe: type a line, read what it prints."""

    def __init__(self, cmd: list[str], cwd: Path):
        self.proc = subprocess.Popen(cmd, cwd=cwd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, bufsize=1)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.proc.stdout:
            self.lines.append(line)

    @property
    def text(self) -> str:
        return "".join(self.lines)

    def wait_for(self, needle: str, timeout: float = 20.0) -> str:
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            if needle in self.text:
                return self.text
            time.sleep(0.1)
        raise AssertionError(f"MAVProxy never printed {needle!r}:\n{self.text[-3000:]}")

    def type(self, line: str) -> None:
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def close(self) -> None:
        """SIGKILL: through a pipe MAVProxy's own `exit` took more than 10 s to end it and SIGTERM more than 5 s;
        it keeps nothing this test reads."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def test_mavproxy_shows_mode_armed_state_and_attitude_and_commands_the_vehicle(tmp_path):
    """Also what a ground station shows of the parameters: a value from sitl's --defaults file, and the units
    and range of sitl --param-metadata's apm.pdef.xml (MAVProxy's own reader); and no fence message."""
    defaults = tmp_path / "lab.parm"
    defaults.write_text("# a lab's defaults, as MAVProxy's param save writes them\r\nGUID_TIMEOUT     2.500000\r\n")
    metadata = tmp_path / "apm.pdef.xml"
    from sitl.main import main as sitl_main
    assert sitl_main(["--param-metadata", str(metadata)]) == 0
    with sitl(tmp_path, "--warmup", "1", "--defaults", str(defaults)) as v:
        con = Console([str(MAVPROXY), "--master", v.url, "--state-basedir", str(tmp_path)], tmp_path)
        try:
            con.wait_for("Detected vehicle 1:1")
            con.wait_for("STABILIZE>")                 # the prompt is the mode, by ArduCopter's table
            con.wait_for(f"Received {len(vehicle_params(load_profile('qball2')))} parameters")
            con.type(f"param set_xml_filepath {metadata}")
            con.type("param help WPNAV_SPEED_UP")
            con.wait_for("Units : cm/s")
            up = next(p for p in vehicle_params(load_profile("qball2")) if p.name == "WPNAV_SPEED_UP")
            assert f"Range : {up.lo:g} {up.hi:g}" in con.text
            con.type("param show GUID_TIMEOUT")
            con.wait_for("GUID_TIMEOUT     2.5")
            con.type("set streamrate 10")              # MAVProxy's REQUEST_DATA_STREAM
            time.sleep(1.5)
            con.type("status ATTITUDE")
            con.wait_for("ATTITUDE {time_boot_ms")
            con.type("mode GUIDED_NOGPS")
            con.wait_for("GUIDED_NOGPS>")
            con.type("arm throttle")
            con.wait_for("ARMED")
            con.type("mode LAND")
            con.wait_for("LAND>")
            # LAND on the ground: ArduCopter's landing detector disarms about a second later.
            con.wait_for("DISARMED", timeout=10)
        finally:
            con.close()
        assert "COMPONENT_ARM_DISARM: ACCEPTED" in con.text and "DO_SET_MODE: ACCEPTED" in con.text
        assert "fence" not in con.text.lower(), con.text


def test_the_run_books_routing_serves_each_client_on_an_output_of_its_own(tmp_path):
    """docs/HARDWARE.md's MAVLink routing: MAVProxy with one --out per client (its tcpin output serves one client
    only: a second got no heartbeat). Two clients, as outer-loop (245) and as a companion component of the
    vehicle's own system (vision-forwarder's ids), each hear the vehicle and get their own answers."""
    from tests.sitl_harness import mavutil
    from tools.flights.binary_flight import free_udp_port

    ports = [free_udp_port(), free_udp_port()]
    with sitl(tmp_path, "--warmup", "1") as v:
        con = Console([str(MAVPROXY), "--master", v.url, "--state-basedir", str(tmp_path),
                       *(f"--out=udp:127.0.0.1:{p}" for p in ports)], tmp_path)
        clients = [mavutil.mavlink_connection(f"udpin:127.0.0.1:{ports[0]}", source_system=245, source_component=191),
                   mavutil.mavlink_connection(f"udpin:127.0.0.1:{ports[1]}", source_system=1, source_component=197)]
        try:
            con.wait_for("Detected vehicle 1:1")
            for c in clients:
                hb = c.wait_heartbeat(timeout=10)
                assert hb is not None and c.target_system == 1
            for c, name in zip(clients, (b"MAV_GCS_SYSID", b"GUID_TIMEOUT"), strict=True):
                answer = None
                for _ in range(5):   # a UDP output learns its client from the client's first datagram
                    c.mav.param_request_read_send(1, 1, name, -1)
                    answer = c.recv_match(type="PARAM_VALUE", blocking=True, timeout=1.0)
                    if answer is not None and answer.param_id == name.decode():
                        break
                assert answer is not None and answer.param_id == name.decode()
        finally:
            for c in clients:
                c.close()
            con.close()


mavsdk = pytest.importorskip("mavsdk")


def until(pred, timeout: float = 5.0) -> bool:
    """pred() becomes true within timeout (the vehicle's state reaches MAVSDK with its 1 Hz heartbeat)."""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(0.1)
    return pred()


def _try(call) -> bool:
    from mavsdk.plugins.action import ActionError
    try:
        call()
        return True
    except ActionError:
        return False


def test_mavsdk_connects_arms_changes_mode_and_flies_attitude_setpoints(tmp_path):
    from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.offboard import Attitude, Offboard
    from mavsdk.plugins.telemetry import FlightMode, Telemetry

    with sitl(tmp_path, "--warmup", "1") as v:
        sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            assert sdk.add_any_connection(f"tcpout://127.0.0.1:{v.mavlink_port}") == ConnectionResult.SUCCESS
            system = None
            t_end = time.monotonic() + 15
            while system is None and time.monotonic() < t_end:
                system = sdk.first_autopilot(1.0)
            assert system is not None, "MAVSDK found no autopilot"
            telemetry, action, offboard = Telemetry(system), Action(system), Offboard(system)
            telemetry.set_rate_attitude_euler(20.0)
            assert until(lambda: telemetry.flight_mode() == FlightMode.STABILIZED)
            assert telemetry.armed() is False
            # As against a real ArduPilot: arming is refused until its checks pass, so retry.
            assert until(lambda: _try(action.arm), timeout=10)
            assert until(lambda: telemetry.armed() is True)
            offboard.set_attitude(Attitude(0.0, 0.0, 0.0, 0.62))   # roll, pitch, yaw [deg], thrust
            offboard.start()                                       # ArduPilot: GUIDED
            t_end = time.monotonic() + 3.0
            while time.monotonic() < t_end:
                offboard.set_attitude(Attitude(0.0, 0.0, 0.0, 0.62))
                time.sleep(0.05)
            assert until(lambda: telemetry.flight_mode() == FlightMode.OFFBOARD)   # MAVSDK's name for GUIDED
            t_end = time.monotonic() + 2.5
            while time.monotonic() < t_end:
                offboard.set_attitude(Attitude(10.0, 0.0, 0.0, 0.5))
                time.sleep(0.05)
            att = telemetry.attitude_euler()
            assert att.roll_deg == pytest.approx(10.0, abs=1.0)
            assert abs(att.pitch_deg) < 1.0
        finally:
            sdk.destroy()
    assert math.isfinite(att.yaw_deg) and os.path.exists(v.log_path)
