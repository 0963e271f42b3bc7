"""sitl's ArduCopter-class profile against the real autopilot it stands for, and the take-off on both profiles.

The real figures are the profile's [measured] table (outer-loop --identify against the ArduCopter SITL
binary); sitl's are measured by the same identify flight, in process (tools.bench.response_probe)."""
from __future__ import annotations

import numpy as np
import pytest

from sitl.params import vehicle_params
from sitl.vehicle_profile import load_profile
from tools.bench.response_probe import measure


@pytest.fixture(scope="module")
def arducopter():
    return measure("arducopter_quad"), load_profile("arducopter_quad").values["measured"]


@pytest.mark.parametrize("key", ["lean_lag_s", "climb_lag_s", "liftoff_delay_s"])
def test_sitl_reproduces_the_real_lean_lag_climb_lag_and_lift_off_delay_within_20_percent(arducopter, key):
    sitl_got, real = arducopter
    assert sitl_got[key] == pytest.approx(real[key], rel=0.2)


@pytest.mark.parametrize("vehicle", ["arducopter_quad", "qball2"])
def test_the_take_off_stays_within_10_cm_of_the_start_height(vehicle):
    assert measure(vehicle)["takeoff_overshoot_m"] <= 0.1


def test_an_arducopter_class_vehicle_reports_arducopters_parameters_not_the_qballs():
    names = {p.name for p in vehicle_params(load_profile("arducopter_quad"))}
    assert "WPNAV_ACCEL_Z" in names and "QB_PITCH_MAX" not in names    # outer-loop --vehicle auto tells by this
    assert "QB_PITCH_MAX" in {p.name for p in vehicle_params(load_profile("qball2"))}


def test_amrc_and_annc_are_refused_on_arducopter_with_the_reason():
    from bridge.vehicle_profile import load_profile as load_vehicle_scale
    from outer_loop.main import FlightRefused, default_gains

    profile = load_vehicle_scale("arducopter_quad")
    assert default_gains(profile, "ecpd") == "ecpd_arducopter"
    for scheme in ("amrc", "annc"):
        with pytest.raises(FlightRefused, match="SET_ACTUATOR_CONTROL_TARGET"):
            default_gains(profile, scheme)


def test_outer_loop_tells_an_arducopter_by_its_parameters_and_refuses_amrc_there(tmp_path):
    """Against `sitl --vehicle arducopter_quad`: outer-loop's --vehicle auto picks the ArduCopter-class profile, and AMRC
    (direct thrust and torques) is refused before anything is armed, with the reason, the report written
    (both programs from their own flags, in lockstep: tools.flights.lockstep)."""
    import json

    from tools.flights.lockstep import LockstepFlight

    report = tmp_path / "outer.json"
    flight = LockstepFlight(("--vehicle", "arducopter_quad"),
                            ("--scheme", "amrc", "--log", str(tmp_path / "o.qblog"), "--report", str(report)))
    r = flight.fly()
    assert r["returncode"] == 2, r["stderr"]
    assert "profile arducopter_quad (from the vehicle's parameters)" in r["stdout"] + r["stderr"]
    assert "AMRC is not flown on arducopter_quad" in r["stderr"] and "SET_ACTUATOR_CONTROL_TARGET" in r["stderr"]
    assert json.loads(report.read_text())["exit_code"] == 2 and not flight.sitl.sim.autopilot.armed


@pytest.mark.parametrize("scheme, gains, why", [
    ("grnn", "grnn_rule", "gain set grnn_rule was tuned for the vehicle profile qball2, not arducopter_quad"),
    ("amrc", "amrc_embedded_rule", "AMRC is not flown on arducopter_quad"),   # --gains does not lift a refusal
])
def test_a_gain_set_tuned_for_another_vehicle_is_refused_before_arming(tmp_path, scheme, gains, why):
    """The QBall's rule sets flew ArduCopter without a word on a5dd7e6 (x~ 0.46-0.59 m, pitch commands up to
    25 deg), and --gains skipped the AMRC/ANNC refusal."""
    from tools.flights.lockstep import LockstepFlight

    flight = LockstepFlight(("--vehicle", "arducopter_quad"),
                            ("--scheme", scheme, "--gains", gains, "--log", str(tmp_path / "o.qblog")))
    r = flight.fly()
    assert r["returncode"] == 2 and why in r["stderr"], r["stderr"]
    assert not flight.sitl.sim.autopilot.armed


def test_every_gain_set_names_a_vehicle_profile_that_exists():
    from bridge.vehicle_profile import load_profile as load_vehicle_profile
    from outer_loop.laws import GAINS_DIR, Law

    for path in sorted(GAINS_DIR.glob("*.toml")):
        law = Law(path, np.random.default_rng(0))
        assert load_vehicle_profile(law.vehicle).name == law.vehicle, path


