"""Scenarios: the disturbances and sensors of a run, as data (docs/MODEL.md).

A scenario file (scenarios/*.toml) states how the plant departs from the
embedded controller's nominal model, the wind (mean plus Dryden-type gusts),
constant biases, a payload step, an impulse, and the sensors (motion capture
and IMU). Random realizations (gusts, noise, dropouts) are drawn by
sitl.sensors / sitl.wind from a generator the caller passes in.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from bridge.config import ConfigError, Num, Text, check, load
from bridge.kernel import kernel
from sitl.vehicle_profile import VehicleProfile, resolve

SCENARIOS_DIR = Path(__file__).parent / "scenarios"

_V3 = Num(-1e3, 1e3, length=3)
EVENT_CLOCKS = ("trajectory", "simulation")

SCENARIO_SCHEMA = {
    "description": Text(),
    # What the event times (payload.time_s, impulse.time_s) count from: "trajectory", the reference's
    # zero (live: announced by the outer loop, bridge.plan_epoch; batch: its own t = 0), or "simulation",
    # sitl's boot (the batch flight has only the one clock).
    "event_clock": Text(EVENT_CLOCKS),
    "plant": {
        "mass_scale": Num(0.2, 5.0),
        "inertia_scale": Num(0.2, 5.0, length=3),
        "drag_scale": Num(0.0, 20.0),
        "rotor_bandwidth_scale": Num(0.1, 10.0),
    },
    "wind": {
        "mean_m_s": Num(-30.0, 30.0, length=3),
        "gust_sigma_m_s": Num(0.0, 20.0, length=3),
        "gust_length_m": Num(0.1, 1e4, length=3),
        "airspeed_ref_m_s": Num(0.1, 100.0),
    },
    "bias": {
        "force_n": _V3,
        "torque_nm": Num(-10.0, 10.0, length=3),
    },
    "payload": {
        "time_s": Num(0.0, 1e6),
        "added_mass_kg": Num(-10.0, 10.0),
    },
    "impulse": {
        "time_s": Num(0.0, 1e6),
        "duration_s": Num(0.0, 100.0),
        "force_n": _V3,
    },
    "mocap": {
        "rate_hz": Num(1.0, 2000.0),
        "latency_s": Num(0.0, 2.0),
        "latency_jitter_s": Num(0.0, 1.0),
        "position_noise_m": Num(0.0, 1.0),
        "yaw_noise_rad": Num(0.0, 1.0),
        "tilt_noise_rad": Num(0.0, 1.0),
        "dropout_probability": Num(0.0, 0.99),
    },
    "imu": {
        "angle_noise_rad": Num(0.0, 1.0),
        "gyro_noise_rad_s": Num(0.0, 10.0),
        "climb_rate_noise_m_s": Num(0.0, 10.0),
        # the accelerometer SCALED_IMU reports (sitl.accelerometer): its filtered reading's noise, its bias (FLU)
        "accel_noise_m_s2": Num(0.0, 10.0),
        "accel_bias_m_s2": Num(-5.0, 5.0, length=3),
    },
}


class DisturbanceParams(NamedTuple):
    """The deterministic part of a scenario, as the compiled loop reads it."""

    mass_kg: float                 # plant mass before any payload step
    payload_time_s: float
    payload_mass_kg: float
    bias_force_w: np.ndarray       # (3,) [N] world
    bias_torque_b: np.ndarray      # (3,) [N m] body (e.g. a centre-of-mass offset)
    impulse_start_s: float
    impulse_end_s: float
    impulse_force_w: np.ndarray    # (3,) [N]


@kernel
def external_inputs(dp, t, force_w, torque_b):
    """Force and torque acting at time t (written in place); returns the mass [kg]."""
    for i in range(3):
        force_w[i] = dp.bias_force_w[i]
        torque_b[i] = dp.bias_torque_b[i]
    if dp.impulse_start_s <= t < dp.impulse_end_s:
        for i in range(3):
            force_w[i] += dp.impulse_force_w[i]
    mass = dp.mass_kg
    if t >= dp.payload_time_s:
        mass += dp.payload_mass_kg
    # The payload hangs under the vehicle: its weight is carried by the
    # thrust, so it appears as extra mass (no swing modelled).
    return mass


@dataclass(frozen=True)
class Scenario:
    path: str
    values: dict[str, Any]
    variant: str = ""      # the changes made to the file's values, e.g. "wind.gust_sigma_m_s=[0.1, 0.1, 0.2]"

    @property
    def name(self) -> str:
        return Path(self.path).stem + (f"[{self.variant}]" if self.variant else "")

    def with_changes(self, changes: dict[str, Any]) -> "Scenario":
        """A copy with some fields changed ({"section.field": value}), checked against the same schema.

        For measurements that vary one disturbance at a time (the report's
        sensitivity tables); a bad key or value is a ConfigError naming it."""
        table = {sec: {k: list(v) if isinstance(v, tuple) else v for k, v in fields.items()}
                 if isinstance(fields, dict) else fields for sec, fields in self.values.items()}
        for key, value in changes.items():
            sec, _, field = key.partition(".")
            if sec not in table or not isinstance(table[sec], dict) or field not in table[sec]:
                raise ConfigError(f"{self.path}: no scenario key {key}")
            table[sec][field] = list(value) if isinstance(value, tuple) else value
        label = ", ".join(f"{k}={list(v) if isinstance(v, tuple) else v}" for k, v in changes.items())
        return Scenario(self.path, check(table, SCENARIO_SCHEMA, f"{self.path} ({label})"),
                        ", ".join(x for x in (self.variant, label) if x))

    @property
    def mocap(self) -> dict[str, float]:
        return self.values["mocap"]

    @property
    def imu(self) -> dict[str, float]:
        return self.values["imu"]

    @property
    def wind(self) -> dict[str, Any]:
        return self.values["wind"]

    def plant(self, profile: VehicleProfile):
        p = self.values["plant"]
        return profile.plant(p["mass_scale"], p["inertia_scale"], p["drag_scale"], p["rotor_bandwidth_scale"])

    @property
    def event_clock(self) -> str:
        return self.values["event_clock"]

    def disturbances(self, profile: VehicleProfile, events_zero_s: float = 0.0) -> DisturbanceParams:
        """The disturbances, event times shifted to the caller's clock: the events' zero is at
        events_zero_s there (inf: not yet known, so no event fires)."""
        v = self.values
        imp = v["impulse"]
        return DisturbanceParams(
            mass_kg=self.plant(profile).mass_kg,
            payload_time_s=events_zero_s + v["payload"]["time_s"],
            payload_mass_kg=v["payload"]["added_mass_kg"],
            bias_force_w=np.array(v["bias"]["force_n"]),
            bias_torque_b=np.array(v["bias"]["torque_nm"]),
            impulse_start_s=events_zero_s + imp["time_s"],
            impulse_end_s=events_zero_s + imp["time_s"] + imp["duration_s"],
            impulse_force_w=np.array(imp["force_n"]),
        )


def load_scenario(name_or_path: str | Path) -> Scenario:
    path = resolve(name_or_path, SCENARIOS_DIR)
    return Scenario(str(path), load(path, SCENARIO_SCHEMA))
