"""SET_ATTITUDE_TARGET as PX4 reads it in OFFBOARD: both ends of the wire.

PX4's reading (its mavlink receiver, handle_message_set_attitude_target, at
release/1.14), against ArduCopter's (bridge.attitude_target):
- the quaternion is the absolute attitude of FRD in NED, unless
  ATTITUDE_IGNORE;
- body rates are flown as a rate setpoint of their own whenever the roll and
  the pitch rate are both given, beside the attitude setpoint: a sender that
  flies attitude sets ROLL_RATE_IGNORE and PITCH_RATE_IGNORE
  (PX4_TYPE_MASK). The yaw rate, unless YAW_RATE_IGNORE, is the attitude
  setpoint's yaw feed-forward (yaw_sp_move_rate: the yaw's rate about NED's
  down axis, rad/s);
- thrust is collective thrust, 0 to 1 on the vehicle's own throttle scale
  (MPC_THR_HOVER is where it hovers); PX4 closes no climb loop in this mode.

So the outer loop closes the climb loop itself: the laws ask for a climb rate
zdot_d ((7)-(10)), and px4_thrust turns it into thrust through the first-order
climb the laws were designed on (docs/MODEL.md, the embedded controller's
(5)): a vertical acceleration (zdot_d - zdot) / tau_climb, as thrust relative
to hover, divided by the tilt's cosine.

Attitude in and out is in W/FLU; frames are converted by bridge.frames only.
Both ends are compiled kernels on the same flat wire arrays as ArduCopter's
(WIRE_*, float32 on the wire), so the batch loop flies them as the live pair does.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from bridge import frames
from bridge.attitude_target import (ATTITUDE_IGNORE, BODY_PITCH_RATE_IGNORE, BODY_ROLL_RATE_IGNORE,
                                    BODY_YAW_RATE_IGNORE, THROTTLE_IGNORE, THRUST_BODY_SET, WIRE_Q, WIRE_RATES,
                                    WIRE_SIZE, WIRE_THRUST, read_wire_attitude)
from bridge.kernel import kernel

# What this encoder sends: attitude and thrust, the yaw rate as feed-forward, no rate setpoint of its own
PX4_TYPE_MASK = BODY_ROLL_RATE_IGNORE | BODY_PITCH_RATE_IGNORE

# decode_px4's target: euler (phi, theta, psi) in W, the yaw feed-forward [rad/s] in W (NaN: none), thrust [0, 1]
PX4_EULER, PX4_YAW_RATE, PX4_THRUST, PX4_TARGET_SIZE = 0, 3, 4, 5
# decode_px4's verdicts: flown as attitude; or not flown as one (PX4 would take it otherwise, or not at all)
PX4_ATTITUDE, PX4_NOT_ATTITUDE, PX4_NON_FINITE, PX4_QUATERNION_NORM = range(4)


@dataclass(frozen=True)
class ThrustClimb:
    """The climb loop the sender closes on collective thrust: the vehicle's hover thrust (MPC_THR_HOVER, 0..1),
    the loop's time constant [s] (the embedded climb loop's tau of (5), which the laws were designed on), g."""

    hover_thrust: float
    tau_climb_s: float
    gravity_m_s2: float


@kernel
def px4_thrust(climb_m_s, zdot_m_s, roll_w, pitch_w, hover_thrust, tau_climb_s, gravity_m_s2, tilt_max_rad):
    """Collective thrust in [0, 1] that climbs at climb_m_s, from the vertical speed zdot_m_s (W, up positive):
    hover_thrust (1 + (climb - zdot) / (tau g)), over the tilt's cosine (floored at the tilt limit's)."""
    accel = (climb_m_s - zdot_m_s) / tau_climb_s
    tilt_cos = max(math.cos(roll_w) * math.cos(pitch_w), math.cos(tilt_max_rad))
    thrust = hover_thrust * (1.0 + accel / gravity_m_s2) / tilt_cos
    return min(1.0, max(0.0, thrust))


@kernel
def encode_px4_fields(roll_w, pitch_w, yaw_w, yaw_rate_w, thrust, fields):
    """An absolute attitude (W), the yaw rate (W) as its feed-forward and the collective thrust, into the wire
    fields PX4 reads with PX4_TYPE_MASK."""
    q = frames.quat_ned_of_euler_world(roll_w, pitch_w, yaw_w)
    for k in range(4):
        fields[WIRE_Q + k] = q[k]
    fields[WIRE_RATES] = fields[WIRE_RATES + 1] = 0.0
    fields[WIRE_RATES + 2] = -yaw_rate_w   # NED's yaw turns about the down axis
    fields[WIRE_THRUST] = thrust


@kernel
def decode_px4(type_mask, fields, target):
    """PX4's reading of the wire fields in OFFBOARD, as far as an attitude setpoint goes, into target
    (PX4_*); returns PX4_ATTITUDE, or why PX4 would not fly it as one: PX4_NOT_ATTITUDE (no attitude, a rate
    setpoint beside it, thrust ignored or given as a body vector), PX4_NON_FINITE, PX4_QUATERNION_NORM."""
    if type_mask & ATTITUDE_IGNORE or type_mask & THROTTLE_IGNORE or type_mask & THRUST_BODY_SET:
        return PX4_NOT_ATTITUDE
    if not (type_mask & BODY_ROLL_RATE_IGNORE or type_mask & BODY_PITCH_RATE_IGNORE):
        return PX4_NOT_ATTITUDE   # PX4 would fly the body rates as a setpoint of their own
    for k in range(WIRE_SIZE):
        if not math.isfinite(fields[k]):
            return PX4_NON_FINITE
    if not read_wire_attitude(fields, target, PX4_EULER):
        return PX4_QUATERNION_NORM
    target[PX4_YAW_RATE] = math.nan if type_mask & BODY_YAW_RATE_IGNORE else -fields[WIRE_RATES + 2]
    target[PX4_THRUST] = min(1.0, max(0.0, fields[WIRE_THRUST]))
    return PX4_ATTITUDE
