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
from collections import deque
import dataclasses
import json
import math
import select
import socket
import struct
import sys
import time

import numpy as np

from bridge import cli, frames, pose_codec
from bridge.keys import DEFAULT_PREFIX, VehicleKeys, default_vehicle_id
from bridge.realtime import stop_flag_on_signals
from bridge.zenoh_session import add_zenoh_args, flags_from_args, open_session
from sitl.mocap_emulator import MocapEmulator
from sitl.scenario import load_scenario

FDM_VERSION = 0x18        # FGNetFDM version 24, the one ArduPilot's SITL writes
# version, padding, longitude, latitude, altitude (doubles), agl, phi, theta, psi (floats); network order
_HEAD = struct.Struct(">II3d4f")
FDM_PORT = 5503           # ArduPilot's default; + 10 x its instance
MAX_TILT_RAD = math.pi    # any attitude is representable; beyond is garbage
MAX_OFFSET_M = 1e4        # the codec's own position bound


class FdmError(ValueError):
    """A packet that is not a usable FDM state: `reason` is a fixed word to count it by."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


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
    if abs(lat_deg) > 90.0 or abs(lon_deg) > 180.0 or not -1000.0 <= alt <= 20000.0:
        raise FdmError("position_range")
    if max(abs(roll), abs(pitch)) > MAX_TILT_RAD or abs(yaw) > 2 * math.pi:
        raise FdmError("attitude_range")
    return lat_deg, lon_deg, alt, roll, pitch, yaw


def state_of_fdm(fields, origin) -> np.ndarray:
    """The sitl state layout (position W at 0:3, quaternion FLU->W at 6:10) of a parsed packet."""
    lat, lon, alt, roll, pitch, yaw = fields
    ned = frames.geodetic_to_ned(*origin, lat, lon, alt)
    if float(np.max(np.abs(ned))) > MAX_OFFSET_M:
        raise FdmError("far_from_origin")
    x = np.zeros(13)
    x[0:3] = frames.ned_to_world(ned)
    x[6:10] = frames.quat_from_euler(*frames.euler_ned_to_world(roll, pitch, yaw))
    return x


class StepClock:
    """Capture times of evenly spaced physics steps from their bursty arrival times (see the module doc).

    Every REFRESH packets the step period T is the least-squares slope of arrival against packet number
    over the last WINDOW packets and c the lower envelope of arrival - k T there; between refreshes the
    stamp is c + k T, never later than the packet's own arrival."""

    WINDOW = 600   # packets (half a second at ArduPilot's 1200 Hz quad physics)
    REFRESH = 50

    def __init__(self):
        self.count = 0
        self._k: deque[int] = deque(maxlen=self.WINDOW)
        self._a: deque[float] = deque(maxlen=self.WINDOW)
        self._fit: tuple[float, float] | None = None   # (c, T)

    def stamp(self, arrival: float) -> float:
        k = self.count
        self.count += 1
        self._k.append(k)
        self._a.append(arrival)
        if len(self._k) >= 20 and (self._fit is None or k % self.REFRESH == 0):
            ks, arr = np.array(self._k, dtype=float), np.array(self._a)
            period = float(np.polyfit(ks - ks[0], arr, 1)[0])
            if period > 0.0:
                self._fit = (float(np.min(arr - ks * period)), period)
        if self._fit is None:
            return arrival
        c, period = self._fit
        return min(arrival, c + k * period)


class StepLine:
    """The position at the newest physics step, as the least-squares line through the last WINDOW steps.

    The FDM position sits on a grid of about 1.1 cm (ArduPilot's Location: 1e-7 deg, cm), a 3 mm RMS
    error, six times the lab camera's noise, which the outer loop's derivative action turns into
    chattering commands. The steps are evenly spaced in physics time, so the line is fitted against step
    number, and its value at the newest step has no lag for uniform motion. Over the lemniscate's motion
    quantized to 1.1 cm, 80 ms of steps leaves 1.1 mm RMS (tests/test_ardupilot_mocap.py); a vehicle at rest
    keeps a fixed offset of at most half a grid step, as it would with the raw packets."""

    WINDOW = 96   # steps: 80 ms at the quad's 1200 Hz physics

    def __init__(self, window: int = WINDOW):
        j = np.arange(window, dtype=float)
        jbar = (window - 1) / 2.0
        # the fitted line's value at j = window - 1 is weights @ positions
        self.weights = 1.0 / window + (j - jbar) * (window - 1 - jbar) / float(np.sum((j - jbar) ** 2))
        self.ring = np.zeros((window, 3))
        self.count = 0

    def update(self, position: np.ndarray) -> np.ndarray:
        """Add the newest step's position; the fitted position now (the raw one until the window is full)."""
        self.ring[:-1] = self.ring[1:]
        self.ring[-1] = position
        self.count += 1
        if self.count < len(self.weights):
            return np.array(position, dtype=float)
        return self.weights @ self.ring


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="ardupilot-mocap", description=__doc__.splitlines()[0])
    ap.add_argument("--fdm", type=cli.host_port, default=("127.0.0.1", FDM_PORT), metavar="HOST:PORT",
                    help="where ArduPilot's SITL sends its FDM packets (bound here; loopback by default)")
    ap.add_argument("--origin", type=cli.geodetic_origin, default=frames.LAB_ORIGIN, metavar="LAT,LON,ALT",
                    help="the lab origin (the SITL's --home): W's zero")
    ap.add_argument("--scenario", default="lab", help="whose [mocap] table models the cameras (default lab)")
    ap.add_argument("--rate-hz", type=cli.number(1.0, 1000.0), help="frame rate (default: the scenario's)")
    ap.add_argument("--ideal", action="store_true",
                    help="no latency, noise or dropouts: the physics state itself at the frame rate")
    ap.add_argument("--truth-rate", type=cli.number(0.0, 1000.0), default=100.0,
                    help="ground-truth pose rate [Hz] on the truth key (for scoring), 0 = off")
    ap.add_argument("--seed", type=cli.integer(0, 2**63 - 1), default=0)
    ap.add_argument("--source-id", type=cli.integer(0, 2**32 - 1), default=0)
    ap.add_argument("--vehicle-id", type=cli.key_chunk, default=default_vehicle_id())
    ap.add_argument("--key-prefix", type=cli.key_chunk, default=DEFAULT_PREFIX)
    ap.add_argument("--duration", type=cli.number(0.0, 1e7, above=True))
    ap.add_argument("--report", metavar="FILE", type=cli.out_file)
    add_zenoh_args(ap)
    return ap


