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
For PX4 in OFFBOARD (bridge.px4_attitude_target) the same arithmetic up to the
climb, then the sender closes the climb loop: zdot_d, limited to the climb
scale, becomes collective thrust on the vehicle's hover thrust from the
estimate's vertical speed (px4_thrust), and the wire carries PX4's type mask.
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
from bridge.px4_attitude_target import PX4_TYPE_MASK, ThrustClimb, encode_px4_fields, px4_thrust

# encode_normalized's scale array: the command scale, then the sender's tilt clamp and the climb scale [m/s];
# then whether the sender closes the climb loop on collective thrust (1: PX4) and that loop's figures.
SCALE_PITCH, SCALE_ROLL, SCALE_CLIMB, SCALE_YAW_RATE, SCALE_TILT_MAX, SCALE_UP, SCALE_DOWN, SCALE_THRUST_CLIMB, \
    SCALE_HOVER_THRUST, SCALE_TAU_CLIMB, SCALE_GRAVITY, SCALE_SIZE = range(12)


@dataclass(frozen=True)
class CommandScale:
    pitch_max_rad: float
    roll_max_rad: float
    climb_max_m_s: float
    yaw_rate_max_rad_s: float


class NonFiniteCommand(ValueError):
    pass


@kernel
def _write_fields(scale, phi, theta, yaw, yaw_rate, climb, climb_sent, zdot, fields):
    """The wire fields in the vehicle's dialect: ArduCopter's climb rate as thrust (saturating on its scale), or
    PX4's collective thrust closing the climb loop on the estimate's zdot [m/s] (the climb limited to the scale)."""
    if scale[SCALE_THRUST_CLIMB] > 0.0:
        thrust = px4_thrust(climb_sent, zdot, phi, theta, scale[SCALE_HOVER_THRUST], scale[SCALE_TAU_CLIMB],
                            scale[SCALE_GRAVITY], scale[SCALE_TILT_MAX])
        encode_px4_fields(phi, theta, yaw, yaw_rate, thrust, fields)
    else:
        encode_fields(phi, theta, yaw, yaw_rate, climb, scale[SCALE_UP], scale[SCALE_DOWN], fields)


@kernel
def encode_normalized(scale, u, extra, dt, zdot, yaw_target, fields, sent):
    """u (+ extra: d_phi, d_theta, d_zdot, an identification's excitation) -> the wire fields; False (nothing
    written) when u is not finite. The lean is clamped to scale's tilt; the yaw target yaw_target[0] advances
    by psidot_d dt; sent = (phi, theta, zdot) asked of the vehicle, the climb limited to its scale. zdot: the
    estimate's vertical speed [m/s, W] (read only when the sender closes the climb loop)."""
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
    _write_fields(scale, phi, theta, yaw_target[0], yaw_rate, climb, sent[2], zdot, fields)
    return True


@kernel
def encode_level_climb(scale, climb_m_s, zdot, yaw_target, fields, sent):
    """Level, yaw held, this climb rate (0: the failsafe setpoint; a take-off's climb on the ground)."""
    sent[0] = sent[1] = 0.0
    sent[2] = min(scale[SCALE_UP], max(-scale[SCALE_DOWN], climb_m_s))
    _write_fields(scale, 0.0, 0.0, yaw_target[0], 0.0, climb_m_s, sent[2], zdot, fields)


def scale_array(scale: CommandScale, climb: attitude_target.ClimbScale, tilt_max_rad: float,
                thrust_climb: ThrustClimb | None = None) -> np.ndarray:
    """encode_normalized's scale array (SCALE_*); thrust_climb: the sender closes the climb loop (PX4)."""
    loop = (0.0, 0.0, 1.0, 0.0) if thrust_climb is None else \
        (1.0, thrust_climb.hover_thrust, thrust_climb.tau_climb_s, thrust_climb.gravity_m_s2)
    return np.array([scale.pitch_max_rad, scale.roll_max_rad, scale.climb_max_m_s, scale.yaw_rate_max_rad_s,
                     tilt_max_rad, climb.up_m_s, climb.down_m_s, *loop])


class NormalizedEncoder:
    def __init__(self, scale: CommandScale, climb: attitude_target.ClimbScale, tilt_max_rad: float,
                 yaw0_rad: float = 0.0, thrust_climb: ThrustClimb | None = None):
        self.scale = scale
        self.climb = climb
        self.tilt_max_rad = tilt_max_rad
        self.thrust_climb = thrust_climb
        # SET_ATTITUDE_TARGET's type mask: ArduCopter reads every field; PX4 is told to ignore roll and pitch rates
        self.type_mask = 0 if thrust_climb is None else PX4_TYPE_MASK
        # The arrays the compiled encoders work on (outer_loop.cycle_step takes them as they are): the scale
        # (SCALE_*), the yaw target, the wire fields of the last command, what it asked (phi, theta, zdot).
        self.scale_array = scale_array(scale, climb, tilt_max_rad, thrust_climb)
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

    def encode(self, u, dt: float, extra=(0.0, 0.0, 0.0), zdot_m_s: float = 0.0) -> attitude_target.AttitudeTarget:
        """The SET_ATTITUDE_TARGET fields for u (+ extra: d_phi, d_theta, d_zdot), advancing the yaw target by
        dt; the lean clamped to the vehicle's tilt limit. zdot_m_s: the vertical speed (W) the climb loop of a
        thrust-climb encoder closes on."""
        self._extra[:] = extra
        if not encode_normalized(self.scale_array, np.asarray(u, dtype=float), self._extra, dt, float(zdot_m_s),
                                 self.yaw, self.fields, self.asked):
            raise NonFiniteCommand(f"non-finite command {list(u)}")
        return attitude_target.AttitudeTarget.of_fields(self.type_mask, self.fields)

    def climb_level(self, climb_m_s: float, zdot_m_s: float = 0.0) -> attitude_target.AttitudeTarget:
        """Level, yaw held, this climb rate: what a take-off asks for before the vehicle has left the ground."""
        encode_level_climb(self.scale_array, climb_m_s, float(zdot_m_s), self.yaw, self.fields, self.asked)
        return attitude_target.AttitudeTarget.of_fields(self.type_mask, self.fields)

    def level(self, zdot_m_s: float = 0.0) -> attitude_target.AttitudeTarget:
        """Level, zero climb, yaw held: the failsafe setpoint."""
        return self.climb_level(0.0, zdot_m_s)

    def idle(self) -> attitude_target.AttitudeTarget:
        """Level, yaw held, no thrust: the setpoint PX4 is streamed before OFFBOARD and arming, on the floor (a
        thrust-climb encoder's only: ArduCopter's thrust is a climb rate)."""
        if self.thrust_climb is None:
            raise ValueError("idle(): only a collective-thrust (PX4) encoder sends thrust itself")
        fields = np.zeros(WIRE_SIZE)
        encode_px4_fields(0.0, 0.0, self.yaw_target, 0.0, 0.0, fields)
        return attitude_target.AttitudeTarget.of_fields(self.type_mask, fields)


def encode_direct(values, scale: actuator_target.DirectScale) -> list[float]:
    """(F [N], tau FLU [N m]) -> the 8 controls of SET_ACTUATOR_CONTROL_TARGET group 0."""
    if not all(math.isfinite(float(v)) for v in values):
        raise NonFiniteCommand(f"non-finite command {list(values)}")
    return actuator_target.encode(float(values[0]), [float(v) for v in values[1:4]], scale)
