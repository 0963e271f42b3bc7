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
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from bridge import actuator_target, attitude_target
from bridge.frames import wrap_angle


@dataclass(frozen=True)
class CommandScale:
    pitch_max_rad: float
    roll_max_rad: float
    climb_max_m_s: float
    yaw_rate_max_rad_s: float


class NonFiniteCommand(ValueError):
    pass


class NormalizedEncoder:
    def __init__(self, scale: CommandScale, climb: attitude_target.ClimbScale, tilt_max_rad: float,
                 yaw0_rad: float = 0.0):
        self.scale = scale
        self.climb = climb
        self.tilt_max_rad = tilt_max_rad
        self.yaw_target = yaw0_rad
        self.sent = (0.0, 0.0, 0.0)

    def reset_yaw(self, yaw_rad: float) -> None:
        self.yaw_target = wrap_angle(yaw_rad)

    def targets(self, u, extra=(0.0, 0.0, 0.0)) -> tuple[float, float, float, float]:
        """(phi_d, theta_d, zdot_d, psidot_d) of u, plus `extra` (d_phi, d_theta, d_zdot: an identification's
        excitation), the lean clamped."""
        if not all(math.isfinite(float(v)) for v in u):
            raise NonFiniteCommand(f"non-finite command {list(u)}")
        s = self.scale
        theta = s.pitch_max_rad * float(u[0]) + extra[1]
        phi = s.roll_max_rad * float(u[1]) + extra[0]
        lean = math.hypot(phi, theta)
        if lean > self.tilt_max_rad:
            phi *= self.tilt_max_rad / lean
            theta *= self.tilt_max_rad / lean
        return phi, theta, s.climb_max_m_s * float(u[2]) + extra[2], s.yaw_rate_max_rad_s * float(u[3])

    def encode(self, u, dt: float, extra=(0.0, 0.0, 0.0)) -> attitude_target.AttitudeTarget:
        """The SET_ATTITUDE_TARGET fields for u (+ extra, see targets), advancing the yaw target by dt.
        What is asked of the vehicle, climb limited to its scale, stays in `sent` (phi, theta, zdot)."""
        phi, theta, climb, yaw_rate = self.targets(u, extra)
        self.sent = (phi, theta, min(self.climb.up_m_s, max(-self.climb.down_m_s, climb)))
        self.yaw_target = wrap_angle(self.yaw_target + yaw_rate * dt)
        return attitude_target.encode(phi, theta, self.yaw_target, yaw_rate, climb, self.climb)

    def climb_level(self, climb_m_s: float) -> attitude_target.AttitudeTarget:
        """Level, yaw held, this climb rate: what a take-off asks for before the vehicle has left the ground."""
        self.sent = (0.0, 0.0, min(self.climb.up_m_s, max(-self.climb.down_m_s, climb_m_s)))
        return attitude_target.encode(0.0, 0.0, self.yaw_target, 0.0, climb_m_s, self.climb)

    def level(self) -> attitude_target.AttitudeTarget:
        """Level, zero climb, yaw held: the failsafe setpoint."""
        self.sent = (0.0, 0.0, 0.0)
        return attitude_target.encode(0.0, 0.0, self.yaw_target, 0.0, 0.0, self.climb)


def encode_direct(values, scale: actuator_target.DirectScale) -> list[float]:
    """(F [N], tau FLU [N m]) -> the 8 controls of SET_ACTUATOR_CONTROL_TARGET group 0."""
    if not all(math.isfinite(float(v)) for v in values):
        raise NonFiniteCommand(f"non-finite command {list(values)}")
    return actuator_target.encode(float(values[0]), [float(v) for v in values[1:4]], scale)
