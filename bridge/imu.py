"""The accelerometer on the wire: SCALED_IMU's fields and the world acceleration they say.

An accelerometer measures specific force f = R^T (a - g), the acceleration
less gravity, in the body frame: at rest and level it reads +1 g along body
up. MAVLink's SCALED_IMU (ArduPilot sends its first IMU's filtered
accelerometer there on request, PX4 too) carries f in FRD, in milli-g of
standard gravity (9.80665 m/s^2, whatever the local gravity), as int16.

This is the one place those units and frames meet the project's W/FLU
(bridge.frames): sitl encodes its simulated accelerometer with
`scaled_imu_fields` (and its rates with `scaled_gyro_fields`); the outer loop turns what it receives, with the
attitude the autopilot reports for the same instant, into the vehicle's
acceleration in W with `world_acceleration` (outer_loop.inertial_check
compares that with the poses).
"""
from __future__ import annotations

import numpy as np

from bridge import frames

STANDARD_GRAVITY_M_S2 = 9.80665   # what 1000 mG means on the wire
_INT16 = 32767


def scaled_imu_fields(specific_force_flu) -> tuple[int, int, int]:
    """(xacc, yacc, zacc) [mG, FRD] of a specific force in FLU [m/s^2]; saturated to int16 as a sensor
    clips (a non-finite value reads as the rail it went to, NaN as 0)."""
    return _int16(frames.flu_to_frd(np.asarray(specific_force_flu, dtype=float)) * (1000.0 / STANDARD_GRAVITY_M_S2))


def scaled_gyro_fields(rates_flu) -> tuple[int, int, int]:
    """(xgyro, ygyro, zgyro) [mrad/s, FRD] of body rates in FLU [rad/s], saturated the same way."""
    return _int16(frames.flu_to_frd(np.asarray(rates_flu, dtype=float)) * 1000.0)


def _int16(values: np.ndarray) -> tuple[int, int, int]:
    v = np.clip(np.rint(np.nan_to_num(values, nan=0.0, posinf=_INT16, neginf=-_INT16)), -_INT16, _INT16)
    return tuple(int(x) for x in v)


def specific_force_flu(xacc: int, yacc: int, zacc: int) -> np.ndarray:
    """SCALED_IMU's (xacc, yacc, zacc) [mG, FRD] -> specific force in FLU [m/s^2]."""
    return frames.frd_to_flu(np.array([xacc, yacc, zacc], dtype=float) * (STANDARD_GRAVITY_M_S2 / 1000.0))


def world_acceleration(f_flu, eta_w, gravity_m_s2: float) -> np.ndarray:
    """The acceleration in W [m/s^2] of a vehicle whose accelerometer reads f_flu with attitude eta_w =
    (phi, theta, psi) of FLU in W: a = R f + g, g = (0, 0, -gravity)."""
    a = frames.rotation_of_euler(*eta_w[:3]) @ np.asarray(f_flu, dtype=float)
    a[2] -= gravity_m_s2
    return a


def specific_force_of(accel_w, eta_w, gravity_m_s2: float) -> np.ndarray:
    """The inverse: what an accelerometer reads [m/s^2, FLU] on a vehicle accelerating at accel_w in W."""
    a = np.asarray(accel_w, dtype=float).copy()
    a[2] += gravity_m_s2
    return frames.rotation_of_euler(*eta_w[:3]).T @ a
