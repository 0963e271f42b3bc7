"""Closed-loop batch flights: hold hover, track, repeat exactly, and the printed GRNN gains."""
from __future__ import annotations

import math

import numpy as np
import pytest

from outer_loop.references import by_name, hover
from sitl.scenario import load_scenario
from sitl.vehicle_profile import load_profile
from tools.flights.batch_flight import FlightSetup, fly
from tools.flights.metrics import tracking_rms

PROFILE = load_profile("qball2")


def setup(gains, reference, scenario="nominal", seed=0, **kw):
    return FlightSetup(PROFILE, load_scenario(scenario), gains, reference, seed=seed, **kw)


def test_ecpd_holds_hover_exactly_under_nominal():
    """Taken off straight up from below the hover point: once the climb's transient has decayed, nothing
    disturbs it but the wire's float32: the thrust field near 0.5 moves in steps of 2^-24, climb rates in
    steps of 2 WPNAV_SPEED_UP 2^-24 (0.3 um/s), which the law's integral action sees as a limit cycle of
    nanometres."""
    r = fly(setup("ecpd_paper", hover(0.3, -0.2, 1.0), duration_s=20.0, start_w=(0.3, -0.2, 0.0, 0.0)))
    s = tracking_rms(r, (10.0, 20.0))
    assert max(s["x"], s["y"]) < 1e-12 and s["z"] < 1e-7
    assert s["F"] == pytest.approx(1.79 * 9.81, rel=1e-9)


def test_grnn_settles_into_hover_under_nominal():
    """The random initial weights (Phi_hat in [-1, 1]) are a transient the adaptation removes."""
    r = fly(setup("grnn_stable", hover(0.3, -0.2, 1.0), duration_s=60.0))
    early, late = tracking_rms(r, (10.0, 20.0)), tracking_rms(r, (35.0, 60.0))
    for axis in "xyz":
        assert late[axis] < 1e-3
        assert late[axis] < 0.2 * early[axis]  # measured ~0.01-0.02: decaying, not wandering
    assert late["psi_deg"] < 0.02


@pytest.mark.parametrize("gains", ["ecpd_paper", "grnn_stable"])
def test_each_law_tracks_a_slow_circle_under_nominal(gains):
    r = fly(setup(gains, by_name("slow_circle"), duration_s=35.0))
    s = tracking_rms(r)
    # 0.5 m radius, 20 s period (0.16 m/s). Measured x/y RMS: ECPD 7.1/10.2 mm, GRNN 6.1/5.0 mm.
    assert max(s["x"], s["y"]) < 0.02
    assert s["z"] < 0.005


def test_grnn_beats_ecpd_on_position_under_lab():
    for exp in ("lemniscate", "circle"):
        e = tracking_rms(fly(setup("ecpd_paper", by_name(exp), "lab")))
        g = tracking_rms(fly(setup("grnn_stable", by_name(exp), "lab")))
        for axis in "xyz":
            assert g[axis] < e[axis], (exp, axis, g[axis], e[axis])


def test_printed_grnn_gains_diverge_on_the_lemniscate():
    """The paper's own condition (51), measured: (66) as printed loses the lemniscate under lab and under nominal
    (it diverges, or comes down on the floor first and the floor-contact failsafe lands it)."""
    for scenario in ("lab", "nominal"):
        r = fly(setup("grnn_paper", by_name("lemniscate"), scenario))
        assert r.diverged or r.touched_floor, scenario
        assert r.steps < 17501


def test_a_seeded_run_repeats_bit_for_bit_and_another_seed_differs():
    a = fly(setup("grnn_stable", by_name("lemniscate"), "gusty", seed=11, duration_s=12.0))
    b = fly(setup("grnn_stable", by_name("lemniscate"), "gusty", seed=11, duration_s=12.0))
    c = fly(setup("grnn_stable", by_name("lemniscate"), "gusty", seed=12, duration_s=12.0))
    assert np.array_equal(a.log, b.log)
    assert np.array_equal(a.law.memory.phi, b.law.memory.phi)
    assert a.counters == b.counters
    assert not np.array_equal(a.log, c.log)


def test_a_flight_drawn_short_and_flown_again_is_the_flight_drawn_whole(monkeypatch):
    """fly() draws for a likely take-off and flies again, drawn for the whole time-out, when the draws run out:
    a take-off allowed 1 s of draws (so flown twice) and one drawn whole fly the default flight to the bit,
    on an impaired pose link (its own blocks of draws) as on a clean one."""
    from bridge.impairment import load_impairment
    from tools.flights import batch_flight
    s = setup("grnn_stable", by_name("lemniscate"), "gusty", seed=5, duration_s=6.0)
    s.impairment = load_impairment("poor_wifi")
    flights = []
    for likely in (batch_flight.LIKELY_TAKEOFF_S, 1.0, s.takeoff_timeout_s):
        monkeypatch.setattr(batch_flight, "LIKELY_TAKEOFF_S", likely)
        flights.append(fly(s))
    first = flights[0]
    assert first.status == batch_flight.DONE and first.counters["frames_duplicated"] > 0
    for r in flights[1:]:
        assert np.array_equal(r.log, first.log, equal_nan=True) and r.counters == first.counters


