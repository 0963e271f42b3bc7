"""Start a real `sitl` process on loopback (free ports), talk to it, always stop it (by PID)."""
from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from bridge.mavlink_v2 import mavutil
from tools.flights.live_experiment import free_port  # noqa: F401  (the tests take it from here)

ROOT = Path(__file__).resolve().parents[1]


@dataclass
class RunningSitl:
    proc: subprocess.Popen
    mavlink_port: int
    zenoh_endpoint: str
    log_path: Path

    @property
    def url(self) -> str:
        return f"tcp:127.0.0.1:{self.mavlink_port}"

    def output(self) -> str:
        return self.log_path.read_text(errors="replace")

    def connect(self, source_system: int = 255):
        """A pymavlink client on the vehicle's TCP port, with the vehicle's heartbeat seen."""
        m = mavutil.mavlink_connection(self.url, source_system=source_system, autoreconnect=False)
        hb = m.wait_heartbeat(timeout=10)
        assert hb is not None, "no HEARTBEAT from sitl within 10 s\n" + self.output()
        return m

    def stop(self, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode


def _wait_for_port(port: int, proc: subprocess.Popen, log: Path, timeout: float = 30.0) -> None:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if proc.poll() is not None:
            raise RuntimeError(f"sitl exited with {proc.returncode}:\n{log.read_text(errors='replace')}")
        if "sitl: " in log.read_text(errors="replace"):
            try:
                with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                    return
            except OSError:
                pass
        time.sleep(0.05)
    raise RuntimeError(f"sitl did not open port {port} in {timeout} s:\n{log.read_text(errors='replace')}")


@contextmanager
def sitl(tmp_path: Path, *extra: str, scenario: str = "nominal"):
    """A running sitl (MAVLink tcpin and Zenoh listen on free loopback ports), stopped on exit."""
    mav_port, zenoh_port = free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{zenoh_port}"
    log = tmp_path / f"sitl-{mav_port}.log"
    cmd = [sys.executable, "-m", "sitl.main", "--scenario", scenario,
           "--mavlink", f"tcpin:127.0.0.1:{mav_port}", "--zenoh-listen", endpoint, *extra]
    with open(log, "wb") as out:
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=out, stderr=subprocess.STDOUT)
    running = RunningSitl(proc, mav_port, endpoint, log)
    try:
        _wait_for_port(mav_port, proc, log)
        yield running
    finally:
        running.stop()


def report(path: Path) -> dict:
    return json.loads(path.read_text())


# -- client helpers (what a pymavlink script does against ArduCopter) --------------------

def set_interval(m, name: str, hz: float) -> None:
    msg_id = getattr(mavutil.mavlink, f"MAVLINK_MSG_ID_{name}")
    m.mav.command_long_send(m.target_system, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                            msg_id, 1e6 / hz, 0, 0, 0, 0, 0)
    ack = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=3)
    assert ack is not None and ack.result == 0, ack


def set_param(m, name: str, value: float) -> None:
    m.mav.param_set_send(m.target_system, 1, name.encode(), value, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
    t_end = time.monotonic() + 3
    while time.monotonic() < t_end:
        pv = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=1)
        if pv is not None and pv.param_id == name:
            assert pv.param_value == value, pv
            return
    raise AssertionError(f"no PARAM_VALUE echo for {name}")


def command(m, cmd: int, *params: float, timeout: float = 3.0):
    p = list(params) + [0.0] * (7 - len(params))
    m.mav.command_long_send(m.target_system, 1, cmd, 0, *p)
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        ack = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=timeout)
        if ack is not None and ack.command == cmd:
            return ack
    return None


def arm_with_retries(m, timeout: float = 10.0) -> None:
    """Arm as against a real ArduCopter: refused until its checks pass, so retry."""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        ack = command(m, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        if ack is not None and ack.result == 0:
            return
        time.sleep(0.3)
    raise AssertionError("vehicle did not accept arming")


def set_mode(m, name: str) -> None:
    mode_id = m.mode_mapping()[name]
    ack = command(m, mavutil.mavlink.MAV_CMD_DO_SET_MODE, mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode_id)
    assert ack is not None and ack.result == 0, ack


@contextmanager
def vehicle_heartbeating_to_commander(autopilot: int):
    """A Commander listening on a free loopback UDP port and a vehicle's socket that has sent it one HEARTBEAT of
    this MAV_AUTOPILOT type (system 1, component 1), as ArduPilot SITL's udpclient port speaks first; yields
    (commander, vehicle socket, the vehicle's MAVLink encoder). The caller waits for the vehicle."""
    from outer_loop.commander import Commander

    port = free_port()
    c = Commander(f"udpin:127.0.0.1:{port}")
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    vehicle.settimeout(2.0)
    mav = mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    try:
        vehicle.sendto(mav.heartbeat_encode(mavutil.mavlink.MAV_TYPE_QUADROTOR, autopilot, 0, 4, 3).pack(mav),
                       ("127.0.0.1", port))
        yield c, vehicle, mav
    finally:
        vehicle.close()
        c.close()
