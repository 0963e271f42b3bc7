"""What differs between the autopilots the outer loop commands: ArduPilot's Copter and PX4.

Both take SET_ATTITUDE_TARGET from a companion computer, but each in a mode of
its own, numbered its own way, and each reads the message its own way. One
record a family (AutopilotDialect) says what the outer loop's MAVLink side
needs to know of it: the heartbeat's autopilot type that names it, the custom
mode the attitude targets are flown in and the one that lands, how
MAV_CMD_DO_SET_MODE carries a mode, the modes' names, and how its
parameters travel.

- ArduCopter (docs/ARCHITECTURE.md): GUIDED_NOGPS (custom mode 20) and LAND
  (9), DO_SET_MODE param2 = the custom mode number; setpoints are taken once
  in the mode.
- PX4 (its commander's px4_custom_mode.h and MAV_CMD_DO_SET_MODE handling, at
  release/1.14): the heartbeat's custom_mode packs a main mode in bits 16-23
  and a sub mode in bits 24-31; DO_SET_MODE takes them apart (param2 main,
  param3 sub). Attitude targets are flown in OFFBOARD (main 6), which PX4
  enters only while offboard setpoints arrive (at least 2 Hz, within
  COM_OF_LOSS_T); it lands in AUTO.LAND (main 4, sub 6). Its PARAM_VALUEs
  carry an integer parameter's bytes in the float field.

A heartbeat from any other autopilot type is refused (UnknownAutopilot): the
outer loop flies only what it knows the rules of.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass, field

from bridge.mavlink_v2 import mavutil

M = mavutil.mavlink

# ArduCopter's mode numbers (ArduCopter/mode.h), the ones this project flies or reports
ARDUCOPTER_STABILIZE, ARDUCOPTER_GUIDED, ARDUCOPTER_LAND, ARDUCOPTER_GUIDED_NOGPS = 0, 4, 9, 20

# PX4's main and AUTO sub modes (src/modules/commander/px4_custom_mode.h)
PX4_MAIN_MANUAL, PX4_MAIN_ALTCTL, PX4_MAIN_POSCTL, PX4_MAIN_AUTO, PX4_MAIN_ACRO, PX4_MAIN_OFFBOARD, \
    PX4_MAIN_STABILIZED = range(1, 8)
PX4_AUTO_READY, PX4_AUTO_TAKEOFF, PX4_AUTO_LOITER, PX4_AUTO_MISSION, PX4_AUTO_RTL, PX4_AUTO_LAND = range(1, 7)


# MAV_PARAM_TYPE of the integer types, and how their bytes read
_BYTEWISE_FORMATS = {M.MAV_PARAM_TYPE_UINT8: "<B", M.MAV_PARAM_TYPE_INT8: "<b", M.MAV_PARAM_TYPE_UINT16: "<H",
                     M.MAV_PARAM_TYPE_INT16: "<h", M.MAV_PARAM_TYPE_UINT32: "<I", M.MAV_PARAM_TYPE_INT32: "<i"}


class UnknownAutopilot(ValueError):
    """A heartbeat from an autopilot family the outer loop has no dialect for."""


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """The heartbeat's custom_mode of PX4 main mode `main`, sub mode `sub`."""
    return (main & 0xFF) << 16 | (sub & 0xFF) << 24


