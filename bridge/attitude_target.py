"""SET_ATTITUDE_TARGET as ArduCopter reads it in GUIDED / GUIDED_NOGPS: both ends of the wire.

The outer loop encodes its normalized command u = (u_theta, u_phi, u_zdot,
u_psidot) here; the simulated vehicle decodes with the same rules ArduCopter
applies (read from ArduPilot's GCS_Mavlink / AP_ExternalControl source):
- the type mask must not set THROTTLE_IGNORE; body rates are all given
  (feed-forward) or all ignored - a partial rate-ignore is refused;
- the quaternion is the absolute attitude of FRD in NED (an identity turns
  the nose north); ATTITUDE_IGNORE drops it;
- thrust is a climb rate unless GUID_OPTIONS bit 3 makes it collective thrust:
  clamped to [0, 1], 0.5 holds altitude, above it (t - 0.5) * 2 * WPNAV_SPEED_UP,
  below it -(0.5 - t) * 2 * WPNAV_SPEED_DN; as thrust it is clamped to [-1, 1].
Speeds here are m/s (ArduPilot's parameters are cm/s: divide by 100 on reading).
Attitude in and out is in W/FLU; frames are converted by bridge.frames only.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bridge import frames

BODY_ROLL_RATE_IGNORE = 1
BODY_PITCH_RATE_IGNORE = 2
BODY_YAW_RATE_IGNORE = 4
THRUST_BODY_SET = 32
THROTTLE_IGNORE = 64
ATTITUDE_IGNORE = 128
RATES_IGNORE = BODY_ROLL_RATE_IGNORE | BODY_PITCH_RATE_IGNORE | BODY_YAW_RATE_IGNORE
QUATERNION_NORM_TOLERANCE = 1e-3


@dataclass(frozen=True)
class ClimbScale:
    """WPNAV_SPEED_UP / WPNAV_SPEED_DN of the vehicle, in m/s."""

    up_m_s: float
    down_m_s: float


def thrust_to_climb_rate(thrust: float, scale: ClimbScale) -> float:
    """ArduCopter's reading of the thrust field as a climb rate [m/s] (up positive)."""
    t = min(1.0, max(0.0, thrust))
    if t == 0.5:
        return 0.0
    if t > 0.5:
        return (t - 0.5) * 2.0 * scale.up_m_s
    return -(0.5 - t) * 2.0 * scale.down_m_s


def climb_rate_to_thrust(zdot_m_s: float, scale: ClimbScale) -> float:
    """Inverse of thrust_to_climb_rate, saturating at the vehicle's climb limits."""
    if zdot_m_s >= 0.0:
        return 0.5 + min(1.0, zdot_m_s / scale.up_m_s) * 0.5
    return 0.5 - min(1.0, -zdot_m_s / scale.down_m_s) * 0.5


@dataclass(frozen=True)
class AttitudeTarget:
    """The fields of SET_ATTITUDE_TARGET, as on the wire (NED/FRD)."""

    type_mask: int
    q: tuple[float, float, float, float]           # w, x, y, z of FRD in NED
    body_rates_frd: tuple[float, float, float]     # rad/s
    thrust: float


@dataclass(frozen=True)
class DecodedTarget:
    """What the vehicle flies, in W/FLU: attitude (or None), rate feed-forward (or None), climb or thrust."""

    euler_w: tuple[float, float, float] | None     # phi, theta, psi (psi absolute)
    body_rates_flu: tuple[float, float, float] | None
    climb_rate_m_s: float | None                   # None when thrust is collective thrust
    thrust: float | None                           # collective thrust in [-1, 1], or None


class RejectedTarget(ValueError):
    """A target ArduCopter would ignore; the vehicle levels and holds altitude instead."""


def decode(msg: AttitudeTarget, climb: ClimbScale, thrust_is_thrust: bool = False) -> DecodedTarget:
    mask = msg.type_mask
    if mask & THROTTLE_IGNORE:
        raise RejectedTarget("THROTTLE_IGNORE set: the thrust field is required")
    values = (*msg.q, *msg.body_rates_frd, msg.thrust)
    if not all(math.isfinite(v) for v in values):
        raise RejectedTarget("non-finite field")
    rate_bits = mask & RATES_IGNORE
    if rate_bits not in (0, RATES_IGNORE):
        raise RejectedTarget(f"partial body-rate ignore (type_mask {mask}) is not supported")
    euler = None
    if not mask & ATTITUDE_IGNORE:
        q = np.array(msg.q, dtype=float)
        norm = float(np.linalg.norm(q))
        if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
            raise RejectedTarget(f"quaternion norm {norm:.6f} is not 1")
        euler = frames.euler_from_quat(frames.quat_ned_to_world(q / norm))
    rates = None
    if rate_bits == 0:
        rates = tuple(float(v) for v in frames.frd_to_flu(np.array(msg.body_rates_frd)))
    if euler is None and rates is None:
        raise RejectedTarget("neither attitude nor body rates given")
    if thrust_is_thrust:
        return DecodedTarget(euler, rates, None, min(1.0, max(-1.0, msg.thrust)))
    return DecodedTarget(euler, rates, thrust_to_climb_rate(msg.thrust, climb), None)


def encode(roll_w: float, pitch_w: float, yaw_w: float, yaw_rate_w: float, climb_rate_m_s: float,
           climb: ClimbScale) -> AttitudeTarget:
    """An absolute attitude (W, yaw included) with the yaw rate as body-rate feed-forward.

    The feed-forward body rates are omega = W(eta) (0, 0, yaw_rate): the rates of
    a vehicle holding roll and pitch while turning at yaw_rate.
    """
    q = frames.quat_ned_of_euler_world(roll_w, pitch_w, yaw_w)
    sphi, cphi = math.sin(roll_w), math.cos(roll_w)
    sth, cth = math.sin(pitch_w), math.cos(pitch_w)
    rates = frames.frd_of_flu(-sth * yaw_rate_w, sphi * cth * yaw_rate_w, cphi * cth * yaw_rate_w)
    return AttitudeTarget(0, q, rates, climb_rate_to_thrust(climb_rate_m_s, climb))
