"""Motion capture of a vehicle flown by another simulator: its physics state through sitl's camera model, on Zenoh.

The part `ardupilot-mocap` (ArduPilot SITL's FDM packets) and `px4-mocap`
(PX4 SIH's ground truth over MAVLink) share: each reads its simulator's state
its own way and hands it here, stamped with the CLOCK_REALTIME of the
instant it describes, as the sitl state layout (position W at 0:3,
quaternion FLU->W at 6:10). Here it goes through the same camera model sitl
uses (sitl.mocap_emulator: frame rate, latency, noise, dropouts from a
scenario's [mocap] table, or none with --ideal) onto the mocap pose key, and
as it is onto the truth key (for scoring), with the project's pose codec.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import time
from collections import deque

import numpy as np

from bridge import cli, frames, pose_codec
from bridge.keys import DEFAULT_PREFIX, VehicleKeys, default_vehicle_id
from bridge.realtime import stop_flag_on_signals
from bridge.zenoh_session import add_zenoh_args, flags_from_args, open_session
from sitl.mocap_emulator import MocapEmulator
from sitl.scenario import load_scenario

CAMERA_NOISE_KEYS = ("latency_s", "latency_jitter_s", "position_noise_m", "yaw_noise_rad", "tilt_noise_rad",
                     "dropout_probability")
MAX_OFFSET_M = 1e4        # the codec's own position bound
POLL_S = 0.05             # a simulator's source is waited on this long at a time (the stop flag's latency)


class StateRefused(ValueError):
    """A simulator's message that is not a usable state: `reason` is a fixed word to count it by."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


def check_geodetic(lat_deg: float, lon_deg: float, alt_m: float) -> None:
    """StateRefused("position_range") for a position off the globe or out of the air."""
    if abs(lat_deg) > 90.0 or abs(lon_deg) > 180.0 or not -1000.0 <= alt_m <= 20000.0:
        raise StateRefused("position_range")


def state_at(origin, lat_deg: float, lon_deg: float, alt_m: float, q_world) -> np.ndarray:
    """The sitl state layout (position W at 0:3, quaternion FLU->W at 6:10) of a geodetic position about the
    origin (checked with check_geodetic first) and an attitude; StateRefused("far_from_origin") beyond the codec's
    bound."""
    ned = frames.geodetic_to_ned(*origin, lat_deg, lon_deg, alt_m)
    if float(np.max(np.abs(ned))) > MAX_OFFSET_M:
        raise StateRefused("far_from_origin")
    x = np.zeros(13)
    x[0:3] = frames.ned_to_world(ned)
    x[6:10] = q_world
    return x


def add_camera_args(ap: argparse.ArgumentParser, origin_default=frames.LAB_ORIGIN) -> None:
    """The flags every simulator's mocap takes: the origin, the camera model, the keys, the run's limits."""
    ap.add_argument("--origin", type=cli.geodetic_origin, default=origin_default, metavar="LAT,LON,ALT",
                    help="the lab origin (the simulator's home): W's zero")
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


class StepClock:
    """Capture times of evenly spaced states from their bursty arrival times (a simulator's steps, or a stream of
    them: ardupilot-mocap's and px4-mocap's docstrings say why each needs it).

    Every `refresh` packets the step period T is the least-squares slope of arrival against packet number
    over the last `window` packets and c the lower envelope of arrival - k T there; between refreshes the
    stamp is c + k T, never later than the packet's own arrival."""

    WINDOW = 600   # packets (half a second at ArduPilot's 1200 Hz quad physics)
    REFRESH = 50

    def __init__(self, window: int = WINDOW, refresh: int = REFRESH):
        self.count = 0
        self.refresh = refresh
        self._k: deque[int] = deque(maxlen=window)
        self._a: deque[float] = deque(maxlen=window)
        self._fit: tuple[float, float] | None = None   # (c, T)

    def stamp(self, arrival: float) -> float:
        k = self.count
        self.count += 1
        self._k.append(k)
        self._a.append(arrival)
        if len(self._k) >= 20 and (self._fit is None or k % self.refresh == 0):
            ks, arr = np.array(self._k, dtype=float), np.array(self._a)
            period = float(np.polyfit(ks - ks[0], arr, 1)[0])
            if period > 0.0:
                self._fit = (float(np.min(arr - ks * period)), period)
        if self._fit is None:
            return arrival
        c, period = self._fit
        return min(arrival, c + k * period)


