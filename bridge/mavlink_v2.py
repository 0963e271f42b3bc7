"""pymavlink's mavutil, set up once for what every program here speaks: MAVLink 2, ArduPilot's dialect.

    from bridge.mavlink_v2 import mavutil

mavutil reads two environment variables when it is first imported. MAVLINK20 picks the wire version of
its default dialect module; without it mavutil starts on MAVLink 1 and switches on the first v2 frame.
MAVLINK_DIALECT names that module; without it mavutil loads `all`, every dialect pymavlink ships merged
(0.6 s of import, and generated source the venv's byte-compile leaves out). ArduPilot speaks
`ardupilotmega` (common plus its own messages), the dialect the rest of the project imports directly,
so that is the default here; a user's own MAVLINK_DIALECT still wins.
"""
from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("MAVLINK_DIALECT", "ardupilotmega")
from pymavlink import mavutil  # noqa: E402  (the environment first)

__all__ = ["mavutil"]
