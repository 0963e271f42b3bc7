"""The vehicle's parameters, as the MAVLink parameter protocol serves them.

ArduPilot's names and units where ArduPilot has the concept (so a client or
an outer loop written for ArduCopter reads the same thing here), QB_* names
for what is this vehicle's own. Every parameter has a type, a range and a
note; a PARAM_SET outside the range, of a read-only parameter, or non-finite
is refused and answered with the unchanged value, as ArduPilot does.

Values on the wire are floats: ArduPilot sends an integer parameter's value
converted to float (not its bytes reinterpreted), and so do we.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mav

from bridge.actuator_target import DirectScale
from bridge.attitude_target import ClimbScale

INT8 = mav.MAV_PARAM_TYPE_INT8
INT16 = mav.MAV_PARAM_TYPE_INT16
INT32 = mav.MAV_PARAM_TYPE_INT32
REAL32 = mav.MAV_PARAM_TYPE_REAL32

# GUID_OPTIONS bit 3 (value 8): SET_ATTITUDE_TARGET's thrust is collective thrust, not a climb rate.
GUID_OPTIONS_THRUST_AS_THRUST = 1 << 3
MAV_OPTIONS_GCS_SYSID_ENFORCE = 1 << 0   # ArduPilot's GCS::Option::GCS_SYSID_ENFORCE
FORCE_ARM_MAGIC = 21196  # param2 of MAV_CMD_COMPONENT_ARM_DISARM that skips checks (ArduPilot)


@dataclass(frozen=True)
class ParamSpec:
    name: str
    default: float
    ptype: int
    lo: float
    hi: float
    note: str
    read_only: bool = False


class SetRefused(ValueError):
    pass


def vehicle_params(profile, sysid: int = 1, direct_enabled: bool = False) -> list[ParamSpec]:
    """The parameter table of a vehicle built from its profile (sitl.vehicle_profile)."""
    lim = profile.values["limits"]
    scale = profile.values["command_scale"]
    up_cm = lim["climb_up_max_m_s"] * 100.0
    dn_cm = lim["climb_down_max_m_s"] * 100.0
    fmax = profile.values["rotors"]["force_max_n"]
    yaw_max = profile.values["rotors"]["yaw_torque_max_nm"]
    arm = profile.values["body"]["arm_length_m"]
    tilt_cdeg = math.degrees(lim["tilt_max_rad"]) * 100.0
    vertical = profile.values.get("vertical")
    if vertical is not None:
        # An ArduCopter-class autopilot: its climb's acceleration limit, and no QBall command scale (the
        # QB_PITCH_MAX ... of (7)-(10) are the QBall firmware's; ArduCopter has none).
        tail = [ParamSpec("WPNAV_ACCEL_Z", vertical["accel_max_m_s2"] * 100.0, REAL32, 50, 500,
                          "the climb's acceleration limit [cm/s/s]", True),
                ParamSpec("ATC_INPUT_TC", profile.values["embedded"]["input_tc_s"], REAL32, 0, 1,
                          "attitude target shaping time constant [s]", True)]
    else:
        tail = [
            ParamSpec("QB_PITCH_MAX", scale["pitch_max_rad"], REAL32, 0, 10, "theta_max of (8) [rad]", True),
            ParamSpec("QB_ROLL_MAX", scale["roll_max_rad"], REAL32, 0, 10, "phi_max of (7) [rad]", True),
            ParamSpec("QB_CLIMB_MAX", scale["climb_max_m_s"], REAL32, 0, 100, "zdot_max of (9) [m/s]", True),
            ParamSpec("QB_YAWRATE_MAX", scale["yaw_rate_max_rad_s"], REAL32, 0, 100, "psidot_max of (10) [rad/s]",
                      True),
        ]
    return [
        # ArduPilot 4.7's names (SYSID_THISMAV, SYSID_MYGCS and SYSID_ENFORCE before it)
        ParamSpec("MAV_SYSID", sysid, INT16, 1, 255, "MAVLink system id (takes effect at restart)", True),
        ParamSpec("MAV_GCS_SYSID", 255, INT16, 1, 255, "ground station system id"),
        ParamSpec("MAV_OPTIONS", 0, INT16, 0, 2 ** 15 - 1,
                  "bit 0 (1): accept MAVLink only from MAV_GCS_SYSID and this vehicle's own system"),
        ParamSpec("FRAME_CLASS", 1, INT8, 1, 1, "1 = quad", True),
        ParamSpec("FRAME_TYPE", 0, INT8, 0, 0, "0 = plus", True),
        ParamSpec("SCHED_LOOP_RATE", profile.rate_hz, INT16, 50, 2000, "embedded loop rate [Hz]", True),
        ParamSpec("ANGLE_MAX", round(tilt_cdeg), INT16, 1000, 8000,
                  "lean limit [cdeg]: the profile's physical limit; in GUIDED the sender clamps", True),
        # The climb-rate scale of SET_ATTITUDE_TARGET's thrust. ArduPilot's range is
        # 10..1000 cm/s; the vehicle still clamps what it flies to its physical limits.
        ParamSpec("WPNAV_SPEED_UP", up_cm, REAL32, 10, 1000, "climb rate at thrust 1 [cm/s]"),
        ParamSpec("WPNAV_SPEED_DN", dn_cm, REAL32, 10, 500, "descent rate at thrust 0 [cm/s]"),
        ParamSpec("GUID_TIMEOUT", profile.values["embedded"]["guid_timeout_s"], REAL32, 0.1, 5.0,
                  "no setpoint this long [s]: level, hold the altitude"),
        ParamSpec("GUID_OPTIONS", 0, INT32, 0, 2 ** 16 - 1, "bit 3 (8): thrust is collective thrust"),
        ParamSpec("LAND_SPEED", 50, INT16, 30, 200, "LAND descent rate [cm/s]"),
        ParamSpec("DISARM_DELAY", 10, INT8, 0, 127, "disarm after this long landed without a climb [s]; 0 = never"),
        ParamSpec("ARMING_CHECK", 1, INT32, 0, 2 ** 20, "0 = skip pre-arm checks"),
        # External navigation as ArduPilot sets it up for motion capture (bridge.external_nav checks these
        # on a real autopilot). The simulated autopilot flies on the simulator's state whatever they say;
        # it counts external poses and measures them against its truth.
        ParamSpec("AHRS_EKF_TYPE", 3, INT8, 0, 11, "3 = EKF3"),
        ParamSpec("EK3_ENABLE", 1, INT8, 0, 1, "EKF3 on"),
        ParamSpec("EK3_SRC1_POSXY", 6, INT8, 0, 6, "horizontal position source: 6 = ExternalNAV"),
        ParamSpec("EK3_SRC1_POSZ", 6, INT8, 0, 6, "height source: 1 = baro, 6 = ExternalNAV"),
        ParamSpec("EK3_SRC1_VELXY", 6, INT8, 0, 6, "horizontal velocity source: 0 = none, 6 = ExternalNAV"),
        ParamSpec("EK3_SRC1_VELZ", 6, INT8, 0, 6, "vertical velocity source: 0 = none, 6 = ExternalNAV"),
        ParamSpec("EK3_SRC1_YAW", 6, INT8, 0, 8, "yaw source: 6 = ExternalNAV"),
        ParamSpec("VISO_TYPE", 1, INT8, 0, 3, "visual odometry: 1 = MAVLink"),
        ParamSpec("GPS1_TYPE", 0, INT8, 0, 26, "0 = no GPS"),
        ParamSpec("QB_DIRECT_ENABLE", 1 if direct_enabled else 0, INT8, 0, 1,
                  "1 = accept SET_ACTUATOR_CONTROL_TARGET (thrust and torques, no embedded controller)"),
        # Full scale of SET_ACTUATOR_CONTROL_TARGET (bridge.actuator_target), from the rotors.
        ParamSpec("QB_DIR_F_MAX", 4 * fmax, REAL32, 0, 1e4, "thrust at throttle 1 [N]", True),
        ParamSpec("QB_DIR_TRP_MAX", arm * fmax, REAL32, 0, 1e3, "roll/pitch torque at control 1 [N m]", True),
        ParamSpec("QB_DIR_TY_MAX", 2 * yaw_max, REAL32, 0, 1e3, "yaw torque at control 1 [N m]", True),
        ParamSpec("QB_YAW_TC", 0.5, REAL32, 0.05, 10.0,
                  "time constant [s] pulling the yaw target to SET_ATTITUDE_TARGET's absolute yaw"),
    ] + tail


class ParamStore:
    """Current values by name, in the table's order (the index of PARAM_VALUE)."""

    def __init__(self, specs: list[ParamSpec]):
        self.specs = {s.name: s for s in specs}
        self.names = [s.name for s in specs]
        self.values = {s.name: float(s.default) for s in specs}

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def __len__(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        return self.names.index(name)

    def set(self, name: str, value: float) -> float:
        """Set name to value (rounded for integer types); SetRefused says why it is not."""
        spec = self.specs.get(name)
        if spec is None:
            raise SetRefused(f"unknown parameter {name!r}")
        if spec.read_only:
            raise SetRefused(f"{name} is read-only")
        if not math.isfinite(value):
            raise SetRefused(f"{name}: non-finite value")
        if spec.ptype != REAL32:
            value = float(round(value))
        if not spec.lo <= value <= spec.hi:
            raise SetRefused(f"{name}: {value:g} outside [{spec.lo:g}, {spec.hi:g}]")
        self.values[name] = float(value)
        return self.values[name]


# ArduPilot's longest parameter name (AP_MAX_NAME_SIZE): a longer one is no parameter of any ArduPilot.
NAME_MAX = 16


class ParamFileError(ValueError):
    """Every refused line of a parameter file, each as FILE:LINE: why."""


def read_param_file(path) -> list[tuple[int, str, float]]:
    """(line number, NAME, value) of an ArduPilot-format parameter file (.parm, .param, MAVProxy's `param
    save`), split as ArduPilot's AP_Param::parse_param_line splits a defaults file: a line whose first
    character is '#' is a comment, the name and value are separated by any of ", =\\t", and a third word
    may be @READONLY (ArduPilot's mark for a value the vehicle keeps; here every loaded value may still be
    set over MAVLink, so it is accepted and noted). Stricter than ArduPilot, which skips what it cannot
    read: a garbled line, a name longer than 16 characters or a value that is not a finite number is an
    error, all of them reported at once (ParamFileError), because a skipped line is a setting the flight
    silently lacks. A missing or unreadable file raises OSError."""
    rows, errors = _parse_param_file(path)
    if errors:
        raise ParamFileError("\n".join(errors))
    return rows


def _parse_param_file(path) -> tuple[list[tuple[int, str, float]], list[str]]:
    """read_param_file's rows and its errors (FILE:LINE: why), both."""
    rows, errors = [], []
    try:
        with open(path, encoding="utf-8", errors="strict") as f:
            lines = f.read().splitlines()
    except UnicodeDecodeError as e:
        return [], [f"{path}: not text ({e.reason} at byte {e.start})"]
    for n, raw in enumerate(lines, 1):
        if raw.startswith("#") or not raw.strip():
            continue
        words = [w for w in re.split(r"[, =\t]+", raw.strip()) if w]
        if len(words) == 3 and words[2] == "@READONLY":
            words = words[:2]
        if len(words) != 2:
            errors.append(f"{path}:{n}: {raw.strip()!r}: expected NAME VALUE")
            continue
        name, text = words
        if len(name) > NAME_MAX or not re.fullmatch(r"[A-Z][A-Z0-9_]*", name):
            errors.append(f"{path}:{n}: {name!r} is no parameter name (A-Z, 0-9, _; at most {NAME_MAX})")
            continue
        try:
            value = float(text)
        except ValueError:
            errors.append(f"{path}:{n}: {name}: {text!r} is not a number")
            continue
        if not math.isfinite(value):
            errors.append(f"{path}:{n}: {name}: {text!r} is not finite")
            continue
        rows.append((n, name, value))
    return rows, errors


def load_param_files(store: ParamStore, paths) -> list[str]:
    """Each file's values set in order (a later file, or a later line, wins, as ArduPilot's --defaults list
    does); every unknown name, read-only parameter or out-of-range value is refused with its file and line,
    all at once, and nothing is set unless every line of every file is good. Returns one line per file
    (what it set), for the start-up log."""
    parsed, errors = [], []
    trial = ParamStore(list(store.specs.values()))
    trial.values = dict(store.values)
    for path in paths:
        rows, bad = _parse_param_file(path)
        errors += bad
        for n, name, value in rows:
            try:
                trial.set(name, value)
            except SetRefused as e:
                errors.append(f"{path}:{n}: {e}")
        parsed.append((path, rows))
    if errors:
        raise ParamFileError("\n".join(errors))
    store.values = trial.values
    return [f"{path}: {len(rows)} parameters" for path, rows in parsed]


def parse_assignment(text: str) -> tuple[str, float]:
    """NAME=VALUE, as sitl --param takes it (the value checked by ParamStore.set)."""
    name, sep, value = text.partition("=")
    name = name.strip().upper()
    if not sep or not name:
        raise ValueError(f"{text!r}: expected NAME=VALUE")
    try:
        return name, float(value)
    except ValueError:
        raise ValueError(f"{text!r}: {value.strip()!r} is not a number") from None


def direct_scale(store: ParamStore) -> DirectScale:
    """The full scale of direct commands, as the QB_DIR_* parameters state it."""
    trp = store["QB_DIR_TRP_MAX"]
    return DirectScale(store["QB_DIR_F_MAX"], (trp, trp, store["QB_DIR_TY_MAX"]))


def climb_scale(store: ParamStore) -> ClimbScale:
    """SET_ATTITUDE_TARGET's climb-rate scale from WPNAV_SPEED_UP / _DN (cm/s -> m/s)."""
    return ClimbScale(store["WPNAV_SPEED_UP"] / 100.0, store["WPNAV_SPEED_DN"] / 100.0)
