"""The simulator's view of a vehicle profile (bridge.vehicle_profile reads and checks the file): the
compiled models' parameter records of the plant and of the embedded controller.
"""
from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

from bridge import vehicle_profile as _file
from bridge.vehicle_profile import PROFILE_SCHEMA, VEHICLES_DIR, resolve  # noqa: F401  (the file's, here too)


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


class VehicleProfile(_file.VehicleProfile):
    """A validated profile file, with the simulator's records of it."""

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


def load_profile(name_or_path: str | Path) -> VehicleProfile:
    """A profile by name (bridge/vehicles) or file, checked (bridge.vehicle_profile.load_profile)."""
    p = _file.load_profile(name_or_path)
    return VehicleProfile(p.path, p.values)
