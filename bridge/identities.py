"""Who is who on the autopilot's MAVLink: the ids, chosen for the failsafe and for MAV_OPTIONS bit 0.

ArduCopter's ground-station failsafe (FS_GCS_ENABLE) watches the HEARTBEATs of
one system id only, MAV_GCS_SYSID (SYSID_MYGCS before 4.7). The program whose
loss must land the vehicle is outer-loop, so the run-book
(bridge/lab/ardupilot_runbook.toml) sets MAV_GCS_SYSID to outer-loop's id
(245): nothing else may heartbeat under it, or a dead outer-loop would be
masked. With MAV_OPTIONS bit 0 (the run-book sets it: a vehicle that flies only
its commander's commands) ArduCopter hears only that system and its own
(GCS_MAVLINK::accept_packet), so the other companion programs, vision-forwarder
and telemetry-bridge, speak as components of the vehicle's own system, as a
companion computer does (their --source-system default: the vehicle's id, from
its heartbeat). The operator's ground station keeps its usual 255
(MAVProxy's, QGroundControl's default): it sees what the vehicle streams and
commands nothing (the safety pilot has the radio).
"""
from __future__ import annotations

SYSTEM_IDS = {
    "outer-loop": 245,
}
GROUND_STATION_SYSID = 255   # the operator's, by the ground stations' own default


def companion_system(chosen: int | None, vehicle_sysid: int, prog: str) -> int:
    """The system id a companion program speaks under: `chosen` (its --source-system), else the vehicle's
    own; never outer-loop's (it would mask outer-loop's heartbeat for the ground-station failsafe)."""
    sysid = vehicle_sysid if chosen is None else chosen
    if sysid == SYSTEM_IDS["outer-loop"]:
        raise ValueError(f"{prog}: system id {sysid} is outer-loop's (MAV_GCS_SYSID): a live {prog} would mask a dead "
                         "outer-loop; pick another --source-system")
    return sysid
