"""End to end in lockstep (tools.flights.lockstep: both programs' real parts in this process, on one simulated clock,
the same on every run): `outer-loop` flies `sitl`'s lemniscate (the README's first flight, 20 s of it), lands, and
matches the batch flight that stands for it; the plan, the scenario events and the command timing agree.
Faults and hostile input during a flight: tests/test_live_faults.py."""
from __future__ import annotations

import json

import numpy as np
import pytest

from outer_loop.flight_log import COL, read_log
from tests.live_harness import fly, lands_disarms_and_matches_the_batch_run
from tools.flights.batch_flight import PREFLIGHT_S
from tools.flights.live_experiment import plan_zero_sim_s


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """GRNN on the lemniscate (the flight every test below reads; the circle's is tests/test_live_flight_circle.py);
    ECPD's lemniscate is flown by the slow tests."""
    out = tmp_path_factory.mktemp("live")
    return {"grnn": fly(out, "grnn"), "out": out}


@pytest.fixture(scope="module")
def live_ecpd(live):
    return fly(live["out"], "ecpd")


def test_live_grnn_lands_disarms_and_matches_the_batch_run_on_every_axis(live):
    lands_disarms_and_matches_the_batch_run(live["grnn"], "grnn", live["out"])


def test_the_batch_flight_starts_its_plan_when_the_live_one_does(live):
    """tools.flights.batch_flight.PREFLIGHT_S is where the lockstep pair's plan starts on sitl's clock (its default
    warm-up, then the outer loop's reads, poses, mode change and arming); a real-time pair starts later
    (the outer loop's start-up) and live-experiment flies its batch twin from where it did."""
    rep = json.loads((live["out"] / "sitl-grnn-lemniscate.json").read_text())
    _, log = read_log(live["grnn"]["log"])
    assert plan_zero_sim_s(rep, log) == pytest.approx(PREFLIGHT_S, abs=0.01)


def test_the_aligned_outer_loop_delivers_one_command_to_every_tick(live):
    """outer-loop --align-to-poses (as live-experiment and tools.flights.lockstep fly it) wakes after each of sitl's
    ticks: every tick while it streams reads exactly one setpoint, none missed its tick."""
    ticks = json.loads((live["out"] / "sitl-grnn-lemniscate.json").read_text())["setpoints_per_tick"]
    assert ticks["1"] > 10_000 and ticks["0"] == 0 and ticks["2+"] == 0, ticks


def test_sitl_times_its_scenario_events_from_the_outer_loops_trajectory_zero(live):
    """The outer loop announces when trajectory time 0 is (bridge.plan_epoch); sitl takes that instant as its
    events' zero: the announced instant is where the outer loop's own log crosses t_traj = 0, and sitl's
    zero is that instant on its simulation clock."""
    rep = json.loads((live["out"] / "sitl-grnn-lemniscate.json").read_text())
    ev = rep["events"]
    assert ev["clock"] == "trajectory" and ev["plan_id"] is not None and ev["rejected"] == {}
    _, log = read_log(live["grnn"]["log"])
    tt, rt = log[:, COL["t_traj"]], log[:, COL["realtime"]]
    i = int(np.argmax(tt >= 0.0))
    crossing = rt[i - 1] + (0.0 - tt[i - 1]) * (rt[i] - rt[i - 1]) / (tt[i] - tt[i - 1])
    assert ev["zero_realtime_s"] == pytest.approx(crossing, abs=0.01)
    if rep["timing"]["slips"] == 0:    # a slip moves sitl's clock zero after the fact
        sim_zero_rt = rep["clock"]["sim_zero_realtime_ns"] / 1e9
        assert ev["zero_sim_s"] == pytest.approx((ev["zero_realtime_s"] - sim_zero_rt) * rep["clock"]["speed"],
                                                 abs=1e-3)
    assert live["grnn"]["events"] == ev   # live-experiment reads the same account (and warns if there is none)


