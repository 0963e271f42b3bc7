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

ACCEL_FILTER_HZ = 20.0   # PSC_ACCZ_FLTE: the measured acceleration's low-pass


def _sqrt_controller(error: float, p: float, second_ord_lim: float, dt: float) -> float:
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


class VerticalController:
    def __init__(self, vertical: dict, climb_up_max_m_s: float, climb_down_max_m_s: float, hover_throttle: float,
                 thrust_max_n: float):
        self.v = vertical
        self.up, self.down = climb_up_max_m_s, climb_down_max_m_s
        self.hover = hover_throttle
        self.thrust_max_n = thrust_max_n
        self.reset(0.0, 0.0, 0.0)

    def reset(self, z: float, zdot: float, throttle_now: float) -> None:
        """Start from where the vehicle is: the targets at its height and climb rate, the throttle where it is."""
        self.z_d, self.v_d, self.a_d = z, zdot, 0.0
        self.vel_integral = 0.0
        self.accel_integral = throttle_now - self.hover
        self._zdot_prev = zdot
        self._accel_meas = 0.0

    def thrust(self, dt: float, climb_asked: float, z: float, zdot: float, cos_tilt: float) -> float:
        """This step's thrust [N] for the climb rate asked for."""
        v = self.v
        climb = min(self.up, max(-self.down, climb_asked))
        # 1. shaping: the desired acceleration toward the asked-for climb, acceleration- and jerk-limited
        k = v["jerk_max_m_s3"] / v["accel_max_m_s2"]
        a_target = _sqrt_controller(climb - self.v_d, k, v["jerk_max_m_s3"], dt)
        a_target = min(v["accel_max_m_s2"], max(-v["accel_max_m_s2"], a_target))
        step = v["jerk_max_m_s3"] * dt
        self.a_d += min(step, max(-step, a_target - self.a_d))
        self.z_d += self.v_d * dt + 0.5 * self.a_d * dt * dt
        self.v_d += self.a_d * dt
        # 2. position P and velocity PI loops
        vel_target = v["pos_p_per_s"] * (self.z_d - z) + self.v_d
        vel_error = vel_target - zdot
        self.vel_integral += v["vel_i_per_s2"] * vel_error * dt
        accel_target = v["vel_p_per_s"] * vel_error + self.vel_integral + self.a_d
        # 3. acceleration loop on the throttle, on the measured (filtered) vertical acceleration
        if dt > 0.0:
            raw = (zdot - self._zdot_prev) / dt
            alpha = dt / (dt + 1.0 / (2.0 * math.pi * ACCEL_FILTER_HZ))
            self._accel_meas += alpha * (raw - self._accel_meas)
        self._zdot_prev = zdot
        # ArduCopter's units: error in cm/s^2, throttle in 1/1000
        e = (accel_target - self._accel_meas) * 100.0
        self.accel_integral += v["accz_i"] * e * dt * 1e-3
        self.accel_integral = min(0.8, max(-self.hover, self.accel_integral))   # PSC_ACCZ_IMAX 800
        throttle = min(1.0, max(0.0, self.hover + v["accz_p"] * e * 1e-3 + self.accel_integral))
        return throttle * self.thrust_max_n / max(0.5, cos_tilt)
