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
- no target (none yet, rejected, or timed out): level, zero yaw rate, with
  the yaw target following the vehicle, so the next target turns it from
  where it is; in the air, the altitude at that moment is held, as
  ArduCopter's position controller holds it: the climb rate asked of the
  embedded loop is a PI on the altitude error (the embedded climb loop has no
  integrator, so a zero climb alone lets a heavier-than-nominal vehicle sink).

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
# Altitude hold without a target (the role of ArduCopter's PSC_POSZ/PSC_VELZ loops): climb rate =
# KP e + KI integral(e) - KD zdot, e the altitude error. With the embedded first-order climb loop
# (tau 0.728 s) the closed loop tau s^3 + (1 + KD) s^2 + KP s + KI has its poles at -1.43 +- 1.10j and
# -1.27 /s (damping 0.79); the integral, bounded at ALT_HOLD_I_MAX_M_S, cancels a sink of up to that rate.
ALT_HOLD_KP_PER_S = 5.0
ALT_HOLD_KI_PER_S2 = 3.0
ALT_HOLD_KD = 2.0
ALT_HOLD_I_MAX_M_S = 1.5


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
    def __init__(self, tilt_max_rad: float, thrust_max_n: float, vertical=None):
        self.tilt_max_rad = tilt_max_rad
        self.thrust_max_n = thrust_max_n
        # An ArduCopter-class vehicle (sitl.vertical_controller): every climb rate, the hold's zero included,
        # goes through its vertical controller to a thrust, flown through the attitude loop.
        self.vertical = vertical
        self.target: DecodedTarget | None = None
        self.roll_t = 0.0
        self.pitch_t = 0.0
        self.yaw_t = 0.0
        self._yaw_goal = 0.0   # psi_q, carried forward at the feed-forward rate
        self._z_hold: float | None = None   # the altitude held without a target (None: take the next one)
        self._z_integral = 0.0

    def hold(self) -> None:
        """Drop the target: level, zero yaw rate, this altitude held, until the next one."""
        self.target = None
        self._z_hold = None

    def climb_asked(self) -> float:
        """The climb rate the current target asks for (0 without one; a thrust above zero counts as a climb)."""
        t = self.target
        if t is None:
            return 0.0
        return t.climb_rate_m_s if t.climb_rate_m_s is not None else max(0.0, t.thrust)

    def set(self, target: DecodedTarget) -> None:
        self.target = target
        if target.euler_w is not None:
            self._yaw_goal = target.euler_w[2]

    def inputs(self, dt: float, yaw_now: float, z_now: float, zdot_now: float, landed: bool, yaw_tc_s: float,
               out: np.ndarray) -> int:
        """Write this step's embedded inputs into out[4]; return the vehicle_step kind."""
        t = self.target
        if t is None:
            self.roll_t = self.pitch_t = 0.0
            self.yaw_t = yaw_now
            if self.vertical is not None:
                out[:] = (0.0, 0.0, self.vertical.thrust(dt, 0.0, z_now, zdot_now, 1.0), 0.0)
                return ATTITUDE_THRUST
            out[:] = (0.0, 0.0, self._hold_climb(dt, z_now, zdot_now, landed), 0.0)
            return TARGETS
        self._z_hold = None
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
            if self.vertical is not None:
                cos_tilt = math.cos(self.roll_t) * math.cos(self.pitch_t)
                out[:] = (self.roll_t, self.pitch_t,
                          self.vertical.thrust(dt, t.climb_rate_m_s, z_now, zdot_now, cos_tilt), yaw_rate)
                return ATTITUDE_THRUST
            out[:] = (self.roll_t, self.pitch_t, t.climb_rate_m_s, yaw_rate)
            return TARGETS
        out[:] = (self.roll_t, self.pitch_t, max(0.0, t.thrust) * self.thrust_max_n, yaw_rate)
        return ATTITUDE_THRUST

    def _hold_climb(self, dt: float, z_now: float, zdot_now: float, landed: bool) -> float:
        if landed:   # on the ground: nothing to hold (and no climb, so the landing checks can disarm)
            self._z_hold = None
            return 0.0
        if self._z_hold is None:
            self._z_hold, self._z_integral = z_now, 0.0
        e = self._z_hold - z_now
        self._z_integral = min(ALT_HOLD_I_MAX_M_S / ALT_HOLD_KI_PER_S2,
                               max(-ALT_HOLD_I_MAX_M_S / ALT_HOLD_KI_PER_S2, self._z_integral + e * dt))
        return ALT_HOLD_KP_PER_S * e + ALT_HOLD_KI_PER_S2 * self._z_integral - ALT_HOLD_KD * zdot_now
