"""The accelerometer on the wire: SCALED_IMU's fields and the world acceleration they say.

An accelerometer measures specific force f = R^T (a - g), the acceleration
less gravity, in the body frame: at rest and level it reads +1 g along body
up. MAVLink's SCALED_IMU (ArduPilot sends its first IMU's filtered
accelerometer there on request, PX4 too) carries f in FRD, in milli-g of
standard gravity (9.80665 m/s^2, whatever the local gravity), as int16.

This is the one place those units and frames meet the project's W/FLU
(bridge.frames): sitl encodes its simulated accelerometer with
`scaled_imu_fields`; the outer loop turns what it receives, with the
attitude the autopilot reports for the same instant, into the vehicle's
acceleration in W with `world_acceleration` (outer_loop.inertial_check
compares that with the poses).
"""
from __future__ import annotations

import math

import numpy as np

from bridge import frames

STANDARD_GRAVITY_M_S2 = 9.80665   # what 1000 mG means on the wire
_INT16 = 32767


def scaled_imu_fields(specific_force_flu) -> tuple[int, int, int]:
    """(xacc, yacc, zacc) [mG, FRD] of a specific force in FLU [m/s^2]; saturated to int16 as a sensor
    clips (a non-finite value reads as the rail it went to, NaN as 0)."""
    f = frames.flu_to_frd(np.asarray(specific_force_flu, dtype=float)) * (1000.0 / STANDARD_GRAVITY_M_S2)
    return tuple(int(max(-_INT16, min(_INT16, round(v)))) if math.isfinite(v) else
                 (0 if math.isnan(v) else (_INT16 if v > 0 else -_INT16)) for v in f)


def specific_force_flu(xacc: int, yacc: int, zacc: int) -> np.ndarray:
    """SCALED_IMU's (xacc, yacc, zacc) [mG, FRD] -> specific force in FLU [m/s^2]."""
    return frames.frd_to_flu(np.array([xacc, yacc, zacc], dtype=float) * (STANDARD_GRAVITY_M_S2 / 1000.0))


def rotation_of_euler(phi: float, theta: float, psi: float) -> np.ndarray:
    """R = Rz(psi) Ry(theta) Rx(phi), body -> world (the ZYX convention of bridge.frames)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return np.array([[cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf],
                     [sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf],
                     [-st, ct * sf, ct * cf]])


def world_acceleration(f_flu, eta_w, gravity_m_s2: float) -> np.ndarray:
    """The acceleration in W [m/s^2] of a vehicle whose accelerometer reads f_flu with attitude eta_w =
    (phi, theta, psi) of FLU in W: a = R f + g, g = (0, 0, -gravity)."""
    a = rotation_of_euler(*eta_w[:3]) @ np.asarray(f_flu, dtype=float)
    a[2] -= gravity_m_s2
    return a


def specific_force_of(accel_w, eta_w, gravity_m_s2: float) -> np.ndarray:
    """The inverse: what an accelerometer reads [m/s^2, FLU] on a vehicle accelerating at accel_w in W."""
    a = np.asarray(accel_w, dtype=float).copy()
    a[2] += gravity_m_s2
    return rotation_of_euler(*eta_w[:3]).T @ a
