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

Both ends are compiled kernels on flat arrays (encode_fields, decode_fields),
so the batch loop (tools.flights.batch_flight) flies the same bytes' worth of command
as the live pair: the 8 wire fields (WIRE: q w x y z, body rates FRD, thrust)
rounded to float32 as MAVLink carries them (to_wire_float32), decoded into
a target array (TARGET_*). The dataclasses below are the Python face of the
same arrays for the processes and the tests.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from bridge import frames
from bridge.kernel import kernel

BODY_ROLL_RATE_IGNORE = 1
BODY_PITCH_RATE_IGNORE = 2
BODY_YAW_RATE_IGNORE = 4
THRUST_BODY_SET = 32
THROTTLE_IGNORE = 64
ATTITUDE_IGNORE = 128
RATES_IGNORE = BODY_ROLL_RATE_IGNORE | BODY_PITCH_RATE_IGNORE | BODY_YAW_RATE_IGNORE
QUATERNION_NORM_TOLERANCE = 1e-3

# The wire fields, as SET_ATTITUDE_TARGET carries them (float32 each): q (w, x, y, z) of FRD in NED,
# body rates FRD [rad/s], thrust.
WIRE_Q, WIRE_RATES, WIRE_THRUST, WIRE_SIZE = 0, 4, 7, 8
# A decoded target (W/FLU): flags (TARGET_HAS_*), euler (phi, theta, psi absolute), body rates FLU, and the
# thrust field's meaning: a climb rate [m/s], or (TARGET_HAS_THRUST) collective thrust in [-1, 1].
TARGET_FLAGS, TARGET_EULER, TARGET_RATES, TARGET_CLIMB_OR_THRUST, TARGET_SIZE = 0, 1, 4, 7, 8
TARGET_HAS_ATTITUDE, TARGET_HAS_RATES, TARGET_HAS_THRUST = 1, 2, 4
# decode_fields' verdicts
ACCEPTED, REJECT_THROTTLE_IGNORE, REJECT_NON_FINITE, REJECT_PARTIAL_RATES, REJECT_QUATERNION_NORM, \
    REJECT_NOTHING_GIVEN = range(6)


@dataclass(frozen=True)
class ClimbScale:
    """WPNAV_SPEED_UP / WPNAV_SPEED_DN of the vehicle, in m/s."""

    up_m_s: float
    down_m_s: float


@kernel
def thrust_to_climb_rate(thrust: float, up_m_s: float, down_m_s: float) -> float:
    """ArduCopter's reading of the thrust field as a climb rate [m/s] (up positive)."""
    t = min(1.0, max(0.0, thrust))
    if t == 0.5:
        return 0.0
    if t > 0.5:
        return (t - 0.5) * 2.0 * up_m_s
    return -(0.5 - t) * 2.0 * down_m_s


@kernel
def climb_rate_to_thrust(zdot_m_s: float, up_m_s: float, down_m_s: float) -> float:
    """Inverse of thrust_to_climb_rate, saturating at the vehicle's climb limits."""
    if zdot_m_s >= 0.0:
        return 0.5 + min(1.0, zdot_m_s / up_m_s) * 0.5
    return 0.5 - min(1.0, -zdot_m_s / down_m_s) * 0.5


@kernel
def encode_fields(roll_w, pitch_w, yaw_w, yaw_rate_w, climb_rate_m_s, up_m_s, down_m_s, fields):
    """An absolute attitude (W, yaw included) with the yaw rate as body-rate feed-forward, into the wire fields.

    The feed-forward body rates are omega = W(eta) (0, 0, yaw_rate): the rates of
    a vehicle holding roll and pitch while turning at yaw_rate.
    """
    q = frames.quat_ned_of_euler_world(roll_w, pitch_w, yaw_w)
    for k in range(4):
        fields[WIRE_Q + k] = q[k]
    w = frames.body_rates_of_yaw_rate(roll_w, pitch_w, yaw_rate_w)
    rates = frames.frd_of_flu(w[0], w[1], w[2])
    for k in range(3):
        fields[WIRE_RATES + k] = rates[k]
    fields[WIRE_THRUST] = climb_rate_to_thrust(climb_rate_m_s, up_m_s, down_m_s)


@kernel
def to_wire_float32(fields):
    """Each field as MAVLink carries it (float32), in place: what the receiving end reads."""
    for k in range(fields.shape[0]):
        fields[k] = np.float32(fields[k])


@kernel
def read_wire_attitude(fields, out, at):
    """The wire's quaternion (FRD in NED) as Euler angles in W -> out[at:at + 3]; False (nothing written) when
    it is further from unit norm than QUATERNION_NORM_TOLERANCE. Both autopilots' readings take it so."""
    w, x, y, z = fields[WIRE_Q], fields[WIRE_Q + 1], fields[WIRE_Q + 2], fields[WIRE_Q + 3]
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
        return False
    e = frames.euler_world_of_quat_ned(w / norm, x / norm, y / norm, z / norm)
    for k in range(3):
        out[at + k] = e[k]
    return True


