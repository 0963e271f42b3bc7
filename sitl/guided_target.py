"""What a client asks for, to what the embedded controller flies: the one place.

A SET_ATTITUDE_TARGET, once bridge.attitude_target has decoded it with
ArduCopter's rules, becomes the embedded controller's inputs
(phi_d, theta_d, zdot_d, psidot_d) here, and nowhere else:

- roll and pitch of the quaternion are phi_d, theta_d (W, ZYX);
- the QBall 2's embedded controller (6) has no yaw-angle loop, only a yaw-rate
  loop, so the absolute yaw of the quaternion is reached through a yaw target
  psi_t kept here (as ArduPilot keeps an attitude target): it moves at
  psidot_d = psidot_ff + wrap(psi_q - psi_t) / QB_YAW_TC, where psidot_ff is
  the Euler yaw rate of the body-rate feed-forward (0 when rates are ignored),
  and psi_q is carried forward at psidot_ff between messages (as ArduCopter's
  guided mode integrates its attitude target with the rate feed-forward).
  A client that integrates its own yaw target and sends its rate as
  feed-forward (the outer loop, bridge.attitude_target.encode) keeps
  psi_q - psi_t constant, so it decays (time constant QB_YAW_TC) and
  psidot_d becomes exactly its yaw rate psidot_max u_psidot;
- body rates alone (attitude ignored) integrate the attitude target;
- thrust is a climb rate zdot_d, or with GUID_OPTIONS bit 3 a collective thrust
  (fraction of the rotors' total), flown through the attitude loop;
- no target (none yet, rejected, or timed out): level, zero climb, zero yaw
  rate, with the yaw target following the vehicle, so the next target turns
  it from where it is.

The vehicle clamps the tilt and climb it flies to its physical limits
(sitl.embedded_controller.clamp_targets); the attitude target integrated
from rates is clamped here too, so it cannot wind up beyond them.
"""
from __future__ import annotations

import math

import numpy as np

from bridge.attitude_target import DecodedTarget
from bridge.frames import wrap_angle
from sitl.vehicle import ATTITUDE_THRUST, TARGETS

MAX_BODY_RATE_RAD_S = 100.0  # beyond any airframe: a field this large is an error, not a command


class TargetOutOfRange(ValueError):
    pass


def check_ranges(target: DecodedTarget) -> None:
    """Fields ArduPilot's decoding lets through but no vehicle can mean."""
    if target.body_rates_flu is not None and max(abs(r) for r in target.body_rates_flu) > MAX_BODY_RATE_RAD_S:
        raise TargetOutOfRange(f"body rate beyond {MAX_BODY_RATE_RAD_S} rad/s")


def euler_rates_of(phi: float, theta: float, body_rates_flu) -> tuple[float, float, float]:
    """Euler angle rates (dphi, dtheta, dpsi) of body rates at attitude (phi, theta)."""
    wx, wy, wz = body_rates_flu
    sphi, cphi = math.sin(phi), math.cos(phi)
    cth = max(math.cos(theta), 1e-6)
    tth = math.sin(theta) / cth
    return (wx + sphi * tth * wy + cphi * tth * wz, cphi * wy - sphi * wz, (sphi * wy + cphi * wz) / cth)


class GuidedTranslator:
    def __init__(self, tilt_max_rad: float, thrust_max_n: float):
        self.tilt_max_rad = tilt_max_rad
        self.thrust_max_n = thrust_max_n
        self.target: DecodedTarget | None = None
        self.roll_t = 0.0
        self.pitch_t = 0.0
        self.yaw_t = 0.0
        self._yaw_goal = 0.0   # psi_q, carried forward at the feed-forward rate

    def hold(self) -> None:
        """Drop the target: level, zero climb, zero yaw rate until the next one."""
        self.target = None

    def set(self, target: DecodedTarget) -> None:
        self.target = target
        if target.euler_w is not None:
            self._yaw_goal = target.euler_w[2]

    def inputs(self, dt: float, yaw_now: float, yaw_tc_s: float, out: np.ndarray) -> int:
        """Write this step's embedded inputs into out[4]; return the vehicle_step kind."""
        t = self.target
        if t is None:
            self.roll_t = self.pitch_t = 0.0
            self.yaw_t = yaw_now
            out[:] = (0.0, 0.0, 0.0, 0.0)
            return TARGETS
        if t.euler_w is not None:
            self.roll_t, self.pitch_t = t.euler_w[0], t.euler_w[1]
            ff = euler_rates_of(self.roll_t, self.pitch_t, t.body_rates_flu) if t.body_rates_flu else (0, 0, 0)
            yaw_rate = ff[2] + wrap_angle(self._yaw_goal - self.yaw_t) / yaw_tc_s
            self._yaw_goal = wrap_angle(self._yaw_goal + ff[2] * dt)
        else:
            ff = euler_rates_of(self.roll_t, self.pitch_t, t.body_rates_flu)
            self.roll_t += ff[0] * dt
            self.pitch_t += ff[1] * dt
            lean = math.hypot(self.roll_t, self.pitch_t)
            if lean > self.tilt_max_rad:
                self.roll_t *= self.tilt_max_rad / lean
                self.pitch_t *= self.tilt_max_rad / lean
            yaw_rate = ff[2]
        self.yaw_t = wrap_angle(self.yaw_t + yaw_rate * dt)
        if t.climb_rate_m_s is not None:
            out[:] = (self.roll_t, self.pitch_t, t.climb_rate_m_s, yaw_rate)
            return TARGETS
        out[:] = (self.roll_t, self.pitch_t, max(0.0, t.thrust) * self.thrust_max_n, yaw_rate)
        return ATTITUDE_THRUST