def px4_main_sub(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a PX4 heartbeat's custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


@dataclass(frozen=True)
class AutopilotDialect:
    name: str
    autopilot: int                    # HEARTBEAT.autopilot (MAV_AUTOPILOT) that names the family
    flown_mode: int                   # the heartbeat's custom_mode while attitude targets are flown
    land_mode: int                    # ... while the vehicle lands itself
    # PARAM_VALUE carries an integer parameter's bits in its float (PX4: MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_
    # BYTEWISE), not its value cast to float (ArduPilot)
    params_bytewise: bool
    mode_names: dict[int, str] = field(default_factory=dict)

    def param_value(self, value: float, param_type: int) -> float:
        """A PARAM_VALUE's value as the number the parameter holds."""
        if not self.params_bytewise or param_type not in _BYTEWISE_FORMATS:
            return value
        # the float's four bytes, little-endian as MAVLink sends them, read as the integer type they hold
        # (a NaN's payload survives float32 -> float -> float32 on these machines; no integer PX4 sets is one)
        raw = struct.pack("<f", value)
        fmt = _BYTEWISE_FORMATS[param_type]
        return float(struct.unpack_from(fmt, raw)[0])

    def param_wire(self, value: float, param_type: int) -> float:
        """The float PARAM_VALUE carries for a parameter holding `value`: param_value's inverse (the vehicle's end)."""
        if not self.params_bytewise or param_type not in _BYTEWISE_FORMATS:
            return value
        raw = struct.pack(_BYTEWISE_FORMATS[param_type], int(value)).ljust(4, b"\0")
        return struct.unpack("<f", raw)[0]

    def custom_mode_of(self, param2: float, param3: float) -> int:
        """The custom mode MAV_CMD_DO_SET_MODE's param2 and param3 ask for (set_mode_params' inverse); the params
        are finite (the caller checks)."""
        if self.autopilot == M.MAV_AUTOPILOT_PX4:
            return px4_custom_mode(int(param2), int(param3))
        return int(param2)

    def set_mode_params(self, custom_mode: int) -> tuple[float, float, float]:
        """MAV_CMD_DO_SET_MODE's param1..param3 asking for custom_mode."""
        if self.autopilot == M.MAV_AUTOPILOT_PX4:
            main, sub = px4_main_sub(custom_mode)
            return float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main), float(sub)
        return float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(custom_mode), 0.0

    def mode_name(self, custom_mode: int) -> str:
        """The mode's name as the autopilot's ground stations print it, or its number."""
        return self.mode_names.get(custom_mode, f"{self.name} mode {custom_mode:#x}" if custom_mode > 255
                                   else f"{self.name} mode {custom_mode}")


ARDUPILOT = AutopilotDialect(
    "ArduCopter", M.MAV_AUTOPILOT_ARDUPILOTMEGA, ARDUCOPTER_GUIDED_NOGPS, ARDUCOPTER_LAND, False,
    {ARDUCOPTER_STABILIZE: "STABILIZE", ARDUCOPTER_GUIDED: "GUIDED", ARDUCOPTER_LAND: "LAND",
     ARDUCOPTER_GUIDED_NOGPS: "GUIDED_NOGPS"})

PX4 = AutopilotDialect(
    "PX4", M.MAV_AUTOPILOT_PX4, px4_custom_mode(PX4_MAIN_OFFBOARD), px4_custom_mode(PX4_MAIN_AUTO, PX4_AUTO_LAND),
    True,
    {px4_custom_mode(PX4_MAIN_MANUAL): "MANUAL", px4_custom_mode(PX4_MAIN_ALTCTL): "ALTCTL",
     px4_custom_mode(PX4_MAIN_POSCTL): "POSCTL", px4_custom_mode(PX4_MAIN_ACRO): "ACRO",
     px4_custom_mode(PX4_MAIN_OFFBOARD): "OFFBOARD", px4_custom_mode(PX4_MAIN_STABILIZED): "STABILIZED",
     **{px4_custom_mode(PX4_MAIN_AUTO, sub): f"AUTO.{name}" for sub, name in (
         (PX4_AUTO_READY, "READY"), (PX4_AUTO_TAKEOFF, "TAKEOFF"), (PX4_AUTO_LOITER, "LOITER"),
         (PX4_AUTO_MISSION, "MISSION"), (PX4_AUTO_RTL, "RTL"), (PX4_AUTO_LAND, "LAND"))}})

DIALECTS = {d.autopilot: d for d in (ARDUPILOT, PX4)}


def dialect_of(autopilot: int) -> AutopilotDialect:
    """The dialect of a heartbeat's autopilot type; UnknownAutopilot for any other."""
    try:
        return DIALECTS[autopilot]
    except KeyError:
        enum = M.enums["MAV_AUTOPILOT"]
        name = enum[autopilot].name if autopilot in enum else str(autopilot)
        known = ", ".join(f"{d.name} ({enum[a].name})" for a, d in DIALECTS.items())
        raise UnknownAutopilot(f"the vehicle's heartbeat says autopilot {name}: this outer loop knows {known} only, "
                               "and will not guess another's modes") from None
