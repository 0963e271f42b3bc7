"""A vehicle the profile's climb loop cannot hold is refused at arming, with the figures (issue 27): the
QBall's climb loop holds at most m_e (g + climb limit / climb lag), 23.7 N; a scenario heavier than that
flew and timed out with no word on a5dd7e6."""
from __future__ import annotations

from sitl.scenario import SCENARIOS_DIR
from tools.flights.lockstep import LockstepFlight, LockstepSitl


def _heavy_scenario(tmp_path, added_kg: float):
    text = (SCENARIOS_DIR / "payload.toml").read_text()
    assert "added_mass_kg = 0.2" in text
    path = tmp_path / "heavy.toml"
    path.write_text(text.replace("added_mass_kg = 0.2", f"added_mass_kg = {added_kg}"))
    return path


def test_sitl_refuses_to_arm_a_vehicle_too_heavy_for_its_climb_loop_and_says_why(tmp_path):
    flight = LockstepFlight(("--warmup", "0.5", "--scenario", str(_heavy_scenario(tmp_path, 1.0))),
                            ("--scheme", "ecpd", "--trajectory", "hover", "--arm-timeout-s", "3",
                             "--log", str(tmp_path / "outer.qblog")))
    r = flight.fly()
    assert r["returncode"] == 2, r["stderr"]
    assert "too heavy: 28.1 N > lift 23.7 N" in r["stderr"]
    assert not flight.sitl.sim.autopilot.armed
    assert "kg with its 1 kg payload weighs 28.1 N, above the 23.7 N of the climb loop's" in \
        flight.sitl.sim.autopilot.lift_problem.long()


def test_the_same_vehicle_with_direct_thrust_arms(tmp_path):
    """A law that commands thrust itself is limited by the rotors (48 N): sitl --direct arms it."""
    vehicle = LockstepSitl(("--warmup", "0.5", "--direct", "--scenario", str(_heavy_scenario(tmp_path, 1.0))))
    assert vehicle.sitl.sim.autopilot.lift_problem is None
    vehicle.stop_sitl()
