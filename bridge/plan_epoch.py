"""The flight plan's trajectory zero on the wire: when trajectory time 0 is, in CLOCK_REALTIME.

Scenario events (a payload picked up, an impulse) are timed on the
trajectory's clock: "t = 15 s" means 15 s into the reference, wherever the
take-off and settling put its start. Only the outer loop knows that instant
(its take-off ends when the vehicle has climbed, not at a fixed time), so it
announces it on `{prefix}/{vehicle}/outer_loop/plan` once known, and again
every second for a simulator that joins late; `sitl` schedules the events
from it. The batch flight needs no message: its clock is the trajectory's.

Layout (little-endian, 24 bytes):
    magic b"QBPE", version u8 (1), 3 pad bytes,
    trajectory_zero_realtime_s f64 (CLOCK_REALTIME seconds), plan_id u32, pad u32.
plan_id tells one flight's plan from the next (a restarted outer loop draws a
new one), and binds the plan to the commander: anyone can publish on a Zenoh
key, so the outer loop also sends its plan_id over its MAVLink link (signed,
where signing is on) as NAMED_VALUE_INT PLAN_BINDING, once a second from
arming, and sitl takes a plan only when its id is the one the system that
armed it sent (a stranger's plan is refused and counted). Every field is
range-checked on decode; a bad message raises PlanEpochError with a fixed
reason word to count it by.
"""
from __future__ import annotations

import math
import struct
from typing import NamedTuple

MAGIC = b"QBPE"
PLAN_BINDING = "QB_PLAN"   # NAMED_VALUE_INT's name (10 characters at most) for the plan id
VERSION = 1
_LAYOUT = struct.Struct("<4sB3xdII")
SIZE = _LAYOUT.size
# A zero more than a day from the receiver's clock is not a plan for this flight.
MAX_CLOCK_DISTANCE_S = 86400.0


def binding_value(plan_id: int) -> int:
    """The plan id (u32) as NAMED_VALUE_INT's int32 carries it (the receiver masks it back to u32)."""
    return plan_id - (1 << 32) if plan_id >= 1 << 31 else plan_id


class PlanEpochError(ValueError):
    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


class PlanEpoch(NamedTuple):
    trajectory_zero_realtime_s: float
    plan_id: int


def encode(epoch: PlanEpoch) -> bytes:
    if not math.isfinite(epoch.trajectory_zero_realtime_s):
        raise ValueError("the trajectory zero must be finite")
    return _LAYOUT.pack(MAGIC, VERSION, float(epoch.trajectory_zero_realtime_s), int(epoch.plan_id) & 0xFFFFFFFF, 0)


def decode(data: bytes, now_realtime_s: float) -> PlanEpoch:
    """The message's epoch; PlanEpochError(size | magic | version | non_finite | clock_distance)."""
    if len(data) != SIZE:
        raise PlanEpochError("size")
    magic, version, zero, plan_id, _pad = _LAYOUT.unpack(data)
    if magic != MAGIC:
        raise PlanEpochError("magic")
    if version != VERSION:
        raise PlanEpochError("version")
    if not math.isfinite(zero):
        raise PlanEpochError("non_finite")
    if abs(zero - now_realtime_s) > MAX_CLOCK_DISTANCE_S:
        raise PlanEpochError("clock_distance")
    return PlanEpoch(zero, plan_id)
