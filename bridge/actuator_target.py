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
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bridge import frames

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


def encode(thrust_n: float, torque_flu_nm, scale: DirectScale) -> list[float]:
    """The 8 controls of group 0 for a thrust [N] and FLU body torques [N m] (saturated to full scale)."""
    tau_frd = frames.flu_to_frd(np.asarray(torque_flu_nm, dtype=float))
    controls = [0.0] * 8
    for axis in (ROLL, PITCH, YAW):
        controls[axis] = float(min(1.0, max(-1.0, tau_frd[axis] / scale.torque_max_nm[axis])))
    controls[THROTTLE] = float(min(1.0, max(0.0, thrust_n / scale.thrust_max_n)))
    return controls


def decode(group: int, controls, scale: DirectScale) -> tuple[float, np.ndarray]:
    """(thrust [N], FLU body torques [N m]) from a SET_ACTUATOR_CONTROL_TARGET's fields."""
    if group != CONTROL_GROUP_FLIGHT:
        raise RejectedControls(f"control group {group} is not 0 (flight control)")
    c = [float(v) for v in controls[:4]]
    if not all(math.isfinite(v) for v in c):
        raise RejectedControls("non-finite control")
    if any(abs(v) > 1.0 + _RANGE_SLACK for v in c[:3]):
        raise RejectedControls(f"torque controls {c[:3]} outside [-1, 1]")
    if not -_RANGE_SLACK <= c[THROTTLE] <= 1.0 + _RANGE_SLACK:
        raise RejectedControls(f"throttle {c[THROTTLE]} outside [0, 1]")
    tau_frd = np.array([c[axis] * scale.torque_max_nm[axis] for axis in (ROLL, PITCH, YAW)])
    return min(1.0, max(0.0, c[THROTTLE])) * scale.thrust_max_n, frames.frd_to_flu(tau_frd)
