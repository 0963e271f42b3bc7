"""ArduCopter's climb path in GUIDED_NOGPS, for an ArduCopter-class profile ([vertical]): climb rate -> thrust.

Pure (the caller gives dt and the measured height and climb rate). What ArduCopter
does with the climb rate SET_ATTITUDE_TARGET asks for (AC_PosControl's vertical
axis, with the profile's figures for its parameters), written again here:

1. the climb rate is limited to the vehicle's climb limits, then shaped: the
   desired vertical acceleration moves toward k (v_asked - v_desired), with
   k = jerk_max / accel_max, limited to +-accel_max and changed at most
   jerk_max per second; the desired velocity integrates it and the desired
   altitude integrates that (a kinematic target the vehicle can fly);
2. a P loop on the altitude (pos_p) and a PI loop on the climb rate (vel_p,
   vel_i) add their corrections to the desired velocity and acceleration;
3. an acceleration loop turns the acceleration asked for into thrust: a
   throttle fraction hover + P e + I int e (e the acceleration error), as
   ArduCopter's PSC_ACCZ loop does (accz_p, accz_i, in ArduPilot's units);
   ArduCopter starts that integrator so that the throttle it asks for is the
   one it has (zero on the ground): its take-off thrust builds up through it.

The thrust is the throttle fraction of the rotors' total, divided by
cos(roll) cos(pitch) (ArduCopter's angle boost).
"""
from __future__ import annotations

import math

import numpy as np

from bridge.kernel import kernel

ACCEL_FILTER_HZ = 20.0   # PSC_ACCZ_FLTE: the measured acceleration's low-pass
VEL_ERROR_FILTER_HZ = 5.0   # PSC_VELZ_FLTE: the velocity error's low-pass (POSCONTROL_VEL_Z_FILT_HZ)
THROTTLE_FILTER_HZ = 2.0    # POSCONTROL_THROTTLE_CUTOFF_FREQ_HZ: the motors' low-pass on the throttle asked

# The controller is compiled kernels on arrays (the batch loop flies it too): its parameters (VP_*) and its state
# (VS_*); VerticalController is the simulation's face of them.
(VP_UP, VP_DOWN, VP_HOVER, VP_THRUST_MAX, VP_JERK, VP_ACCEL, VP_POS_P, VP_VEL_P, VP_VEL_I, VP_ACCZ_P, VP_ACCZ_I,
 VP_ARMING_DELAY, VP_SPOOL_UP, VP_SIZE) = range(14)
# the targets, the integrators, the last climb rate and the filtered acceleration; then the take-off gate's
# (airborne_control: 1 once the controller flies; spool_since: when the motors began spinning up, NaN if not)
(VS_Z_D, VS_V_D, VS_A_D, VS_VEL_I, VS_ACCEL_I, VS_ZDOT_PREV, VS_ACCEL_MEAS, VS_AIRBORNE, VS_SPOOL_SINCE,
 VS_VEL_ERR_F, VS_THROTTLE_F, VS_SIZE) = range(12)


@kernel(inline="always")
def low_pass_gain(dt, cutoff_hz):
    """The gain of one step of a first-order low-pass at cutoff_hz (ArduPilot's LowPassFilter): y += gain (x - y)."""
    return dt / (dt + 1.0 / (2.0 * math.pi * cutoff_hz))


@kernel(inline="always")
def _low_pass(previous, value, dt, cutoff_hz):
    """One step of a first-order low-pass at cutoff_hz (ArduPilot's LowPassFilter); dt 0 holds it."""
    if dt <= 0.0:
        return previous
    return previous + low_pass_gain(dt, cutoff_hz) * (value - previous)


@kernel
def _sqrt_controller(error, p, second_ord_lim, dt):
    """ArduPilot's square-root controller: linear (p error) near zero, sqrt beyond, never overshooting in dt."""
    if second_ord_lim <= 0.0 or p <= 0.0:
        return error * p
    linear_dist = second_ord_lim / (p * p)
    if error > linear_dist:
        out = math.sqrt(2.0 * second_ord_lim * (error - linear_dist / 2.0))
    elif error < -linear_dist:
        out = -math.sqrt(2.0 * second_ord_lim * (-error - linear_dist / 2.0))
    else:
        out = error * p
    if dt > 0.0:   # never ask for more than removes the error in one step
        return max(-abs(error) / dt, min(abs(error) / dt, out))
    return out


