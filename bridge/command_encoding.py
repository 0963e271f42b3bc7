"""The outer loop's command on MAVLink: normalized u as SET_ATTITUDE_TARGET, direct F/tau as actuator controls.

Normalized command u = (u_theta, u_phi, u_zdot, u_psidot) in [-1, 1]^4, (7)-(10):
    theta_d = theta_max u_theta, phi_d = phi_max u_phi, zdot_d = zdot_max u_zdot,
    psidot_d = psidot_max u_psidot,
with the vehicle's command scale (its QB_* parameters, or the profile's when the
vehicle has none, as ArduPilot has not). Then, as docs/ARCHITECTURE.md says for
ArduCopter in GUIDED_NOGPS (bridge.attitude_target.encode):
- the lean (phi_d, theta_d) is clamped to the vehicle's tilt limit by the
  sender, because ArduCopter does not apply ANGLE_MAX to this message;
- the yaw is absolute: this encoder integrates its own yaw target from
  psidot_d and sends it, with psidot_d as body-rate feed-forward;
- zdot_d becomes thrust on the vehicle's own climb-rate scale
  (WPNAV_SPEED_UP above 0.5, WPNAV_SPEED_DN below), saturating there.
A non-finite input raises instead of encoding: nothing non-finite is ever sent.

The arithmetic is one compiled kernel (encode_normalized, on a scale array
SCALE_* and a one-slot yaw state), which the batch loop calls as well:
NormalizedEncoder is the live process's face of it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bridge import actuator_target, attitude_target
from bridge.attitude_target import WIRE_SIZE, encode_fields
from bridge.frames import wrap_angle
from bridge.kernel import kernel

# encode_normalized's scale array: the command scale, then the sender's tilt clamp and the climb scale [m/s]
SCALE_PITCH, SCALE_ROLL, SCALE_CLIMB, SCALE_YAW_RATE, SCALE_TILT_MAX, SCALE_UP, SCALE_DOWN, SCALE_SIZE = range(8)


@dataclass(frozen=True)
class CommandScale:
    pitch_max_rad: float
    roll_max_rad: float
    climb_max_m_s: float
    yaw_rate_max_rad_s: float


class NonFiniteCommand(ValueError):
    pass


@kernel
def encode_normalized(scale, u, extra, dt, yaw_target, fields, sent):
    """u (+ extra: d_phi, d_theta, d_zdot, an identification's excitation) -> the wire fields; False (nothing
    written) when u is not finite. The lean is clamped to scale's tilt; the yaw target yaw_target[0] advances
    by psidot_d dt; sent = (phi, theta, zdot) asked of the vehicle, the climb limited to its scale."""
    for k in range(4):
        if not math.isfinite(u[k]):
            return False
    theta = scale[SCALE_PITCH] * u[0] + extra[1]
    phi = scale[SCALE_ROLL] * u[1] + extra[0]
    lean = math.sqrt(phi * phi + theta * theta)
    tilt = scale[SCALE_TILT_MAX]
    if lean > tilt:
        phi *= tilt / lean
        theta *= tilt / lean
    climb = scale[SCALE_CLIMB] * u[2] + extra[2]
    yaw_rate = scale[SCALE_YAW_RATE] * u[3]
    sent[0], sent[1] = phi, theta
    sent[2] = min(scale[SCALE_UP], max(-scale[SCALE_DOWN], climb))
    yaw_target[0] = wrap_angle(yaw_target[0] + yaw_rate * dt)
    encode_fields(phi, theta, yaw_target[0], yaw_rate, climb, scale[SCALE_UP], scale[SCALE_DOWN], fields)
    return True


@kernel
def encode_level_climb(scale, climb_m_s, yaw_target, fields, sent):
    """Level, yaw held, this climb rate (0: the failsafe setpoint; a take-off's climb on the ground)."""
    sent[0] = sent[1] = 0.0
    sent[2] = min(scale[SCALE_UP], max(-scale[SCALE_DOWN], climb_m_s))
    encode_fields(0.0, 0.0, yaw_target[0], 0.0, climb_m_s, scale[SCALE_UP], scale[SCALE_DOWN], fields)


def scale_array(scale: CommandScale, climb: attitude_target.ClimbScale, tilt_max_rad: float) -> np.ndarray:
    """encode_normalized's scale array (SCALE_*)."""
    return np.array([scale.pitch_max_rad, scale.roll_max_rad, scale.climb_max_m_s, scale.yaw_rate_max_rad_s,
                     tilt_max_rad, climb.up_m_s, climb.down_m_s])


class NormalizedEncoder:
    def __init__(self, scale: CommandScale, climb: attitude_target.ClimbScale, tilt_max_rad: float,
                 yaw0_rad: float = 0.0):
        self.scale = scale
        self.climb = climb
        self.tilt_max_rad = tilt_max_rad
        # The arrays the compiled encoders work on (outer_loop.cycle_step takes them as they are): the scale
        # (SCALE_*), the yaw target, the wire fields of the last command, what it asked (phi, theta, zdot).
        self.scale_array = scale_array(scale, climb, tilt_max_rad)
        self.yaw = np.array([wrap_angle(yaw0_rad)])
        self.fields = np.zeros(WIRE_SIZE)
        self.asked = np.zeros(3)
        self._extra = np.zeros(3)

    @property
    def yaw_target(self) -> float:
        return float(self.yaw[0])

    @property
    def sent(self) -> tuple[float, float, float]:
        """What was last asked of the vehicle: (phi, theta, zdot), the climb limited to its scale."""
        return float(self.asked[0]), float(self.asked[1]), float(self.asked[2])

    def reset_yaw(self, yaw_rad: float) -> None:
        self.yaw[0] = wrap_angle(yaw_rad)

    def encode(self, u, dt: float, extra=(0.0, 0.0, 0.0)) -> attitude_target.AttitudeTarget:
        """The SET_ATTITUDE_TARGET fields for u (+ extra: d_phi, d_theta, d_zdot), advancing the yaw target by
        dt; the lean clamped to the vehicle's tilt limit."""
        self._extra[:] = extra
        if not encode_normalized(self.scale_array, np.asarray(u, dtype=float), self._extra, dt, self.yaw,
                                 self.fields, self.asked):
            raise NonFiniteCommand(f"non-finite command {list(u)}")
        return attitude_target.AttitudeTarget.of_fields(0, self.fields)

    def climb_level(self, climb_m_s: float) -> attitude_target.AttitudeTarget:
        """Level, yaw held, this climb rate: what a take-off asks for before the vehicle has left the ground."""
        encode_level_climb(self.scale_array, climb_m_s, self.yaw, self.fields, self.asked)
        return attitude_target.AttitudeTarget.of_fields(0, self.fields)

    def level(self) -> attitude_target.AttitudeTarget:
        """Level, zero climb, yaw held: the failsafe setpoint."""
        return self.climb_level(0.0)


def encode_direct(values, scale: actuator_target.DirectScale) -> list[float]:
    """(F [N], tau FLU [N m]) -> the 8 controls of SET_ACTUATOR_CONTROL_TARGET group 0."""
    if not all(math.isfinite(float(v)) for v in values):
        raise NonFiniteCommand(f"non-finite command {list(values)}")
    return actuator_target.encode(float(values[0]), [float(v) for v in values[1:4]], scale)