def test_outer_loop_refuses_a_vehicle_whose_attitude_shaping_differs_from_its_profile(tmp_path):
    """The profile's lean lag is mostly ATC_INPUT_TC: against a vehicle reporting 0.15 s, a profile that says
    0.3 s is refused before arming, naming the parameter (as WPNAV_SPEED_UP/DN and WPNAV_ACCEL_Z are)."""
    from sitl.vehicle_profile import VEHICLES_DIR
    from tools.flights.lockstep import LockstepFlight

    text = (VEHICLES_DIR / "arducopter_quad.toml").read_text()
    assert "input_tc_s = 0.15 " in text
    other = tmp_path / "slow_shaping.toml"
    other.write_text(text.replace("input_tc_s = 0.15 ", "input_tc_s = 0.3 "))
    flight = LockstepFlight(("--vehicle", "arducopter_quad"),
                            ("--scheme", "ecpd", "--vehicle", str(other), "--log", str(tmp_path / "o.qblog")))
    r = flight.fly()
    assert r["returncode"] == 2, r["stderr"]
    assert "ATC_INPUT_TC = 0.15" in r["stderr"] and "analysed for 0.3" in r["stderr"]


def _lockstep_takeoff_overshoot(tmp_path, profile_path) -> float:
    """A hover flown by ECPD on `sitl --vehicle arducopter_quad` (lab) in lockstep, with outer-loop on the
    profile file given: how far the truth rose above the trajectory's first point before the track began."""
    from outer_loop.flight_log import COL, PHASES, read_log
    from tools.flights.lockstep import LockstepFlight

    flight = LockstepFlight(("--vehicle", "arducopter_quad", "--scenario", "lab"),
                            ("--scheme", "ecpd", "--trajectory", "hover", "--duration", "3", "--settle", "3",
                             "--vehicle", str(profile_path), "--log", str(tmp_path / "o.qblog")))
    r = flight.fly()
    assert r["returncode"] == 0, r["stderr"]
    _, rows = read_log(r["log"])
    track = rows[rows[:, COL["phase"]] == PHASES.index("track")]
    truth = np.array(sorted(flight.truth))
    before = truth[truth[:, 0] < track[0, COL["realtime"]]]
    return float(before[:, 3].max() - track[0, COL["z_d"]])


# The emulation's take-off overshoot against the binary's (ECPD, hover, lab; the binary's from its flown table and
# one flight with the ramp, docs/HARDWARE.md): 0.0012 m against 0.013 m without a lift-off climb ramp, 0.077 m
# against 0.278 m with a8defe9's 0.5 m/s2 (its take-off lifts about 3.5 s in, when 2.2 m/s is being asked, and
# ArduCopter's climb target runs ahead of the vehicle until then). It is about a quarter of the binary's where it
# matters, so the lockstep bound is a quarter of the binary test's 0.1 m.
EMULATED_OVERSHOOT_BOUND_M = 0.025


@pytest.mark.parametrize("ramp, caught", [(None, False), (0.5, True)], ids=["profile", "a8defe9_ramp"])
def test_the_take_off_on_the_arducopter_emulation_catches_a_climb_ramp(tmp_path, ramp, caught):
    """Without the binary: the profile's take-off stays within the bound; a8defe9's ramp (0.25-0.33 m of
    overshoot on the binary) is caught."""
    from sitl.vehicle_profile import VEHICLES_DIR

    path = VEHICLES_DIR / "arducopter_quad.toml"
    if ramp is not None:
        text = path.read_text()
        assert "liftoff_climb_ramp_m_s2 = 0.0" in text
        path = tmp_path / "arducopter_quad.toml"   # the same name: its gain sets' vehicle
        path.write_text(text.replace("liftoff_climb_ramp_m_s2 = 0.0", f"liftoff_climb_ramp_m_s2 = {ramp}"))
    overshoot = _lockstep_takeoff_overshoot(tmp_path, path)
    assert (overshoot > EMULATED_OVERSHOOT_BOUND_M) == caught, overshoot


def test_outer_loop_with_its_defaults_finds_an_arducopters_poses(tmp_path):
    """Every program's default vehicle id is one (bridge.keys.default_vehicle_id), whatever profile it flies: on
    a5dd7e6 sitl named an ArduCopter's poses after its profile (arducopter_quad_0) while outer-loop, with --vehicle
    auto, listened on qball2_0's key and got no pose (exit 4)."""
    from tools.flights.lockstep import LockstepFlight

    flight = LockstepFlight(("--vehicle", "arducopter_quad"),
                            ("--scheme", "ecpd", "--trajectory", "hover", "--duration", "2", "--settle", "1",
                             "--log", str(tmp_path / "o.qblog")))
    r = flight.fly()
    assert r["returncode"] == 0, r["stderr"]
    assert flight.outer.keys == flight.sitl.keys and flight.outer.poses.accepted > 100
