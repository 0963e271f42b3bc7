"""Who is who on the autopilot's MAVLink: one system id per program, chosen for the failsafe.

ArduCopter's ground-station failsafe (FS_GCS_ENABLE) watches the HEARTBEATs of
one system id only, MAV_GCS_SYSID (SYSID_MYGCS before 4.7). The program whose
loss must land the vehicle is outer-loop, so the run-book
(bridge/lab/ardupilot_runbook.toml) sets MAV_GCS_SYSID to outer-loop's id, and
every other companion program heartbeats under an id of its own: a live
vision-forwarder must never look like a live outer-loop. The operator's
ground station keeps its usual 255 (MAVProxy's, QGroundControl's default),
which is nobody's here, so it cannot mask outer-loop either.
"""
from __future__ import annotations

SYSTEM_IDS = {
    "outer-loop": 245,
    "vision-forwarder": 246,
    "telemetry-bridge": 247,
}
GROUND_STATION_SYSID = 255   # the operator's, by the ground stations' own default
