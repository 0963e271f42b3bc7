"""Can the vehicle lift (and hold) what a scenario makes it carry? Checked before arming, with the figures.

The embedded climb loop (5) of the QBall asks for thrust
F = m_e (g + (zdot_d - zdot) / tau_climb) with its nominal mass m_e and the
climb target clamped to climb_up_max: at a standstill its thrust is at most
m_e (g + climb_up_max / tau_climb), whatever the rotors could give (23.7 N for
the QBall 2 profile). A plant heavier than that (a mass mismatch, a payload)
never leaves the ground, or sinks once the payload is picked up, and the
flight times out with no word. An autopilot with a vertical position
controller (ArduCopter's, which integrates the climb error) and a law that
commands thrust directly are limited by the rotors alone: 4 F_max. Tilt
needs more (weight / cos tilt); the check is on hover, the least a flight
needs. Pure.
"""
from __future__ import annotations

from dataclasses import dataclass


def lift_ceiling_n(embedded, plant, through_climb_loop: bool) -> tuple[float, str]:
    """The most thrust [N] the vehicle can hold at a standstill, and what sets it."""
    rotors = 4.0 * plant.rotor_force_max_n
    if not through_climb_loop:
        return rotors, f"the rotors' 4 x {plant.rotor_force_max_n:g} N"
    loop = embedded.mass_kg * (embedded.gravity_m_s2 + embedded.climb_up_max_m_s / embedded.tau_climb_s)
    if loop < rotors:
        return loop, (f"the climb loop's {embedded.mass_kg:g} kg x (g + climb limit {embedded.climb_up_max_m_s:g} "
                      f"m/s / climb lag {embedded.tau_climb_s:g} s)")
    return rotors, f"the rotors' 4 x {plant.rotor_force_max_n:g} N"


@dataclass(frozen=True)
class TooHeavy:
    mass_kg: float
    payload_kg: float
    weight_n: float
    ceiling_n: float
    why: str

    def short(self) -> str:
        """For a STATUSTEXT (50 characters)."""
        return f"too heavy: {self.weight_n:.1f} N > lift {self.ceiling_n:.1f} N"

    def long(self) -> str:
        with_payload = f" with its {self.payload_kg:g} kg payload" if self.payload_kg > 0 else ""
        return (f"too heavy to hold: {self.mass_kg:.3f} kg{with_payload} weighs {self.weight_n:.1f} N, above the "
                f"{self.ceiling_n:.1f} N of {self.why}")


def vehicle_too_heavy(profile, scenario, direct: bool) -> TooHeavy | None:
    """too_heavy for a profile under a scenario: through the embedded climb loop, unless the profile is
    ArduCopter-class (a [vertical] controller), PX4's (collective thrust: the sender closes the climb) or the
    law commands thrust directly (`direct`)."""
    climb_loop = profile.values.get("vertical") is None and profile.autopilot != "px4" and not direct
    return too_heavy(profile.embedded(), scenario.plant(profile), scenario.values["payload"]["added_mass_kg"],
                     through_climb_loop=climb_loop)


def too_heavy(embedded, plant, payload_kg: float, through_climb_loop: bool) -> TooHeavy | None:
    """Why the vehicle cannot hold its heaviest (the plant, plus a payload it picks up), or None."""
    payload = max(0.0, payload_kg)
    mass = plant.mass_kg + payload
    weight = mass * plant.gravity_m_s2
    ceiling, why = lift_ceiling_n(embedded, plant, through_climb_loop)
    return None if weight < ceiling else TooHeavy(mass, payload, weight, ceiling, why)
