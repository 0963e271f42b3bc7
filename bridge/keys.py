"""Zenoh key expressions: one place that spells them.

Every key is `{prefix}/{vehicle}/...`: the prefix separates labs or test runs
sharing a router, the vehicle id separates vehicles flying at once, so several
`sitl` / `outer-loop` pairs can share one Zenoh network without crosstalk.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

DEFAULT_PREFIX = "qball"
_ID = re.compile(r"^[A-Za-z0-9_\-]+(/[A-Za-z0-9_\-]+)*$")


def _check(name: str, what: str) -> str:
    # No wildcards or empty chunks: a publisher's key must name one thing.
    if not _ID.match(name):
        raise ValueError(f"{what} {name!r} must be letters, digits, '_' or '-' (chunks joined by '/')")
    return name


DEFAULT_VEHICLE_NAME = "qball2"


def default_vehicle_id(instance: int = 0) -> str:
    """The vehicle id every program takes when none is given: one default for all of them (sitl's --instance N
    is qball2_N), whatever profile a vehicle flies, so that a flight's programs meet on one key without a flag."""
    return f"{DEFAULT_VEHICLE_NAME}_{instance}"


@dataclass(frozen=True)
class VehicleKeys:
    vehicle: str = default_vehicle_id()
    prefix: str = DEFAULT_PREFIX

    def __post_init__(self):
        _check(self.prefix, "key prefix")
        _check(self.vehicle, "vehicle id")

    @property
    def root(self) -> str:
        return f"{self.prefix}/{self.vehicle}"

    @property
    def mocap_pose(self) -> str:
        """Measured poses (emulated or from a real mocap system), bridge.pose_codec."""
        return f"{self.root}/mocap/pose"

    @property
    def truth_pose(self) -> str:
        """The simulator's ground truth, same codec with FLAG_TRUTH."""
        return f"{self.root}/truth/pose"

    @property
    def sitl_status(self) -> str:
        return f"{self.root}/sitl/status"

    @property
    def outer_loop_status(self) -> str:
        return f"{self.root}/outer_loop/status"

    @property
    def outer_loop_plan(self) -> str:
        """The flight plan's trajectory zero, bridge.plan_epoch (scenario events are timed from it)."""
        return f"{self.root}/outer_loop/plan"

    @property
    def mocap_status(self) -> str:
        return f"{self.root}/mocap/status"

    def telemetry(self, topic: str) -> str:
        """Telemetry bridged from MAVLink, e.g. telemetry('attitude')."""
        return f"{self.root}/telemetry/{_check(topic, 'topic')}"
