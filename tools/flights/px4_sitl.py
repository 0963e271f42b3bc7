"""The real PX4 SITL with its built-in simulator (SIH, no Gazebo), started and stopped for a flight or a test.

    PX4_SITL=<PX4-Autopilot>/build/px4_sitl_default   (docs/HARDWARE.md says how to build it)

PX4 runs in a working directory of its own (its parameters, logs and
dataman go there, none into the build), headless, as instance I of the
posix start-up script: its onboard MAVLink link (the one an offboard
computer speaks on, MAV_1 "Onboard" mode) sends from UDP 14580 + I to
127.0.0.1:14540 + I, so a Commander listens with udpin on 14540 + I. The
ports are fixed by PX4's start-up script: free_instance picks an I whose
ports are free here. PX4 runs in a session of its own and is stopped
through its process group, whatever it started with it.
"""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

from tools.flights.binary_flight import port_free

# PX4's posix start-up script (ROMFS/px4fmu_common/init.d-posix/px4-rc.mavlink): instance I's UDP ports, each + I.
# The onboard (offboard API) link sends from 14580 to 14540; the ground-station link listens on 18570 and answers
# whoever spoke first; the camera-payload link sends from 14280 to 14030; SIH's display link sends to 19410.
ONBOARD_REMOTE, ONBOARD_LOCAL, GCS_LOCAL, GCS_REMOTE = 14540, 14580, 18570, 14550
PAYLOAD_REMOTE, SIH_DISPLAY_REMOTE = 14030, 19410
_PORTS = (ONBOARD_REMOTE, ONBOARD_LOCAL, GCS_LOCAL, GCS_REMOTE, PAYLOAD_REMOTE, SIH_DISPLAY_REMOTE)
MODEL = "sihsim_quadx"     # SIH's quadrotor (SYS_AUTOSTART 10040)


def default_build() -> Path | None:
    value = os.environ.get("PX4_SITL")
    return Path(value) if value else None


def usable_build(build: Path | None) -> bool:
    return build is not None and (build / "bin" / "px4").is_file() and (build / "etc").is_dir()


def free_instance() -> int:
    """A PX4 SITL instance number whose UDP ports are free here."""
    for i in range(0, 40):
        if all(port_free(p + i, socket.SOCK_DGRAM) for p in _PORTS):
            return i
    raise RuntimeError("no free PX4 SITL instance number")


@dataclass
class Px4Sitl:
    process: subprocess.Popen
    instance: int
    work_dir: Path

    @property
    def sysid(self) -> int:
        """PX4's MAV_SYS_ID: its start-up script sets instance + 1."""
        return self.instance + 1

    @property
    def commander_url(self) -> str:
        """Where an offboard computer listens for this instance's onboard link."""
        return f"udpin:127.0.0.1:{ONBOARD_REMOTE + self.instance}"

    @property
    def gcs_url(self) -> str:
        """This instance's ground-station link, which answers whoever speaks to it first."""
        return f"udpout:127.0.0.1:{GCS_LOCAL + self.instance}"

    @property
    def payload_url(self) -> str:
        """Where a companion program listens for this instance's camera-payload link (vision-forwarder's)."""
        return f"udpin:127.0.0.1:{PAYLOAD_REMOTE + self.instance}"

    @property
    def sih_display_url(self) -> str:
        """Where SIH's display link (its ground truth, HIL_STATE_QUATERNION) is listened for."""
        return f"udpin:127.0.0.1:{SIH_DISPLAY_REMOTE + self.instance}"

    def stop(self, timeout_s: float = 10.0) -> None:
        if self.process.poll() is not None:
            return
        os.killpg(self.process.pid, signal.SIGTERM)
        try:
            self.process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(self.process.pid, signal.SIGKILL)
            self.process.wait(timeout_s)


def start(build: Path, work_dir: Path, instance: int | None = None, ready_timeout_s: float = 60.0) -> Px4Sitl:
    """PX4 SIH from `build`, in work_dir, its output in work_dir/px4.out; returns once its start-up script
    has run (or raises with the output's end)."""
    instance = free_instance() if instance is None else instance
    work_dir.mkdir(parents=True, exist_ok=True)
    out = work_dir / "px4.out"
    source = build.parent.parent   # <PX4-Autopilot>/build/px4_sitl_default -> the source tree (test_data)
    cmd = [str(build / "bin" / "px4"), str(build / "etc"), "-s", "etc/init.d-posix/rcS", "-i", str(instance),
           "-w", str(work_dir), "-d"]
    if (source / "test_data").is_dir():
        cmd[4:4] = ["-t", str(source / "test_data")]
    with open(out, "wb") as f:
        p = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                             env=dict(os.environ, PX4_SIM_MODEL=MODEL), start_new_session=True)
    sitl = Px4Sitl(p, instance, work_dir)
    t_end = time.monotonic() + ready_timeout_s
    while time.monotonic() < t_end:
        if p.poll() is not None:
            break
        if b"Startup script returned successfully" in out.read_bytes():
            return sitl
        time.sleep(0.2)
    sitl.stop()
    raise RuntimeError(f"PX4 SITL did not start (exit {p.returncode}): {out.read_bytes()[-2000:].decode(errors='replace')}")
