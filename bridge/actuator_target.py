"""Direct thrust and body torques over SET_ACTUATOR_CONTROL_TARGET: both ends of the wire.

AMRC and ANNC command total thrust and body torques, bypassing the embedded
controller. The standard message for that is SET_ACTUATOR_CONTROL_TARGET,
control group 0 ("flight control"), whose first four controls are normalized
roll, pitch and yaw torque in the FRD body frame, in [-1, 1], and throttle in
[0, 1] (the MAVLink common set's and PX4's layout). The scale that turns them
into newtons and newton-metres is the vehicle's (its QB_DIR_* parameters):
a client reads it, never assumes it.

A field that is non-finite or outside its range is refused (RejectedControls),
not clipped: an out-of-range torque means the sender's scale is wrong.
Both ends are compiled kernels (encode_controls, decode_controls) the batch
loop flies as well.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bridge import frames
from bridge.kernel import kernel

CONTROL_GROUP_FLIGHT = 0
ROLL, PITCH, YAW, THROTTLE = 0, 1, 2, 3
_RANGE_SLACK = 1e-6  # a float32 round trip of exactly 1.0 must still pass


@dataclass(frozen=True)
class DirectScale:
    """What full scale means: thrust at throttle 1 [N]; torques at +-1, FRD axes [N m]."""

    thrust_max_n: float
    torque_max_nm: tuple[float, float, float]


class RejectedControls(ValueError):
    pass


@kernel
def encode_controls(thrust_n, tau_x, tau_y, tau_z, thrust_max_n, torque_max_nm, controls):
    """controls[0:4] of group 0 for a thrust [N] and FLU body torques [N m], saturated to full scale."""
    tau_frd = frames.frd_of_flu(tau_x, tau_y, tau_z)
    for axis in (ROLL, PITCH, YAW):
        controls[axis] = min(1.0, max(-1.0, tau_frd[axis] / torque_max_nm[axis]))
    controls[THROTTLE] = min(1.0, max(0.0, thrust_n / thrust_max_n))


@kernel
def decode_controls(controls, thrust_max_n, torque_max_nm, wrench):
    """wrench = (thrust [N], FLU body torques [N m]) from controls[0:4] of group 0; False (wrench untouched) for a
    non-finite or out-of-range control."""
    for k in range(4):
        if not math.isfinite(controls[k]):
            return False
    for axis in (ROLL, PITCH, YAW):
        if abs(controls[axis]) > 1.0 + _RANGE_SLACK:
            return False
    if not -_RANGE_SLACK <= controls[THROTTLE] <= 1.0 + _RANGE_SLACK:
        return False
    tau = frames.frd_of_flu(controls[ROLL] * torque_max_nm[ROLL], controls[PITCH] * torque_max_nm[PITCH],
                            controls[YAW] * torque_max_nm[YAW])   # the map is its own inverse
    wrench[0] = min(1.0, max(0.0, controls[THROTTLE])) * thrust_max_n
    wrench[1], wrench[2], wrench[3] = tau
    return True


def encode(thrust_n: float, torque_flu_nm, scale: DirectScale) -> list[float]:
    """The 8 controls of group 0 for a thrust [N] and FLU body torques [N m] (saturated to full scale)."""
    controls = np.zeros(8)
    encode_controls(float(thrust_n), float(torque_flu_nm[0]), float(torque_flu_nm[1]), float(torque_flu_nm[2]),
                    scale.thrust_max_n, np.asarray(scale.torque_max_nm, dtype=float), controls)
    return [float(v) for v in controls]


def decode(group: int, controls, scale: DirectScale) -> tuple[float, np.ndarray]:
    """(thrust [N], FLU body torques [N m]) from a SET_ACTUATOR_CONTROL_TARGET's fields."""
    if group != CONTROL_GROUP_FLIGHT:
        raise RejectedControls(f"control group {group} is not 0 (flight control)")
    c = np.array([float(v) for v in controls[:4]])
    wrench = np.zeros(4)
    if decode_controls(c, scale.thrust_max_n, np.asarray(scale.torque_max_nm, dtype=float), wrench):
        return float(wrench[0]), wrench[1:4].copy()
    if not np.all(np.isfinite(c)):
        raise RejectedControls("non-finite control")
    if np.any(np.abs(c[:3]) > 1.0 + _RANGE_SLACK):
        raise RejectedControls(f"torque controls {list(c[:3])} outside [-1, 1]")
    raise RejectedControls(f"throttle {c[THROTTLE]} outside [0, 1]")
