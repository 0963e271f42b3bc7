"""A motion-capture stream's frames -> the pose messages `sitl` publishes (pure: no sockets, no clock).

The bridge program (bridge.lab.mocap_bridge) hands each frame the client library
decoded to `MocapConverter.pose_of`, with the CLOCK_REALTIME instant it
arrived; out comes a bridge.pose_codec.Pose in W/FLU or None (counted by
reason). What comes from the stream:

- sequence = the system's frame number (gaps show drops, as from `sitl`);
- capture time = arrival - (transmit stamp - mid-exposure stamp) / clock rate:
  NatNet 3+ stamps each frame on the server's high-resolution clock at
  mid-exposure and at transmit, so the server's own latency (exposure,
  solving, queueing) is removed; the network hop from the server is not
  (sub-millisecond on a wired lab network). The clock rate is read off the
  stream itself: stamp ticks per second of the frame timestamp, between the
  first frame and the newest (NatNet's server description carries it too,
  but the client library does not decode that field); `clock_hz` fixes it;
- the pose: the named rigid body's position and quaternion, converted from
  the system's axes (y-up or z-up) by bridge.frames, the one place that does.

Refused, each counted by reason: a frame without the body, untracked,
non-finite, before the clock rate is known, older than the newest one
(never rewound: except that a frame counter more than RESTART_FRAMES behind
the newest is the server restarting its count, taken up as a new stream, so
no one frame far ahead can lock the real stream out), stamps that put the
server's latency outside [0, MAX_LATENCY_S], a position beyond the pose
codec's range, or a quaternion far from unit length.

`StreamWatch` turns arrival times into the stream's state (ok / stale / lost)
for the status key: publication stops by itself when frames stop, and the
status says why.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from bridge import frames
from bridge.pose_codec import FLAG_TRACKING_VALID, FRAME_WORLD_FLU, Pose


@dataclass(frozen=True)
class BodyFrame:
    """What the converter needs of one frame (the bridge fills it from the client library's DataFrame)."""

    frame_number: int
    timestamp_s: float            # the server's frame time [s]
    stamp_mid_exposure: int       # high-resolution clock ticks
    stamp_transmit: int
    body_id: int
    position: tuple               # mocap axes [m]
    quaternion_xyzw: tuple
    tracked: bool


REFUSALS = ("body_missing", "untracked", "non_finite", "clock_unknown", "stale_order", "bad_stamps",
            "out_of_range", "bad_quaternion")
RESTART_FRAMES = 1000     # a frame counter this far behind the newest: the server restarted its count
MAX_LATENCY_S = 1.0       # the server's own latency (transmit - mid-exposure) beyond this: the stamps are wrong
MAX_POSITION_M = 1e4      # as bridge.pose_codec refuses


@dataclass
class MocapConverter:
    axes: str
    source_id: int = 0
    clock_hz: float | None = None       # None: measured from the stream
    counts: dict = field(default_factory=lambda: {k: 0 for k in ("converted", "restarts") + REFUSALS})
    measured_hz: float | None = None    # the stamp clock rate read off the stream so far
    _first: tuple | None = None         # (stamp ticks, timestamp s) of the first frame
    _last_frame: int = -1

    def __post_init__(self):
        if self.axes not in frames.MOCAP_AXES:
            raise ValueError(f"mocap axes {self.axes!r}: not one of {frames.MOCAP_AXES}")

    def clock_rate(self, f: BodyFrame) -> float | None:
        if self.clock_hz is not None:
            return self.clock_hz
        if self._first is None:
            self._first = (f.stamp_mid_exposure, f.timestamp_s)
            return None
        dt = f.timestamp_s - self._first[1]
        if dt <= 0.0:
            return self.measured_hz
        self.measured_hz = (f.stamp_mid_exposure - self._first[0]) / dt
        return self.measured_hz

    def pose_of(self, f: BodyFrame | None, received_realtime_s: float) -> Pose | None:
        if f is None:
            self.counts["body_missing"] += 1
            return None
        rate = self.clock_rate(f)
        if not f.tracked:
            self.counts["untracked"] += 1
            return None
        if not (np.all(np.isfinite(f.position)) and np.all(np.isfinite(f.quaternion_xyzw))
                and math.isfinite(f.timestamp_s)):
            self.counts["non_finite"] += 1
            return None
        if rate is None or not rate > 0:
            self.counts["clock_unknown"] += 1
            return None
        if f.frame_number <= self._last_frame:
            if self._last_frame - f.frame_number <= RESTART_FRAMES:   # a late duplicate or reordered frame
                self.counts["stale_order"] += 1
                return None
            self.counts["restarts"] += 1
        latency_s = (f.stamp_transmit - f.stamp_mid_exposure) / rate
        if not 0.0 <= latency_s <= MAX_LATENCY_S:
            self.counts["bad_stamps"] += 1
            return None
        if max(abs(float(v)) for v in f.position) > MAX_POSITION_M:
            self.counts["out_of_range"] += 1
            return None
        # A rigid body's orientation is a unit quaternion; one far from it is a corrupt frame (and, far
        # enough, overflows the conversion).
        if not 0.9 < math.hypot(*f.quaternion_xyzw) < 1.1:
            self.counts["bad_quaternion"] += 1
            return None
        p, q = frames.mocap_to_world(self.axes, f.position, f.quaternion_xyzw)
        norm = float(np.linalg.norm(q))
        self._last_frame = f.frame_number
        self.counts["converted"] += 1
        return Pose(f.frame_number & 0xFFFFFFFF, received_realtime_s - latency_s, p, q / norm,
                    FRAME_WORLD_FLU, FLAG_TRACKING_VALID, self.source_id)


OK, STALE, LOST, WAITING = "ok", "stale", "lost", "waiting"


@dataclass
class StreamWatch:
    """ok while frames keep coming; stale after `stale_s` without one; lost after `lost_s`."""

    stale_s: float
    lost_s: float
    last_s: float | None = None

    def frame(self, now_s: float) -> None:
        self.last_s = now_s

    def state(self, now_s: float) -> str:
        if self.last_s is None:
            return WAITING
        age = now_s - self.last_s
        return OK if age <= self.stale_s else STALE if age <= self.lost_s else LOST