def vertical_params(vertical: dict, climb_up_max_m_s: float, climb_down_max_m_s: float, hover_throttle: float,
                    thrust_max_n: float) -> np.ndarray:
    """The parameter array (VP_*) of a profile's [vertical] table and its limits."""
    p = np.zeros(VP_SIZE)
    p[VP_UP], p[VP_DOWN], p[VP_HOVER], p[VP_THRUST_MAX] = climb_up_max_m_s, climb_down_max_m_s, hover_throttle, \
        thrust_max_n
    for slot, key in ((VP_JERK, "jerk_max_m_s3"), (VP_ACCEL, "accel_max_m_s2"), (VP_POS_P, "pos_p_per_s"),
                      (VP_VEL_P, "vel_p_per_s"), (VP_VEL_I, "vel_i_per_s2"), (VP_ACCZ_P, "accz_p"),
                      (VP_ACCZ_I, "accz_i"), (VP_ARMING_DELAY, "arming_delay_s"), (VP_SPOOL_UP, "spool_up_s")):
        p[slot] = vertical[key]
    return p


def new_vertical_state() -> np.ndarray:
    s = np.zeros(VS_SIZE)
    s[VS_SPOOL_SINCE] = np.nan
    return s


@kernel
def vertical_reset(vs, vp, z, zdot, throttle_now):
    """Start from where the vehicle is: the targets at its height and climb rate, the throttle where it is."""
    vs[VS_Z_D], vs[VS_V_D], vs[VS_A_D] = z, zdot, 0.0
    vs[VS_VEL_I] = 0.0
    vs[VS_VEL_ERR_F] = 0.0
    vs[VS_THROTTLE_F] = throttle_now
    vs[VS_ACCEL_I] = throttle_now - vp[VP_HOVER]
    vs[VS_ZDOT_PREV] = zdot
    vs[VS_ACCEL_MEAS] = 0.0


@kernel
def vertical_thrust(vs, vp, dt, climb_asked, z, zdot, cos_tilt):
    """This step's thrust [N] for the climb rate asked for."""
    climb = min(vp[VP_UP], max(-vp[VP_DOWN], climb_asked))
    jerk, accel_max = vp[VP_JERK], vp[VP_ACCEL]
    # 1. shaping: the desired acceleration toward the asked-for climb, acceleration- and jerk-limited
    a_target = _sqrt_controller(climb - vs[VS_V_D], jerk / accel_max, jerk, dt)
    a_target = min(accel_max, max(-accel_max, a_target))
    step = jerk * dt
    vs[VS_A_D] += min(step, max(-step, a_target - vs[VS_A_D]))
    vs[VS_Z_D] += vs[VS_V_D] * dt + 0.5 * vs[VS_A_D] * dt * dt
    vs[VS_V_D] += vs[VS_A_D] * dt
    # 2. position P and velocity PI loops
    vel_target = vp[VP_POS_P] * (vs[VS_Z_D] - z) + vs[VS_V_D]
    # the PID's input filter on the error (ArduPilot's AC_PID, FLTE)
    vs[VS_VEL_ERR_F] = _low_pass(vs[VS_VEL_ERR_F], vel_target - zdot, dt, VEL_ERROR_FILTER_HZ)
    vel_error = vs[VS_VEL_ERR_F]
    vs[VS_VEL_I] += vp[VP_VEL_I] * vel_error * dt
    accel_target = vp[VP_VEL_P] * vel_error + vs[VS_VEL_I] + vs[VS_A_D]
    # 3. acceleration loop on the throttle, on the measured (filtered) vertical acceleration
    if dt > 0.0:
        vs[VS_ACCEL_MEAS] = _low_pass(vs[VS_ACCEL_MEAS], (zdot - vs[VS_ZDOT_PREV]) / dt, dt, ACCEL_FILTER_HZ)
    vs[VS_ZDOT_PREV] = zdot
    # ArduCopter's units: error in cm/s^2, throttle in 1/1000
    e = (accel_target - vs[VS_ACCEL_MEAS]) * 100.0
    hover = vp[VP_HOVER]
    vs[VS_ACCEL_I] += vp[VP_ACCZ_I] * e * dt * 1e-3
    vs[VS_ACCEL_I] = min(0.8, max(-hover, vs[VS_ACCEL_I]))   # PSC_ACCZ_IMAX 800
    throttle = min(1.0, max(0.0, hover + vp[VP_ACCZ_P] * e * 1e-3 + vs[VS_ACCEL_I]))
    # the motors' throttle filter (AP_MotorsMulticopter, set_throttle_out's cutoff)
    vs[VS_THROTTLE_F] = _low_pass(vs[VS_THROTTLE_F], throttle, dt, THROTTLE_FILTER_HZ)
    return vs[VS_THROTTLE_F] * vp[VP_THRUST_MAX] / max(0.5, cos_tilt)


