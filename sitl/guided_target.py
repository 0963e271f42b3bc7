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

Compiled kernels on a state array (GS_*) and the decoded target's array, so
the batch loop (tools.flights.batch_flight) flies this same translation.
"""
from __future__ import annotations

import math

import numpy as np

from bridge.attitude_target import (TARGET_CLIMB_OR_THRUST, TARGET_EULER, TARGET_FLAGS, TARGET_HAS_ATTITUDE,
                                    TARGET_HAS_RATES, TARGET_HAS_THRUST, TARGET_RATES, TARGET_SIZE, DecodedTarget)
from bridge.frames import wrap_angle
from bridge.kernel import kernel
from sitl.rigid_body import euler_rates
from sitl.vertical_controller import takeoff_gate, vertical_thrust
from sitl.vehicle import ATTITUDE_THRUST, DIRECT, TARGETS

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


# The translator's state (GS_*): a target held (1/0), the attitude target (roll, pitch, yaw), psi_q carried
# forward at the feed-forward rate, and the altitude hold without a target (held: 1/0, the height, its integral).
GS_HAS_TARGET, GS_ROLL_T, GS_PITCH_T, GS_YAW_T, GS_YAW_GOAL, GS_Z_HELD, GS_Z_HOLD, GS_Z_INT, GS_SIZE = range(9)
NO_VERTICAL = np.zeros(0)   # the parameter array of a vehicle without ArduCopter's vertical controller


@kernel
def guided_set(gs, target, new_target):
    """Take a decoded target (bridge.attitude_target's TARGET_* array) as the one to fly."""
    for k in range(target.shape[0]):
        target[k] = new_target[k]
    gs[GS_HAS_TARGET] = 1.0
    if int(target[TARGET_FLAGS]) & TARGET_HAS_ATTITUDE:
        gs[GS_YAW_GOAL] = target[TARGET_EULER + 2]


@kernel
def guided_hold(gs):
    """Drop the target: level, zero yaw rate, this altitude held, until the next one."""
    gs[GS_HAS_TARGET] = 0.0
    gs[GS_Z_HELD] = 0.0


@kernel
def guided_climb_asked(gs, target):
    """The climb rate the current target asks for (0 without one; a thrust above zero counts as a climb)."""
    if gs[GS_HAS_TARGET] == 0.0:
        return 0.0
    if int(target[TARGET_FLAGS]) & TARGET_HAS_THRUST:
        return max(0.0, target[TARGET_CLIMB_OR_THRUST])
    return target[TARGET_CLIMB_OR_THRUST]


@kernel
def _hold_climb(gs, dt, z_now, zdot_now, landed, last_climb):
    if landed:   # on the ground: nothing to hold (and no climb, so the landing checks can disarm)
        gs[GS_Z_HELD] = 0.0
        return 0.0
    bound = ALT_HOLD_I_MAX_M_S / ALT_HOLD_KI_PER_S2
    if gs[GS_Z_HELD] == 0.0:
        # Bumpless: the integral starts where the last target's climb was (a plant heavier than the embedded
        # model hovers only on a steady climb request, 0.29 m/s under lab's 4 %; from zero the hold sank first).
        gs[GS_Z_HELD], gs[GS_Z_HOLD] = 1.0, z_now
        gs[GS_Z_INT] = min(bound, max(-bound, last_climb / ALT_HOLD_KI_PER_S2))
    e = gs[GS_Z_HOLD] - z_now
    gs[GS_Z_INT] = min(bound, max(-bound, gs[GS_Z_INT] + e * dt))
    return ALT_HOLD_KP_PER_S * e + ALT_HOLD_KI_PER_S2 * gs[GS_Z_INT] - ALT_HOLD_KD * zdot_now


@kernel
def guided_inputs(gs, target, vs, vp, tilt_max_rad, thrust_max_n, dt, yaw_now, z_now, zdot_now, landed, yaw_tc_s,
                  out):
    """Write this step's embedded inputs into out[4]; return the vehicle_step kind. vp: the vertical controller's
    parameters (sitl.vertical_controller), or NO_VERTICAL."""
    vertical = vp.shape[0] > 0
    if gs[GS_HAS_TARGET] == 0.0:
        gs[GS_ROLL_T] = gs[GS_PITCH_T] = 0.0
        gs[GS_YAW_T] = yaw_now
        out[0] = out[1] = out[3] = 0.0
        if vertical:
            out[2] = vertical_thrust(vs, vp, dt, 0.0, z_now, zdot_now, 1.0)
            return ATTITUDE_THRUST
        last = 0.0 if int(target[TARGET_FLAGS]) & TARGET_HAS_THRUST else target[TARGET_CLIMB_OR_THRUST]
        out[2] = _hold_climb(gs, dt, z_now, zdot_now, landed, last)
        return TARGETS
    gs[GS_Z_HELD] = 0.0
    flags = int(target[TARGET_FLAGS])
    has_rates = flags & TARGET_HAS_RATES
    wx = target[TARGET_RATES] if has_rates else 0.0
    wy = target[TARGET_RATES + 1] if has_rates else 0.0
    wz = target[TARGET_RATES + 2] if has_rates else 0.0
    if flags & TARGET_HAS_ATTITUDE:
        gs[GS_ROLL_T], gs[GS_PITCH_T] = target[TARGET_EULER], target[TARGET_EULER + 1]
        ff = euler_rates(gs[GS_ROLL_T], gs[GS_PITCH_T], wx, wy, wz)
        yaw_rate = ff[2] + wrap_angle(gs[GS_YAW_GOAL] - gs[GS_YAW_T]) / yaw_tc_s
        gs[GS_YAW_GOAL] = wrap_angle(gs[GS_YAW_GOAL] + ff[2] * dt)
    else:
        ff = euler_rates(gs[GS_ROLL_T], gs[GS_PITCH_T], wx, wy, wz)
        gs[GS_ROLL_T] += ff[0] * dt
        gs[GS_PITCH_T] += ff[1] * dt
        lean = math.sqrt(gs[GS_ROLL_T] ** 2 + gs[GS_PITCH_T] ** 2)
        if lean > tilt_max_rad:
            gs[GS_ROLL_T] *= tilt_max_rad / lean
            gs[GS_PITCH_T] *= tilt_max_rad / lean
        yaw_rate = ff[2]
    gs[GS_YAW_T] = wrap_angle(gs[GS_YAW_T] + yaw_rate * dt)
    out[0], out[1], out[3] = gs[GS_ROLL_T], gs[GS_PITCH_T], yaw_rate
    if flags & TARGET_HAS_THRUST:
        out[2] = max(0.0, target[TARGET_CLIMB_OR_THRUST]) * thrust_max_n
        return ATTITUDE_THRUST
    climb = target[TARGET_CLIMB_OR_THRUST]
    if vertical:
        cos_tilt = math.cos(gs[GS_ROLL_T]) * math.cos(gs[GS_PITCH_T])
        out[2] = vertical_thrust(vs, vp, dt, climb, z_now, zdot_now, cos_tilt)
        return ATTITUDE_THRUST
    out[2] = climb
    return TARGETS


@kernel
def setpoint_timed_out(t, last_setpoint_t, timeout_s):
    """GUID_TIMEOUT: a setpoint was taken (last_setpoint_t, NaN for none yet) and none since for timeout_s."""
    return not math.isnan(last_setpoint_t) and t - last_setpoint_t > timeout_s


@kernel
def armed_step(gs, target, vs, vp, tilt_max_rad, thrust_max_n, land, land_speed_m_s, direct_active, wrench,
               t_since_armed, t, dt, yaw_now, z_now, zdot_now, landed, yaw_tc_s, out):
    """An armed vehicle's step in a guided mode (or LAND: `land`): what it flies, into out[4]; returns the
    vehicle_step kind. The one form of it: sitl's autopilot (sitl.autopilot) and the batch flight
    (tools.flights.batch_flight) both call it.

    Direct thrust and torques (`wrench`, while direct_active) go straight to the mixer. An ArduCopter-class
    vehicle (vp not empty) waits at its take-off gate (sitl.vertical_controller.takeoff_gate, on the time
    since arming), then flies every climb rate through its vertical controller; in LAND it descends at
    land_speed_m_s, level. Otherwise the guided translator turns the target into the embedded inputs (LAND:
    level, the descent rate as the climb)."""
    if direct_active and not land:
        for k in range(4):
            out[k] = wrench[k]
        return DIRECT
    if vp.shape[0] > 0:
        asked = -land_speed_m_s if land else guided_climb_asked(gs, target)
        if not takeoff_gate(vs, vp, t_since_armed, t, asked, landed, z_now, zdot_now):
            for k in range(4):
                out[k] = 0.0
            return DIRECT
        if land:
            guided_hold(gs)
            out[0], out[1], out[3] = 0.0, 0.0, 0.0
            out[2] = vertical_thrust(vs, vp, dt, asked, z_now, zdot_now, 1.0)
            return ATTITUDE_THRUST
    elif land:
        out[0], out[1], out[2], out[3] = 0.0, 0.0, -land_speed_m_s, 0.0
        return TARGETS
    return guided_inputs(gs, target, vs, vp, tilt_max_rad, thrust_max_n, dt, yaw_now, z_now, zdot_now, landed,
                         yaw_tc_s, out)


class GuidedTranslator:
    """The simulation's face of the compiled translator: its state arrays, and the vertical controller if any."""

    def __init__(self, tilt_max_rad: float, thrust_max_n: float, vertical=None):
        self.tilt_max_rad = tilt_max_rad
        self.thrust_max_n = thrust_max_n
        # An ArduCopter-class vehicle (sitl.vertical_controller): every climb rate, the hold's zero included,
        # goes through its vertical controller to a thrust, flown through the attitude loop.
        self.vertical = vertical
        self.state = np.zeros(GS_SIZE)
        self._target = np.zeros(TARGET_SIZE)
        self._vs = vertical.state if vertical is not None else np.zeros(0)
        self._vp = vertical.params if vertical is not None else NO_VERTICAL
        self._no_wrench = np.zeros(4)

    @property
    def roll_t(self) -> float:
        return float(self.state[GS_ROLL_T])

    @property
    def pitch_t(self) -> float:
        return float(self.state[GS_PITCH_T])

    @property
    def yaw_t(self) -> float:
        return float(self.state[GS_YAW_T])

    def hold(self) -> None:
        guided_hold(self.state)

    def climb_asked(self) -> float:
        return guided_climb_asked(self.state, self._target)

    def set(self, target: DecodedTarget) -> None:
        guided_set(self.state, self._target, target.packed())

    def inputs(self, dt: float, yaw_now: float, z_now: float, zdot_now: float, landed: bool, yaw_tc_s: float,
               out: np.ndarray) -> int:
        """Write this step's embedded inputs into out[4]; return the vehicle_step kind."""
        return guided_inputs(self.state, self._target, self._vs, self._vp, self.tilt_max_rad, self.thrust_max_n, dt,
                             yaw_now, z_now, zdot_now, bool(landed), yaw_tc_s, out)

    def armed_step(self, land: bool, land_speed_m_s: float, wrench: np.ndarray | None, t_since_armed: float,
                   t: float, dt: float, yaw_now: float, z_now: float, zdot_now: float, landed: bool, yaw_tc_s: float,
                   out: np.ndarray) -> int:
        """armed_step on this translator's state; wrench: the direct thrust and torques flown, or None."""
        return armed_step(self.state, self._target, self._vs, self._vp, self.tilt_max_rad, self.thrust_max_n,
                          bool(land), float(land_speed_m_s), wrench is not None,
                          self._no_wrench if wrench is None else wrench, float(t_since_armed), float(t), float(dt),
                          float(yaw_now), float(z_now), float(zdot_now), bool(landed), float(yaw_tc_s), out)
