"""The pose as an autopilot's external navigation source (pure): MAVLink message fields, a reset counter,
and the ArduPilot parameters an external-navigation (motion capture) set-up needs.

Messages (common.xml), both in NED with an FRD body (converted by bridge.frames):
- VISION_POSITION_ESTIMATE (102): usec, x, y, z, roll, pitch, yaw, covariance
  (upper triangle of the 6x6 pose covariance; NaN first entry = unknown),
  reset_counter (incremented whenever the estimate jumps or restarts);
- ATT_POS_MOCAP (138): time_usec, q (w, x, y, z), x, y, z, covariance.
The timestamp is the pose's capture time (CLOCK_REALTIME, microseconds):
ArduPilot relates it to its own clock (its jitter correction over TIMESYNC), so
the latency the mocap system removed is not counted twice.

ArduPilot's external navigation needs the EKF3 sources set to ExternalNAV (6)
and the vision odometry driver set to MAVLink (the whole parameter table is the
run-book's, bridge.lab.runbook). Without GPS the EKF also needs an origin: OriginSetter.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bridge import frames
from bridge.pose_codec import Pose

VISION_POSITION_ESTIMATE, ATT_POS_MOCAP = "vision_position_estimate", "att_pos_mocap"
MESSAGES = (VISION_POSITION_ESTIMATE, ATT_POS_MOCAP)

ORIGIN_RETRY_S = 1.0   # the EKF accepts an origin only once it runs: ask again until it echoes one


class OriginSetter:
    """SET_GPS_GLOBAL_ORIGIN once the EKF takes it, confirmed by its GPS_GLOBAL_ORIGIN echo.

    Without GPS nothing else gives the EKF an origin, and with none ArduCopter has no home: the
    fence cannot arm and LAND has no location. ArduPilot accepts the first origin only (later ones
    fail silently) and answers with GPS_GLOBAL_ORIGIN, also to REQUEST_MESSAGE. Pure: the caller
    gives the time, sends what `due` says, and hands every echo to `on_echo`."""

    PENDING, CONFIRMED, MISMATCH = "pending", "confirmed", "mismatch"

    def __init__(self, lat_deg: float, lon_deg: float, alt_m: float):
        self.lat_e7 = int(round(lat_deg * 1e7))
        self.lon_e7 = int(round(lon_deg * 1e7))
        self.alt_mm = int(round(alt_m * 1000.0))
        self.state = self.PENDING
        self.sent = 0
        self.echo: tuple[int, int, int] | None = None
        self._next = 0.0

    def due(self, now: float) -> bool:
        if self.state != self.PENDING or now < self._next:
            return False
        self._next = now + ORIGIN_RETRY_S
        self.sent += 1
        return True

    def on_echo(self, lat_e7: int, lon_e7: int, alt_mm: int) -> str:
        """The vehicle's origin: ours (to 1e-7 deg and 1 cm: ArduPilot keeps it in cm) or another's."""
        self.echo = (int(lat_e7), int(lon_e7), int(alt_mm))
        ours = abs(lat_e7 - self.lat_e7) <= 1 and abs(lon_e7 - self.lon_e7) <= 1 and abs(alt_mm - self.alt_mm) <= 10
        self.state = self.CONFIRMED if ours else self.MISMATCH
        return self.state


def covariance(position_sigma_m: float | None, attitude_sigma_rad: float | None) -> list[float]:
    """21 floats; NaN first entry when unknown (as the message definition asks)."""
    cov = [0.0] * 21
    if position_sigma_m is None or attitude_sigma_rad is None:
        cov[0] = math.nan
        return cov
    diag = [position_sigma_m ** 2] * 3 + [attitude_sigma_rad ** 2] * 3
    k = 0
    for row in range(6):            # upper triangle, row by row: the diagonal entry opens each row
        cov[k] = diag[row]
        k += 6 - row
    return cov


@dataclass
class ResetCounter:
    """Counts estimate resets: the stream coming back after `gap_s`, or a position jump beyond `jump_m`."""

    gap_s: float = 0.5
    jump_m: float = 0.5
    count: int = 0
    _last: tuple | None = None      # (capture time, position)

    def update(self, pose: Pose) -> int:
        if self._last is not None:
            t, p = self._last
            if pose.capture_time_s - t > self.gap_s or float(np.linalg.norm(pose.position - p)) > self.jump_m:
                self.count = (self.count + 1) % 256
        self._last = (pose.capture_time_s, np.asarray(pose.position, dtype=float))
        return self.count


def message_fields(pose: Pose, kind: str, cov: list[float], reset_counter: int) -> dict:
    """The keyword arguments of pymavlink's <kind>_send for a W/FLU pose."""
    usec = int(round(pose.capture_time_s * 1e6))
    x, y, z = (float(v) for v in frames.world_to_ned(pose.position))
    if kind == VISION_POSITION_ESTIMATE:
        phi, theta, psi = frames.euler_from_quat(pose.quaternion)
        roll, pitch, yaw = frames.euler_world_to_ned(phi, theta, psi)
        return {"usec": usec, "x": x, "y": y, "z": z, "roll": roll, "pitch": pitch, "yaw": yaw,
                "covariance": cov, "reset_counter": reset_counter}
    if kind == ATT_POS_MOCAP:
        q = [float(v) for v in frames.quat_world_to_ned(pose.quaternion)]
        return {"time_usec": usec, "q": q, "x": x, "y": y, "z": z, "covariance": cov}
    raise ValueError(f"external navigation message {kind!r}: not one of {MESSAGES}")


def pose_of_message(msg) -> tuple[float, np.ndarray, float]:
    """(capture time [s], position in W, yaw in W) of a received VISION_POSITION_ESTIMATE or ATT_POS_MOCAP:
    the receiving side's inverse (sitl compares it with its truth)."""
    kind = msg.get_type()
    p = frames.ned_to_world(np.array([msg.x, msg.y, msg.z], dtype=float))
    if kind == "VISION_POSITION_ESTIMATE":
        _, _, yaw = frames.euler_ned_to_world(msg.roll, msg.pitch, msg.yaw)
        return msg.usec / 1e6, p, yaw
    if kind == "ATT_POS_MOCAP":
        q = frames.quat_ned_to_world(np.array(msg.q, dtype=float))
        return msg.time_usec / 1e6, p, frames.euler_from_quat(q)[2]
    raise ValueError(f"not an external navigation message: {kind}")
