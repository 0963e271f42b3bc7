"""Vehicle profiles: the one reader of a profile file, for both programs.

A profile is a TOML file (bridge/vehicles/qball2.toml): the plant's physics, the
embedded controller's own nominal model and gains, the normalized-command scale
(7)-(10), the physical limits, and how the outer loop flies the vehicle (its
rate, its gain sets). Validation is strict (bridge.config). It lives in bridge
because `sitl` and `outer-loop` both read it: the simulator turns it into its
compiled models' parameters (sitl.vehicle_profile), the outer loop takes its
command scale, limits, rate and gain sets from it.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bridge.config import ConfigError, Flag, Num, OptionalTable, Text, TextTable, load

VEHICLES_DIR = Path(__file__).parent / "vehicles"
AUTOPILOTS = ("ardupilot", "px4")

_POS = Num(1e-6, 1e6)
_VEC3_POS = Num(1e-6, 1e6, length=3)

PROFILE_SCHEMA = {
    "name": Text(),
    # Whose MAVLink the vehicle speaks (bridge.autopilot_dialect): ArduCopter's (the QBall's firmware answers as
    # ArduCopter does) or PX4's (OFFBOARD, collective thrust: the sender closes the climb loop)
    "autopilot": Text(AUTOPILOTS),
    "body": {
        "mass_kg": Num(0.01, 100.0),
        "gravity_m_s2": Num(0.1, 30.0),
        "inertia_kg_m2": Num(1e-5, 100.0, length=3),
        "arm_length_m": Num(0.01, 5.0),
        "drag_per_s": Num(0.0, 10.0, length=3),
        "rot_damping_per_s": Num(0.0, 50.0, length=3),
    },
    "rotors": {
        "bandwidth_rad_s": Num(0.1, 1e4),
        "force_max_n": _POS,
        "yaw_torque_max_nm": _POS,
    },
    "embedded": {
        "mass_kg": Num(0.01, 100.0),
        "inertia_kg_m2": Num(1e-5, 100.0, length=3),
        "omega_roll_rad_s": Num(0.1, 500.0),
        "omega_pitch_rad_s": Num(0.1, 500.0),
        "xi_roll": Num(0.01, 20.0),
        "xi_pitch": Num(0.01, 20.0),
        "tau_climb_s": Num(0.001, 100.0),
        "tau_yaw_rate_s": Num(0.001, 100.0),
        "input_tc_s": Num(0.0, 10.0),
        "rate_hz": Num(10.0, 10000.0),
        # GUID_TIMEOUT's default: how long the last setpoint is flown without a new one, before the hold
        "guid_timeout_s": Num(0.1, 5.0),
    },
    "command_scale": {
        "pitch_max_rad": Num(1e-3, 10.0),
        "roll_max_rad": Num(1e-3, 10.0),
        "climb_max_m_s": Num(1e-3, 100.0),
        "yaw_rate_max_rad_s": Num(1e-3, 100.0),
    },
    "limits": {
        "tilt_max_rad": Num(1e-3, 1.4),
        "climb_up_max_m_s": Num(1e-3, 100.0),
        "climb_down_max_m_s": Num(1e-3, 100.0),
        "yaw_rate_max_rad_s": Num(1e-3, 100.0),
    },
    # An autopilot whose climb goes through a vertical position controller (ArduCopter's AC_PosControl
    # U axis in GUIDED_NOGPS) instead of the first-order climb loop (5): sitl flies it when present.
    "vertical": OptionalTable({
        "accel_max_m_s2": Num(0.1, 20.0),     # WPNAV_ACCEL_Z / 100
        "jerk_max_m_s3": Num(0.1, 100.0),     # PSC_JERK_Z
        "pos_p_per_s": Num(0.01, 20.0),       # PSC_POSZ_P
        "vel_p_per_s": Num(0.01, 50.0),       # PSC_VELZ_P
        "vel_i_per_s2": Num(0.0, 50.0),       # PSC_VELZ_I
        "accz_p": Num(0.0, 10.0),             # PSC_ACCZ_P (1/1000 throttle per cm/s/s)
        "accz_i": Num(0.0, 10.0),             # PSC_ACCZ_I
        "arming_delay_s": Num(0.0, 10.0),     # motors wait this long after arming before they spin up
        "spool_up_s": Num(0.0, 10.0),         # MOT_SPOOL_TIME: ground idle to full range
    }),
    # How the outer loop flies this vehicle: its rate, a gain set per scheme by the scheme's name (the names
    # are the law registry's, outer_loop/laws, checked there: this schema names no law), whether a scheme not
    # named flies its law's own default gain set, and why one refused is refused.
    "outer_loop": {
        "rate_hz": Num(10.0, 10000.0),
        # the take-off's plain climb on the ground grows this much per second (outer_loop.flight_plan)
        "liftoff_climb_ramp_m_s2": Num(0.0, 10.0),
        "law_defaults": Flag(),
        "refused_why": Text(),
        # ATTITUDE_TARGET's thrust is the climb the vehicle was sent (the QBall's firmware, sitl), not the
        # throttle its climb controller chose (ArduCopter): outer_loop.target_watch compares it then
        "target_thrust_is_sent": Flag(),
        "gains": TextTable(),
    },
    # The pose/accelerometer check's limits (outer_loop.inertial_check.SCALES), for a vehicle whose accelerometer
    # is noisier than the lab model's: the velocity gap per axis [m/s] allowed over a 1 s and a 4 s half-window,
    # set above the peaks of unspoofed flights of this vehicle (source says which). Absent: the check's own.
    "inertial_check": OptionalTable({
        "limits_1s_m_s": Num(0.05, 10.0, length=3),
        "limits_4s_m_s": Num(0.05, 20.0, length=3),
        "source": Text(),
    }),
    # The responses measured on the vehicle this profile describes (outer_loop.identify): sitl's emulation
    # is checked against them (tests/test_arducopter_profile.py).
    "measured": OptionalTable({
        "lean_lag_s": Num(0.0, 5.0),
        "climb_lag_s": Num(0.0, 10.0),
        "liftoff_delay_s": Num(0.0, 30.0),
        "source": Text(),
    }),
}


@dataclass(frozen=True)
class VehicleProfile:
    """A validated profile file."""

    path: str
    values: dict[str, Any]

    @property
    def name(self) -> str:
        return self.values["name"]

    @property
    def autopilot(self) -> str:
        """"ardupilot" or "px4" (AUTOPILOTS)."""
        return self.values["autopilot"]

    @property
    def vertical(self) -> dict | None:
        return self.values["vertical"]

    @property
    def inertial_scales(self) -> tuple | None:
        """outer_loop.inertial_check's scales for this vehicle, or None for the check's own."""
        limits = self.values["inertial_check"]
        if limits is None:
            return None
        return (1.0, tuple(limits["limits_1s_m_s"])), (4.0, tuple(limits["limits_4s_m_s"]))

    @property
    def rate_hz(self) -> float:
        """The vehicle's own loop rate [Hz] (the simulation's step)."""
        return self.values["embedded"]["rate_hz"]

    @property
    def outer_rate_hz(self) -> float:
        """The rate the outer loop flies this vehicle at [Hz] (outer-loop --rate, the batch control rate)."""
        return self.values["outer_loop"]["rate_hz"]


def resolve(name_or_path: str | Path, directory: Path, suffix: str = ".toml") -> Path:
    """A bare name is looked up in `directory`; anything else is a path."""
    text = str(name_or_path)
    if "/" not in text and not text.endswith(suffix):
        return directory / f"{text}{suffix}"
    return Path(text)


def load_profile(name_or_path: str | Path) -> VehicleProfile:
    path = resolve(name_or_path, VEHICLES_DIR)
    values = load(path, PROFILE_SCHEMA)
    # Ranges are checked per key; this is the one cross-key check: a vehicle
    # whose rotors cannot lift it is a typo, not a vehicle.
    hover = values["body"]["mass_kg"] * values["body"]["gravity_m_s2"]
    if 4 * values["rotors"]["force_max_n"] <= hover:
        raise ConfigError(f"{path}: rotors.force_max_n: four rotors cannot lift the mass")
    return VehicleProfile(str(path), values)