class FdmMocap:
    def __init__(self, args):
        import zenoh

        self.args = args
        mocap = dict(load_scenario(args.scenario).mocap)
        if args.rate_hz is not None:
            mocap["rate_hz"] = args.rate_hz
        if args.ideal:
            mocap.update({k: 0.0 for k in ("latency_s", "latency_jitter_s", "position_noise_m", "yaw_noise_rad",
                                           "tilt_noise_rad", "dropout_probability")})
        self.mocap = mocap
        self.camera = MocapEmulator(mocap, np.random.default_rng(args.seed), args.source_id)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(args.fdm)
        self.sock.setblocking(False)
        self.keys = VehicleKeys(args.vehicle_id, args.key_prefix)
        self.session = open_session(flags_from_args(args))
        self.pub = self.session.declare_publisher(
            self.keys.mocap_pose, express=True, priority=zenoh.Priority.REAL_TIME,
            congestion_control=zenoh.CongestionControl.DROP)
        self.pub_truth = self.session.declare_publisher(
            self.keys.truth_pose, express=True, congestion_control=zenoh.CongestionControl.DROP)
        self.counts = {"packets": 0, "published": 0, "truth": 0, "refused": {}}
        self.clock = StepClock()
        self.line = StepLine()
        self._next_truth = 0.0
        self.t0 = time.time()

    def handle(self, packet: bytes, t_rx: float) -> None:
        """One FDM packet that arrived at t_rx (CLOCK_REALTIME): capture, then publish what is due."""
        self.counts["packets"] += 1
        try:
            x = state_of_fdm(parse_fdm(packet), self.args.origin)
        except FdmError as e:
            self.counts["refused"][e.reason] = self.counts["refused"].get(e.reason, 0) + 1
            return
        t_rx = self.clock.stamp(t_rx)
        x[0:3] = self.line.update(x[0:3])
        t = t_rx - self.t0    # the camera model runs on time since start; the wire carries realtime
        self.camera.capture(t, x)
        if self.args.truth_rate > 0 and t >= self._next_truth:
            self._next_truth = t + 1.0 / self.args.truth_rate
            self.pub_truth.put(pose_codec.encode(pose_codec.Pose(
                self.counts["truth"], t_rx, x[0:3], x[6:10], pose_codec.FRAME_WORLD_FLU,
                pose_codec.FLAG_TRUTH | pose_codec.FLAG_TRACKING_VALID, self.args.source_id, time.time_ns())))
            self.counts["truth"] += 1
        for pose in self.camera.due(t):
            stamped = dataclasses.replace(pose, capture_time_s=pose.capture_time_s + self.t0,
                                          publish_time_ns=time.time_ns())
            self.pub.put(pose_codec.encode(stamped))
            self.counts["published"] += 1

    def run(self) -> int:
        stop = stop_flag_on_signals()
        t_end = None if self.args.duration is None else time.monotonic() + self.args.duration
        print(f"ardupilot-mocap: FDM on {self.args.fdm[0]}:{self.args.fdm[1]} -> {self.keys.mocap_pose} at "
              f"{self.mocap['rate_hz']:g} Hz", flush=True)
        while not stop.is_set() and (t_end is None or time.monotonic() < t_end):
            ready, _, _ = select.select([self.sock], [], [], 0.05)
            if not ready:
                continue
            while True:
                try:
                    packet = self.sock.recv(2048)
                except BlockingIOError:
                    break
                self.handle(packet, time.time())
        self.pub.undeclare()
        self.pub_truth.undeclare()
        self.session.close()
        self.sock.close()
        report = {"counts": self.counts, "dropped_by_camera_model": self.camera.dropped, "mocap": self.mocap}
        if self.args.report:
            with open(self.args.report, "w", encoding="utf-8") as f:
                json.dump(report, f, indent=2)
        print(f"ardupilot-mocap: stopped; {self.counts}", flush=True)
        return 0


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return cli.start("ardupilot-mocap", lambda: FdmMocap(args)).run()


if __name__ == "__main__":
    sys.exit(main())
