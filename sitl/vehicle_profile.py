"""Vehicle profiles: load a profile file and turn it into the compiled models' parameters.

A profile is a TOML file (see vehicles/qball2.toml): the plant's physics, the
embedded controller's own nominal model and gains, the normalized-command scale
(7)-(10) and the physical limits. Validation is strict (bridge.config).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from bridge.config import ConfigError, Num, OptionalTable, Text, load

VEHICLES_DIR = Path(__file__).parent / "vehicles"

_POS = Num(1e-6, 1e6)
_VEC3_POS = Num(1e-6, 1e6, length=3)

PROFILE_SCHEMA = {
    "name": Text(),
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
    # What the outer loop flies this vehicle with: a gain set per scheme ("" = refused, refused_why says why).
    "outer_loop": {
        "ecpd": Text(), "grnn": Text(), "amrc": Text(), "annc": Text(),
        "amrc_embedded": Text(), "annc_embedded": Text(),
        "refused_why": Text(),
    },
    # The responses measured on the vehicle this profile describes (outer_loop.identify): sitl's emulation
    # is checked against them (tests/test_arducopter_profile.py).
    "measured": OptionalTable({
        "lean_lag_s": Num(0.0, 5.0),
        "climb_lag_s": Num(0.0, 10.0),
        "liftoff_delay_s": Num(0.0, 30.0),
        "source": Text(),
    }),
}


class PlantParams(NamedTuple):
    """The physical vehicle, as the compiled rigid-body model reads it (SI units)."""

    mass_kg: float
    gravity_m_s2: float
    inertia_kg_m2: np.ndarray        # (3,) body principal inertia
    arm_length_m: float
    drag_per_s: np.ndarray           # (3,) D_p/m, world axes, on air-relative velocity
    rot_damping_per_s: np.ndarray    # (3,) M^-1 D_eta, body axes
    rotor_bandwidth_rad_s: float
    rotor_force_max_n: float
    rotor_yaw_torque_per_n_m: float  # reaction torque per newton of thrust


class EmbeddedParams(NamedTuple):
    """The embedded controller (3)-(10): its nominal model, gains, scale and limits."""

    mass_kg: float
    gravity_m_s2: float
    inertia_kg_m2: np.ndarray        # (3,)
    omega_roll: float
    omega_pitch: float
    xi_roll: float
    xi_pitch: float
    tau_climb_s: float
    tau_yaw_rate_s: float
    # first-order shaping of the roll and pitch targets before (6) (ArduCopter's ATC_INPUT_TC); 0: none
    input_tc_s: float
    # normalized command scale (7)-(10), order of u: (pitch, roll, climb, yaw rate)
    scale: np.ndarray                # (4,)
    tilt_max_rad: float
    climb_up_max_m_s: float
    climb_down_max_m_s: float
    yaw_rate_limit_rad_s: float
    # mixer geometry (the firmware's own copy of the airframe)
    arm_length_m: float
    rotor_force_max_n: float
    rotor_yaw_torque_per_n_m: float


@dataclass(frozen=True)
class VehicleProfile:
    """A validated profile file."""

    path: str
    values: dict[str, Any]

    @property
    def name(self) -> str:
        return self.values["name"]

    @property
    def vertical(self) -> dict | None:
        return self.values["vertical"]

    @property
    def rate_hz(self) -> float:
        return self.values["embedded"]["rate_hz"]

    def plant(self, mass_scale: float = 1.0, inertia_scale=(1.0, 1.0, 1.0),
              drag_scale: float = 1.0, rotor_bandwidth_scale: float = 1.0) -> PlantParams:
        """Plant parameters, optionally departing from the nominal airframe."""
        b, r = self.values["body"], self.values["rotors"]
        return PlantParams(
            mass_kg=b["mass_kg"] * mass_scale,
            gravity_m_s2=b["gravity_m_s2"],
            inertia_kg_m2=np.array(b["inertia_kg_m2"]) * np.asarray(inertia_scale, dtype=float),
            arm_length_m=b["arm_length_m"],
            drag_per_s=np.array(b["drag_per_s"]) * drag_scale,
            rot_damping_per_s=np.array(b["rot_damping_per_s"]),
            rotor_bandwidth_rad_s=r["bandwidth_rad_s"] * rotor_bandwidth_scale,
            rotor_force_max_n=r["force_max_n"],
            rotor_yaw_torque_per_n_m=r["yaw_torque_max_nm"] / r["force_max_n"],
        )

    def embedded(self) -> EmbeddedParams:
        b, r, e = self.values["body"], self.values["rotors"], self.values["embedded"]
        s, lim = self.values["command_scale"], self.values["limits"]
        return EmbeddedParams(
            mass_kg=e["mass_kg"],
            gravity_m_s2=b["gravity_m_s2"],
            inertia_kg_m2=np.array(e["inertia_kg_m2"]),
            omega_roll=e["omega_roll_rad_s"],
            omega_pitch=e["omega_pitch_rad_s"],
            xi_roll=e["xi_roll"],
            xi_pitch=e["xi_pitch"],
            tau_climb_s=e["tau_climb_s"],
            tau_yaw_rate_s=e["tau_yaw_rate_s"],
            input_tc_s=e["input_tc_s"],
            scale=np.array([s["pitch_max_rad"], s["roll_max_rad"],
                            s["climb_max_m_s"], s["yaw_rate_max_rad_s"]]),
            tilt_max_rad=lim["tilt_max_rad"],
            climb_up_max_m_s=lim["climb_up_max_m_s"],
            climb_down_max_m_s=lim["climb_down_max_m_s"],
            yaw_rate_limit_rad_s=lim["yaw_rate_max_rad_s"],
            arm_length_m=b["arm_length_m"],
            rotor_force_max_n=r["force_max_n"],
            rotor_yaw_torque_per_n_m=r["yaw_torque_max_nm"] / r["force_max_n"],
        )

    def reduced_model_gain(self) -> np.ndarray:
        """K_u of (21): (g*theta_max, g*phi_max, zdot_max/tau_zdot, psidot_max/tau_psidot)."""
        g = self.values["body"]["gravity_m_s2"]
        s, e = self.values["command_scale"], self.values["embedded"]
        return np.array([g * s["pitch_max_rad"], g * s["roll_max_rad"],
                         s["climb_max_m_s"] / e["tau_climb_s"],
                         s["yaw_rate_max_rad_s"] / e["tau_yaw_rate_s"]])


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