@kernel
def decode_fields(type_mask, fields, up_m_s, down_m_s, thrust_is_thrust, target):
    """ArduCopter's reading of the wire fields into target (TARGET_*); returns ACCEPTED or why not."""
    if type_mask & THROTTLE_IGNORE:
        return REJECT_THROTTLE_IGNORE
    for k in range(WIRE_SIZE):
        if not math.isfinite(fields[k]):
            return REJECT_NON_FINITE
    rate_bits = type_mask & RATES_IGNORE
    if rate_bits != 0 and rate_bits != RATES_IGNORE:
        return REJECT_PARTIAL_RATES
    flags = 0
    if not type_mask & ATTITUDE_IGNORE:
        if not read_wire_attitude(fields, target, TARGET_EULER):
            return REJECT_QUATERNION_NORM
        flags |= TARGET_HAS_ATTITUDE
    if rate_bits == 0:
        r = frames.frd_of_flu(fields[WIRE_RATES], fields[WIRE_RATES + 1], fields[WIRE_RATES + 2])  # its own inverse
        for k in range(3):
            target[TARGET_RATES + k] = r[k]
        flags |= TARGET_HAS_RATES
    if flags == 0:
        return REJECT_NOTHING_GIVEN
    if thrust_is_thrust:
        target[TARGET_CLIMB_OR_THRUST] = min(1.0, max(-1.0, fields[WIRE_THRUST]))
        flags |= TARGET_HAS_THRUST
    else:
        target[TARGET_CLIMB_OR_THRUST] = thrust_to_climb_rate(fields[WIRE_THRUST], up_m_s, down_m_s)
    target[TARGET_FLAGS] = flags
    return ACCEPTED


@dataclass(frozen=True)
class AttitudeTarget:
    """The fields of SET_ATTITUDE_TARGET, as on the wire (NED/FRD)."""

    type_mask: int
    q: tuple[float, float, float, float]           # w, x, y, z of FRD in NED
    body_rates_frd: tuple[float, float, float]     # rad/s
    thrust: float

    def fields(self) -> np.ndarray:
        """The wire fields (WIRE_*)."""
        return np.array([*self.q, *self.body_rates_frd, self.thrust], dtype=float)

    @staticmethod
    def of_fields(type_mask: int, fields: np.ndarray) -> "AttitudeTarget":
        f = [float(v) for v in fields]
        return AttitudeTarget(type_mask, (f[0], f[1], f[2], f[3]), (f[4], f[5], f[6]), f[7])


@dataclass(frozen=True)
class DecodedTarget:
    """What the vehicle flies, in W/FLU: attitude (or None), rate feed-forward (or None), climb or thrust."""

    euler_w: tuple[float, float, float] | None     # phi, theta, psi (psi absolute)
    body_rates_flu: tuple[float, float, float] | None
    climb_rate_m_s: float | None                   # None when thrust is collective thrust
    thrust: float | None                           # collective thrust in [-1, 1], or None
    # the array decode_fields wrote, when decoded from the wire: the translator reads it as it is
    array: np.ndarray | None = field(default=None, compare=False, repr=False)

    def packed(self) -> np.ndarray:
        """The target array (TARGET_*) the compiled guided translator reads."""
        if self.array is not None:
            return self.array
        a = np.zeros(TARGET_SIZE)
        flags = 0
        if self.euler_w is not None:
            a[TARGET_EULER:TARGET_EULER + 3] = self.euler_w
            flags |= TARGET_HAS_ATTITUDE
        if self.body_rates_flu is not None:
            a[TARGET_RATES:TARGET_RATES + 3] = self.body_rates_flu
            flags |= TARGET_HAS_RATES
        if self.thrust is not None:
            a[TARGET_CLIMB_OR_THRUST] = self.thrust
            flags |= TARGET_HAS_THRUST
        else:
            a[TARGET_CLIMB_OR_THRUST] = self.climb_rate_m_s
        a[TARGET_FLAGS] = flags
        return a

    @staticmethod
    def of_packed(a: np.ndarray) -> "DecodedTarget":
        flags = int(a[TARGET_FLAGS])
        euler = tuple(float(v) for v in a[TARGET_EULER:TARGET_EULER + 3]) if flags & TARGET_HAS_ATTITUDE else None
        rates = tuple(float(v) for v in a[TARGET_RATES:TARGET_RATES + 3]) if flags & TARGET_HAS_RATES else None
        value = float(a[TARGET_CLIMB_OR_THRUST])
        if flags & TARGET_HAS_THRUST:
            return DecodedTarget(euler, rates, None, value, a)
        return DecodedTarget(euler, rates, value, None, a)


class RejectedTarget(ValueError):
    """A target ArduCopter would ignore; the vehicle levels and holds altitude instead."""


_REASONS = {
    REJECT_THROTTLE_IGNORE: "THROTTLE_IGNORE set: the thrust field is required",
    REJECT_NON_FINITE: "non-finite field",
    REJECT_NOTHING_GIVEN: "neither attitude nor body rates given",
}


def decode(msg: AttitudeTarget, climb: ClimbScale, thrust_is_thrust: bool = False) -> DecodedTarget:
    target = np.zeros(TARGET_SIZE)
    fields = msg.fields()
    verdict = decode_fields(int(msg.type_mask), fields, climb.up_m_s, climb.down_m_s, thrust_is_thrust, target)
    if verdict == REJECT_PARTIAL_RATES:
        raise RejectedTarget(f"partial body-rate ignore (type_mask {msg.type_mask}) is not supported")
    if verdict == REJECT_QUATERNION_NORM:
        raise RejectedTarget(f"quaternion norm {float(np.linalg.norm(fields[0:4])):.6f} is not 1")
    if verdict != ACCEPTED:
        raise RejectedTarget(_REASONS[verdict])
    return DecodedTarget.of_packed(target)


def encode(roll_w: float, pitch_w: float, yaw_w: float, yaw_rate_w: float, climb_rate_m_s: float,
           climb: ClimbScale) -> AttitudeTarget:
    """An absolute attitude (W, yaw included) with the yaw rate as body-rate feed-forward (encode_fields)."""
    fields = np.empty(WIRE_SIZE)
    encode_fields(roll_w, pitch_w, yaw_w, yaw_rate_w, climb_rate_m_s, climb.up_m_s, climb.down_m_s, fields)
    return AttitudeTarget.of_fields(0, fields)
