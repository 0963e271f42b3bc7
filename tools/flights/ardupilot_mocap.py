"""`ardupilot-mocap`: motion capture of a vehicle flown by ArduPilot's own SITL, on the Zenoh pose key.

    arducopter --model quad --enable-fgview ...        # the real autopilot and its physics
    ardupilot-mocap --fdm 127.0.0.1:5503 --rate-hz 50   # -> qball/qball2_0/mocap/pose

ArduPilot's SITL sends its physics state after every step as a FlightGear
"net FDM" packet (`--enable-fgview`, UDP to 127.0.0.1:5503 + 10 x instance):
geodetic position and attitude as NED/FRD Euler angles. The position is
written from ArduPilot's Location (latitude and longitude int32 in 1e-7 deg,
altitude in cm), so it is quantized to about 1 cm: StepLine takes a line
through the last steps' positions (see there). This program takes that state as the truth a motion-capture system
would see, runs it through the same camera model sitl uses
(sitl.mocap_emulator: frame rate, latency, noise, dropouts from a scenario's
[mocap] table) and publishes the frames with the project's pose codec, in W
about the origin (bridge.frames: x north, y west, z up), stamped with this
host's CLOCK_REALTIME at capture, as mocap-bridge stamps a real system's frames.

The packet carries no time of its own, and the SITL runs its physics steps in
bursts (several steps back to back, then a sleep of a few milliseconds), so an
arrival time is up to ~6 ms late. The steps themselves are evenly spaced in
time: StepClock stamps packet k at c + k T, T the mean step period and c the
lower envelope of arrival - k T over the last half second, which takes the
bursts out. Every packet is range-checked before use; a bad one is counted by
reason and dropped.
"""
from __future__ import annotations

import argparse
import math
import select
import socket
import struct
import sys
import time

import numpy as np

from bridge import cli, frames
from tools.flights.sim_mocap import (POLL_S, SimMocap, StateRefused, StepClock, StepLine, add_camera_args,
                                    check_geodetic, state_at)

FDM_VERSION = 0x18        # FGNetFDM version 24, the one ArduPilot's SITL writes
# version, padding, longitude, latitude, altitude (doubles), agl, phi, theta, psi (floats); network order
_HEAD = struct.Struct(">II3d4f")
FDM_PORT = 5503           # ArduPilot's default; + 10 x its instance
MAX_TILT_RAD = math.pi    # any attitude is representable; beyond is garbage
FdmError = StateRefused   # a packet that is not a usable FDM state


def parse_fdm(packet: bytes) -> tuple[float, float, float, float, float, float]:
    """(lat deg, lon deg, alt m, roll, pitch, yaw rad NED/FRD) of one FGNetFDM packet, checked."""
    if len(packet) < _HEAD.size:
        raise FdmError("size")
    version, _pad, lon, lat, alt, _agl, roll, pitch, yaw = _HEAD.unpack_from(packet)
    if version != FDM_VERSION:
        raise FdmError("version")
    values = (lon, lat, alt, roll, pitch, yaw)
    if not all(math.isfinite(v) for v in values):
        raise FdmError("non_finite")
    lat_deg, lon_deg = math.degrees(lat), math.degrees(lon)
    check_geodetic(lat_deg, lon_deg, alt)
    if max(abs(roll), abs(pitch)) > MAX_TILT_RAD or abs(yaw) > 2 * math.pi:
        raise FdmError("attitude_range")
    return lat_deg, lon_deg, alt, roll, pitch, yaw


def state_of_fdm(fields, origin) -> np.ndarray:
    """The sitl state layout (position W at 0:3, quaternion FLU->W at 6:10) of a parsed packet, its position
    range-checked (sim_mocap.state_at)."""
    lat, lon, alt, roll, pitch, yaw = fields
    return state_at(origin, lat, lon, alt, frames.quat_from_euler(*frames.euler_ned_to_world(roll, pitch, yaw)))


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="ardupilot-mocap", description=__doc__.splitlines()[0])
    ap.add_argument("--fdm", type=cli.host_port, default=("127.0.0.1", FDM_PORT), metavar="HOST:PORT",
                    help="where ArduPilot's SITL sends its FDM packets (bound here; loopback by default)")
    add_camera_args(ap)
    return ap


class FdmMocap(SimMocap):
    name = "ardupilot-mocap"

    def __init__(self, args):
        super().__init__(args, StepClock(), StepLine())
        self.source = f"FDM on {args.fdm[0]}:{args.fdm[1]}"
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(args.fdm)
        self.sock.setblocking(False)

    def poll(self) -> None:
        """Every FDM packet waiting (or the next within POLL_S)."""
        ready, _, _ = select.select([self.sock], [], [], POLL_S)
        if not ready:
            return
        while True:
            try:
                packet = self.sock.recv(2048)
            except BlockingIOError:
                return
            self.take(time.time(), packet)

    def state(self, packet: bytes) -> np.ndarray:
        return state_of_fdm(parse_fdm(packet), self.args.origin)

    def close_source(self) -> None:
        self.sock.close()


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return cli.start("ardupilot-mocap", lambda: FdmMocap(args)).run()


if __name__ == "__main__":
    sys.exit(main())