def test_mocap_timing_counters_are_consistent():
    r = fly(setup("ecpd_paper", by_name("circle"), "lab", duration_s=35.0))
    c = r.counters
    assert r.status == 1   # DONE: the plan's own landing after the hold
    flown_s = (r.steps - 1) / 500.0
    assert c["frames_captured"] == int(flown_s * 30 + 1e-9) + 1
    # every captured frame is dropped, delivered, or still in flight at the end
    in_flight = c["frames_captured"] - c["frames_dropped"] - c["frames_delivered"]
    assert 0 <= in_flight <= 1
    assert 0 < c["frames_dropped"] < 0.03 * c["frames_captured"]  # 1 % dropout
    # one cycle per step from the plan's start (the outer loop runs at the vehicle's rate)
    assert c["control_steps"] == r.steps - round(r.setup.preflight_s * 500)
    assert c["commands_invalid"] == 0


def test_payload_step_is_absorbed_by_grnn_but_not_by_ecpd():
    """A 0.2 kg payload at 15 s: the integral-like GRNN recovers altitude, ECPD keeps an offset."""
    e = fly(setup("ecpd_paper", hover(), "payload", duration_s=35.0))
    g = fly(setup("grnn_stable", hover(), "payload", duration_s=35.0))
    late = (30.0, 35.0)
    assert tracking_rms(g, late)["z"] < 0.01
    assert tracking_rms(e, late)["z"] > 2 * tracking_rms(e, (10.0, 14.0))["z"]


def test_rates_that_do_not_divide_are_refused():
    with pytest.raises(ValueError, match="must divide"):
        fly(setup("ecpd_paper", hover(), control_rate_hz=300.0))


def test_a_flight_that_comes_down_on_the_floor_is_told_from_one_that_does_not():
    """The cycle's floor-contact failsafe: never on the paper's flight; AMRC's direct thrust (amrc_rule), under a
    0.6 kg payload picked up mid-trajectory (32 % of the mass; the rotors could hold it), comes down on the
    floor: the failsafe lands it and the flight has no score. (0.4 kg touches for one step and flies on: a touch
    shorter than FLOOR_CONTACT_S is no contact.)"""
    import dataclasses

    from outer_loop.references import by_name
    from sitl.scenario import load_scenario
    from sitl.vehicle_profile import load_profile
    from tools.flights.batch_flight import FlightSetup, fly
    from tools.flights.result import of_batch

    profile = load_profile("qball2")
    clean = fly(FlightSetup(profile, load_scenario("lab"), "ecpd_paper", by_name("lemniscate"), duration_s=15.0))
    assert not clean.touched_floor and clean.counters["floor_contact_steps"] == 0
    heavy = load_scenario("payload")
    heavy = dataclasses.replace(heavy, values=dict(heavy.values, payload=dict(heavy.values["payload"],
                                                                                 added_mass_kg=0.6)))
    down = fly(FlightSetup(profile, heavy, "amrc_rule", by_name("lemniscate"), duration_s=25.0))
    assert down.touched_floor
    assert math.isinf(tracking_rms(down)["x"]) and of_batch(down).status == "floor_contact"
    assert of_batch(down).failsafes["floor_contact"] == 1 and of_batch(down).exit_code == 10


def test_a_vehicle_too_heavy_for_its_climb_loop_is_refused_before_it_flies():
    """The QBall's climb loop holds at most m_e (g + climb limit / climb lag) = 23.7 N: 3 kg of payload is
    refused with the figures, through the climb loop (ECPD) and not for a law that commands thrust (ANNC:
    the rotors' 48 N)."""
    import dataclasses

    from sitl.lift_limit import lift_ceiling_n
    from tools.flights.batch_flight import FlightRefusedBeforeArming

    profile = load_profile("qball2")
    heavy = load_scenario("payload")
    heavy = dataclasses.replace(heavy, values=dict(heavy.values, payload=dict(heavy.values["payload"],
                                                                                 added_mass_kg=1.0)))
    ceiling, _ = lift_ceiling_n(profile.embedded(), heavy.plant(profile), True)
    assert ceiling == pytest.approx(1.79 * (9.81 + 2.5 / 0.728))
    with pytest.raises(FlightRefusedBeforeArming, match=r"weighs 28\.\d N, above the 23\.7 N of the climb loop"):
        fly(FlightSetup(profile, heavy, "ecpd_paper", by_name("lemniscate"), duration_s=5.0))
    fly(FlightSetup(profile, heavy, "annc_rule", by_name("hover"), duration_s=2.0))   # flown: 48 N of rotors


@pytest.mark.parametrize("gains", ["grnn_rule", "annc_embedded_rule", "ecpd_rule"])
def test_the_log_carries_the_norm_of_what_the_law_adapts(gains):
    """adapted_norm: GRNN's |Phi|_F and ANNC's |W|_F as the law's own memory ends the flight; ECPD adapts
    nothing. adaptation_growth reads it over the trajectory."""
    from tools.flights.batch_flight import COL
    from tools.flights.metrics import adaptation_growth

    r = fly(FlightSetup(load_profile("qball2"), load_scenario("lab"), gains, by_name("lemniscate"), duration_s=12.0))
    norm = r.log[:, COL["adapted_norm"]]
    mem = r.law.memory
    final = (float(np.linalg.norm(mem.phi)) if gains.startswith("grnn") else
             float(np.linalg.norm(mem.w)) if gains.startswith("annc") else 0.0)
    assert np.all(np.isfinite(norm)) and norm[-1] == pytest.approx(final, rel=1e-3, abs=1e-9)
    peak, growth = adaptation_growth(r)
    assert peak == pytest.approx(norm[r.log[:, COL["t"]] >= 0].max())
    assert (growth == 0.0) if gains == "ecpd_rule" else math.isfinite(growth)
    if gains.startswith("annc"):
        assert norm[0] == 0.0 and peak > 0.0     # its weights start at zero and adapt
