"""Frames and attitude representations: the one module that converts between them.

Conventions (docs/MODEL.md):
- World W: right-handed, z up, x/y the lab's horizontal axes. Body: FLU.
- Attitude eta = (phi, theta, psi), ZYX Euler: R = Rz(psi) Ry(theta) Rx(phi),
  body -> world. Quaternions are (w, x, y, z), Hamilton, body -> world.
- MAVLink: NED world, FRD body. W/FLU and NED/FRD differ by a rotation of pi
  about x applied to both frames: (x, y, z)_W -> (x, -y, -z)_NED, FLU -> FRD,
  (phi, theta, psi) -> (phi, -theta, -psi).
- Motion capture streaming y-up (OptiTrack Motive's default): the lab's floor
  is the x_m/z_m plane. W = (x_m, -z_m, y_m): the same mapping ArduPilot's
  OptiTrack guide uses to reach NED (x = x_m, y = z_m, z = -y_m) followed by
  NED -> W.

Functions here are plain numpy on small arrays, used on the wire (pose codec,
MAVLink encoding), except the command path's scalar conversions, which are
compiled (numba) because the batch loop flies that path too
(bridge.attitude_target): the same code converts for the live encoder, the
simulated vehicle's decoder and the batch flight. The simulation's own state
stays in W/FLU and never converts.
"""
from __future__ import annotations

import math

import numpy as np

from bridge.kernel import kernel


@kernel
def wrap_angle(a: float) -> float:
    """Angle in radians wrapped to [-pi, pi): (a + pi) mod 2 pi - pi. The modulo (a library call every
    cycle, several times) is taken only outside its principal range, where it would return its argument
    unchanged: the same bits either way."""
    s = a + math.pi
    if not (0.0 <= s < 2.0 * math.pi):   # also NaN and infinities, which the modulo turns into NaN
        s = s % (2.0 * math.pi)
    return s - math.pi


@kernel
def quat_of_euler(phi: float, theta: float, psi: float) -> tuple[float, float, float, float]:
    """ZYX Euler (rad) -> unit quaternion (w, x, y, z) of R = Rz Ry Rx (the compiled form; quat_from_euler
    is its array face)."""
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    return (cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy)


def quat_from_euler(phi: float, theta: float, psi: float) -> np.ndarray:
    """ZYX Euler (rad) -> unit quaternion (w, x, y, z) of R = Rz Ry Rx."""
    return np.array(quat_of_euler(float(phi), float(theta), float(psi)))