class StepLine:
    """The position at the newest step, as the least-squares line through the last `window` steps.

    ArduPilot's FDM position sits on a grid of about 1.1 cm (its Location: 1e-7 deg, cm), a 3 mm RMS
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


class SimMocap:
    """The camera model and the two publishers; `take` takes one message of the simulator.

    A simulator's program sets `name` and `source` (what it reads, for the start line) and gives `state` (a
    message's state, or StateRefused), `poll` (wait up to POLL_S for its messages and `take` each) and
    `close_source`; `run` loops until stopped."""

    name = "sim-mocap"
    source = "?"

    def __init__(self, args, clock: StepClock, line: StepLine):
        import zenoh

        self.args = args
        self.clock, self.line = clock, line
        mocap = dict(load_scenario(args.scenario).mocap)
        if args.rate_hz is not None:
            mocap["rate_hz"] = args.rate_hz
        if args.ideal:
            mocap.update({k: 0.0 for k in CAMERA_NOISE_KEYS})
        self.mocap = mocap
        self.camera = MocapEmulator(mocap, np.random.default_rng(args.seed), args.source_id)
        self.keys = VehicleKeys(args.vehicle_id, args.key_prefix)
        self.session = open_session(flags_from_args(args))
        self.pub = self.session.declare_publisher(
            self.keys.mocap_pose, express=True, priority=zenoh.Priority.REAL_TIME,
            congestion_control=zenoh.CongestionControl.DROP)
        self.pub_truth = self.session.declare_publisher(
            self.keys.truth_pose, express=True, congestion_control=zenoh.CongestionControl.DROP)
        self.counts = {"packets": 0, "published": 0, "truth": 0, "refused": {}}
        self._next_truth = 0.0
        self.t0 = time.time()

    def refuse(self, reason: str) -> None:
        self.counts["refused"][reason] = self.counts["refused"].get(reason, 0) + 1

    def take(self, t_rx: float, message) -> None:
        """One message that arrived at t_rx (CLOCK_REALTIME): its state (a StateRefused is counted by its reason
        and the message dropped), stamped by the step clock, its position smoothed by the step line, captured."""
        self.counts["packets"] += 1
        try:
            x = self.state(message)
        except StateRefused as e:
            self.refuse(e.reason)
            return
        t = self.clock.stamp(t_rx)
        x[0:3] = self.line.update(x[0:3])
        self.capture(t, x)

    def state(self, message) -> np.ndarray:
        raise NotImplementedError

    def poll(self) -> None:
        raise NotImplementedError

    def close_source(self) -> None:
        raise NotImplementedError

    def run(self) -> int:
        """Poll the simulator until a signal or --duration ends the run; then close both ends."""
        stop = stop_flag_on_signals()
        t_end = None if self.args.duration is None else time.monotonic() + self.args.duration
        print(f"{self.name}: {self.source} -> {self.keys.mocap_pose} at {self.mocap['rate_hz']:g} Hz", flush=True)
        while not stop.is_set() and (t_end is None or time.monotonic() < t_end):
            self.poll()
        self.close_source()
        self.close(self.name)
        return 0

    def capture(self, t_rt: float, x: np.ndarray) -> None:
        """The vehicle's state x at CLOCK_REALTIME t_rt: the truth when due, the camera's frames when due."""
        t = t_rt - self.t0    # the camera model runs on time since start; the wire carries realtime
        self.camera.capture(t, x)
        if self.args.truth_rate > 0 and t >= self._next_truth:
            self._next_truth = t + 1.0 / self.args.truth_rate
            self.pub_truth.put(pose_codec.encode(pose_codec.Pose(
                self.counts["truth"], t_rt, x[0:3], x[6:10], pose_codec.FRAME_WORLD_FLU,
                pose_codec.FLAG_TRUTH | pose_codec.FLAG_TRACKING_VALID, self.args.source_id, time.time_ns())))
            self.counts["truth"] += 1
        for pose in self.camera.due(t):
            stamped = dataclasses.replace(pose, capture_time_s=pose.capture_time_s + self.t0,
                                          publish_time_ns=time.time_ns())
            self.pub.put(pose_codec.encode(stamped))
            self.counts["published"] += 1

    def close(self, name: str) -> None:
        """Undeclare, close, write the report (--report) and say what was done."""
        self.pub.undeclare()
        self.pub_truth.undeclare()
        self.session.close()
        report = {"counts": self.counts, "dropped_by_camera_model": self.camera.dropped, "mocap": self.mocap}
        if self.args.report:
            with open(self.args.report, "w", encoding="utf-8") as f:
                json.dump(report, f, indent=2)
        print(f"{name}: stopped; {self.counts}", flush=True)