@pytest.mark.slow
def test_live_ecpd_lemniscate_lands_disarms_and_matches_the_batch_run(live, live_ecpd):
    lands_disarms_and_matches_the_batch_run(live_ecpd, "ecpd", live["out"])


@pytest.mark.slow
def test_grnn_beats_ecpd_live(live, live_ecpd):
    assert live["grnn"]["score"]["pos"] < live_ecpd["score"]["pos"]


def test_under_the_pose_link_of_an_impairment_file_the_pipeline_matches_its_batch_twin():
    """The live pose bridge's relay on the lockstep clock (pose_moderate: 30 ms more, 5 ms of jitter, 5 % lost),
    as tools.bench.bench_live_vs_batch --lockstep --profiles flies it: the programs' own parts and the batch loop meet
    the same losses and delays frame for frame, so every axis agrees within 5 % as it does unimpaired; the live
    flights' spread under this profile is the host's."""
    from outer_loop.laws import LAWS
    from tests.live_harness import LIVE_S, SETTLE_S
    from tools.bench.bench_live_vs_batch import lockstep_against_batch
    from tools.flights.live_experiment import batch_score

    r = lockstep_against_batch("grnn", "lemniscate", "lab", 0, "pose_moderate", duration=LIVE_S, settle_s=SETTLE_S)
    link = r["pose_link"]
    assert link["received"] > 30 * (LIVE_S + SETTLE_S)          # every mocap frame of the flight went through it
    assert 0.03 < link["lost"] / link["received"] < 0.07         # pose_moderate's 5 %
    assert r["failsafes"] == {} and r["ratios"] is not None, r
    impaired = batch_score(LAWS["grnn"].default_gains, "lemniscate", "lab", 0, "pose_moderate", duration=LIVE_S,
                           settle_s=SETTLE_S)
    clean = batch_score(LAWS["grnn"].default_gains, "lemniscate", "lab", 0, duration=LIVE_S, settle_s=SETTLE_S)
    assert impaired["x"] > 1.2 * clean["x"]     # the profile matters to the score: agreeing is not trivial
    for axis, ratio in r["ratios"].items():
        assert ratio == pytest.approx(1.0, abs=0.05), (axis, r["ratios"])


def test_a_lockstep_flight_and_its_batch_twin_are_one_flight_type_scored_alike(live):
    """tools.flights.result: the lockstep flight and the batch flight become the same Flight, scored by the one
    scoring function; the lockstep Flight's score is the live runner's own, and the two flights agree."""
    from outer_loop.laws import LAWS
    from outer_loop.references import by_name
    from sitl.scenario import load_scenario
    from sitl.vehicle_profile import load_profile
    from tests.live_harness import LIVE_S, SETTLE_S
    from tools.flights.batch_flight import FlightSetup, fly as fly_batch
    from tools.flights.result import of_batch, of_process

    lock = of_process(live["grnn"], "lockstep", "grnn", "lemniscate")
    batch = of_batch(fly_batch(FlightSetup(load_profile("qball2"), load_scenario("lab"), LAWS["grnn"].default_gains,
                                           by_name("lemniscate"), duration_s=LIVE_S, settle_s=SETTLE_S)))
    assert lock.status == batch.status == "flown" and lock.exit_code == batch.exit_code == 0
    assert lock.gain_set == batch.gain_set == "grnn_stable"
    window = (10.0, LIVE_S)
    for axis in ("x", "y", "z", "psi_deg"):
        assert lock.scores(window)[axis] == pytest.approx(live["grnn"]["score"][axis], rel=1e-9)
        assert lock.scores(window)[axis] == pytest.approx(batch.scores(window)[axis], rel=0.05)
    assert lock.commands.shape[1] == batch.commands.shape[1] == 5
    assert "planned_land" in lock.failsafes and batch.failsafes == {"planned_land": 1}