@kernel
def yaw_of_quat(w: float, x: float, y: float, z: float) -> float:
    """The ZYX yaw psi [rad] of a unit quaternion (w, x, y, z)."""
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def rotation_of_euler(phi: float, theta: float, psi: float) -> np.ndarray:
    """R = Rz(psi) Ry(theta) Rx(phi), body -> world, as a 3x3 matrix."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return np.array([[cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf],
                     [sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf],
                     [-st, ct * sf, ct * cf]])


def euler_from_quat(q: np.ndarray) -> tuple[float, float, float]:
    """Unit quaternion (w, x, y, z) -> ZYX Euler (phi, theta, psi) in rad."""
    w, x, y, z = (float(v) for v in q)
    phi = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    theta = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    return phi, theta, yaw_of_quat(w, x, y, z)


def world_to_ned(v: np.ndarray) -> np.ndarray:
    """A position or velocity vector from W (z up) to NED."""
    return np.array([v[0], -v[1], -v[2]], dtype=float)


def ned_to_world(v: np.ndarray) -> np.ndarray:
    """A position or velocity vector from NED to W (z up)."""
    return world_to_ned(v)  # the map is its own inverse


def flu_to_frd(v: np.ndarray) -> np.ndarray:
    """A body vector (rates, torques) from FLU to FRD."""
    return world_to_ned(v)


def frd_to_flu(v: np.ndarray) -> np.ndarray:
    """A body vector from FRD to FLU."""
    return world_to_ned(v)


@kernel
def frd_of_flu(x: float, y: float, z: float) -> tuple[float, float, float]:
    """flu_to_frd for three floats, without numpy (the 500 Hz command path)."""
    return x, -y, -z


@kernel
def body_rates_of_yaw_rate(phi: float, theta: float, psidot: float) -> tuple[float, float, float]:
    """The body rates (FLU) at attitude (phi, theta) of a pure Euler yaw rate psidot: omega = W(eta) (0, 0, psidot),
    the rates of a vehicle holding its roll and pitch while it turns."""
    cth = math.cos(theta)
    return -math.sin(theta) * psidot, math.sin(phi) * cth * psidot, math.cos(phi) * cth * psidot


@kernel
def quat_ned_of_euler_world(phi: float, theta: float, psi: float) -> tuple[float, float, float, float]:
    """The quaternion of FRD in NED for an attitude of FLU in W, as floats, without numpy.

    Same as quat_world_to_ned(quat_from_euler(phi, theta, psi)): the pi rotation about x
    maps (w, x, y, z) to (w, x, -y, -z), i.e. the NED Euler angles (phi, -theta, -psi)."""
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    w = cr * cp * cy + sr * sp * sy
    x = sr * cp * cy - cr * sp * sy
    y = cr * sp * cy + sr * cp * sy
    z = cr * cp * sy - sr * sp * cy
    return w, x, -y, -z


@kernel
def euler_world_of_quat_ned(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """The attitude of FLU in W (phi, theta, psi) of a unit quaternion of FRD in NED, as floats:
    euler_from_quat(quat_ned_to_world(q)) without numpy."""
    y, z = -y, -z
    phi = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    theta = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    psi = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return phi, theta, psi


def euler_world_to_ned(phi: float, theta: float, psi: float) -> tuple[float, float, float]:
    """Attitude of FLU in W -> attitude of FRD in NED (MAVLink's ATTITUDE)."""
    return phi, -theta, -psi


def euler_ned_to_world(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    """Attitude of FRD in NED -> attitude of FLU in W."""
    return roll, -pitch, -yaw


def quat_world_to_ned(q: np.ndarray) -> np.ndarray:
    """Quaternion of FLU->W to quaternion of FRD->NED.

    With P = diag(1, -1, -1) (a rotation of pi about x), R_ned = P R_w P.
    Conjugating by a pi-rotation about x flips the sign of the y and z parts.
    """
    return np.array([q[0], q[1], -q[2], -q[3]], dtype=float)


def quat_ned_to_world(q: np.ndarray) -> np.ndarray:
    """Quaternion of FRD->NED to quaternion of FLU->W."""
    return quat_world_to_ned(q)


def mocap_yup_to_world(v: np.ndarray) -> np.ndarray:
    """A position from a y-up motion-capture frame (x_m, y_m, z_m) to W."""
    return np.array([v[0], -v[2], v[1]], dtype=float)


def world_to_mocap_yup(v: np.ndarray) -> np.ndarray:
    """A position from W to a y-up motion-capture frame."""
    return np.array([v[0], v[2], -v[1]], dtype=float)


def quat_mocap_yup_to_world(q: np.ndarray) -> np.ndarray:
    """Orientation reported in a y-up mocap frame -> body (FLU) in W.

    The mocap frame is W rotated by +pi/2 about x (W = A . m with A mapping
    (x_m, y_m, z_m) -> (x_m, -z_m, y_m)); a body defined FLU in W whose mocap
    rigid body was created aligned with the mocap axes at zero pose follows
    q_w = q_A * q_m * q_A^-1.
    """
    s = math.sqrt(0.5)
    qa = np.array([s, s, 0.0, 0.0])  # rotation of +pi/2 about x
    return quat_multiply(quat_multiply(qa, np.asarray(q, dtype=float)), _qconj(qa))


def quat_world_to_mocap_yup(q: np.ndarray) -> np.ndarray:
    """Inverse of quat_mocap_yup_to_world."""
    s = math.sqrt(0.5)
    qa = np.array([s, s, 0.0, 0.0])
    return quat_multiply(quat_multiply(_qconj(qa), np.asarray(q, dtype=float)), qa)


MOCAP_AXES = ("y-up", "z-up")


def mocap_to_world(axes: str, position, quat_xyzw) -> tuple[np.ndarray, np.ndarray]:
    """A rigid body's pose as a motion-capture system streams it -> (position in W, quaternion (w, x, y, z)
    of FLU -> W). `axes`: "y-up" (Motive's default, see above) or "z-up" (x, y the lab's horizontal axes,
    z up: W itself). NatNet sends quaternions as (x, y, z, w); the reorder happens here too."""
    q = np.array([quat_xyzw[3], quat_xyzw[0], quat_xyzw[1], quat_xyzw[2]], dtype=float)
    p = np.asarray(position, dtype=float)
    if axes == "y-up":
        return mocap_yup_to_world(p), quat_mocap_yup_to_world(q)
    if axes == "z-up":
        return p.copy(), q
    raise ValueError(f"mocap axes {axes!r}: not one of {MOCAP_AXES}")


def world_to_mocap(axes: str, position, quat_wxyz) -> tuple[np.ndarray, tuple[float, float, float, float]]:
    """Inverse of mocap_to_world: (position in the mocap axes, quaternion (x, y, z, w))."""
    p = np.asarray(position, dtype=float)
    q = np.asarray(quat_wxyz, dtype=float)
    if axes == "y-up":
        p, q = world_to_mocap_yup(p), quat_world_to_mocap_yup(q)
    elif axes != "z-up":
        raise ValueError(f"mocap axes {axes!r}: not one of {MOCAP_AXES}")
    return p, (float(q[1]), float(q[2]), float(q[3]), float(q[0]))


@kernel
def quat_product(aw, ax, ay, az, bw, bx, by, bz) -> tuple[float, float, float, float]:
    """The Hamilton product a b of two quaternions (w, x, y, z) (the compiled form; quat_multiply is its
    array face)."""
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.array(quat_product(*(float(v) for v in a), *(float(v) for v in b)))


def _qconj(q: np.ndarray) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]])