@kernel
def takeoff_gate(vs, vp, t_since_armed, t, climb_asked, landed, z, zdot):
    """ArduCopter's take-off: True once the vertical controller flies the vehicle (then for good).

    Armed motors wait ARMING_DELAY before they may spin; on the ground nothing happens until a climb is asked
    for; then the motors spool up (MOT_SPOOL_TIME) and only then does the controller start, from the height,
    climb rate and throttle the vehicle has (zero). Off the ground, it flies whatever happened before."""
    if not landed:
        vs[VS_AIRBORNE] = 1.0
    if vs[VS_AIRBORNE] > 0.0:
        return True
    if t_since_armed < vp[VP_ARMING_DELAY] or climb_asked <= 0.0:
        vs[VS_SPOOL_SINCE] = np.nan
        return False
    if math.isnan(vs[VS_SPOOL_SINCE]):
        vs[VS_SPOOL_SINCE] = t
    if t - vs[VS_SPOOL_SINCE] < vp[VP_SPOOL_UP]:
        return False
    vertical_reset(vs, vp, z, zdot, 0.0)
    vs[VS_AIRBORNE] = 1.0
    return True


class VerticalController:
    def __init__(self, vertical: dict, climb_up_max_m_s: float, climb_down_max_m_s: float, hover_throttle: float,
                 thrust_max_n: float):
        self.params = vertical_params(vertical, climb_up_max_m_s, climb_down_max_m_s, hover_throttle, thrust_max_n)
        self.state = new_vertical_state()
        self.reset(0.0, 0.0, 0.0)

    def reset(self, z: float, zdot: float, throttle_now: float) -> None:
        vertical_reset(self.state, self.params, z, zdot, throttle_now)

    def arm(self) -> None:
        """Armed on the ground: the take-off gate starts again."""
        self.state[VS_AIRBORNE] = 0.0
        self.state[VS_SPOOL_SINCE] = np.nan

    def takeoff_gate(self, t_since_armed: float, t: float, climb_asked: float, landed: bool, z: float,
                     zdot: float) -> bool:
        return takeoff_gate(self.state, self.params, t_since_armed, t, climb_asked, landed, z, zdot)

    def thrust(self, dt: float, climb_asked: float, z: float, zdot: float, cos_tilt: float) -> float:
        """This step's thrust [N] for the climb rate asked for."""
        return vertical_thrust(self.state, self.params, dt, climb_asked, z, zdot, cos_tilt)


def vertical_controller_of(profile, ep) -> VerticalController | None:
    """The vertical controller of an ArduCopter-class profile ([vertical]), on its nominal model; None for
    others."""
    if profile.vertical is None:
        return None
    lim = profile.values["limits"]
    thrust_max_n = 4.0 * ep.rotor_force_max_n
    return VerticalController(profile.vertical, lim["climb_up_max_m_s"], lim["climb_down_max_m_s"],
                              ep.mass_kg * ep.gravity_m_s2 / thrust_max_n, thrust_max_n)