# Local tangent plane <-> geodetic, for GLOBAL_POSITION_INT / HOME_POSITION around a
# configured origin. A lab spans metres: the flat-earth form on the WGS84
# ellipsoid's local radii is exact to well under a millimetre there.
_WGS84_A = 6378137.0
# The geodetic position given to the lab's origin unless a flag says otherwise (sitl's home, the EKF
# origin vision-forwarder sets, ardupilot-mocap's reference): ArduPilot SITL's default home, so a run
# against the real SITL binary and one against sitl share one frame. [lat deg, lon deg, alt m AMSL]
LAB_ORIGIN = (-35.363261, 149.165230, 584.0)
_WGS84_E2 = 6.69437999014e-3


def ned_to_geodetic(origin_lat_deg: float, origin_lon_deg: float, origin_alt_m: float,
                    ned: np.ndarray) -> tuple[float, float, float]:
    """(lat deg, lon deg, alt m above the origin's datum) of a NED offset [m] from the origin."""
    lat0 = math.radians(origin_lat_deg)
    s = math.sin(lat0)
    r_meridian = _WGS84_A * (1 - _WGS84_E2) / (1 - _WGS84_E2 * s * s) ** 1.5
    r_normal = _WGS84_A / math.sqrt(1 - _WGS84_E2 * s * s)
    lat = origin_lat_deg + math.degrees(float(ned[0]) / r_meridian)
    lon = origin_lon_deg + math.degrees(float(ned[1]) / (r_normal * math.cos(lat0)))
    return lat, lon, origin_alt_m - float(ned[2])


def geodetic_to_ned(origin_lat_deg: float, origin_lon_deg: float, origin_alt_m: float,
                    lat_deg: float, lon_deg: float, alt_m: float) -> np.ndarray:
    """The NED offset [m] of (lat, lon, alt) from the origin: the inverse of ned_to_geodetic."""
    lat0 = math.radians(origin_lat_deg)
    s = math.sin(lat0)
    r_meridian = _WGS84_A * (1 - _WGS84_E2) / (1 - _WGS84_E2 * s * s) ** 1.5
    r_normal = _WGS84_A / math.sqrt(1 - _WGS84_E2 * s * s)
    return np.array([math.radians(lat_deg - origin_lat_deg) * r_meridian,
                     math.radians(lon_deg - origin_lon_deg) * r_normal * math.cos(lat0),
                     origin_alt_m - alt_m])
