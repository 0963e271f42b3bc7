"""outer-loop against `sitl --vehicle px4_quad` in lockstep (tools.flights.lockstep): PX4's dialect end to end
without the binary. The flights against the binary itself are tests/test_px4_sitl.py (marked px4)."""
from __future__ import annotations

import numpy as np
import pytest

from outer_loop.flight_log import COL, PHASES, read_log
from sitl.vehicle_profile import load_profile
from tools.bench.response_probe import measure
from tools.flights.lockstep import LockstepFlight, OuterLoopKilled

PX4_SITL = ("--vehicle", "px4_quad", "--scenario", "lab")


@pytest.fixture(scope="module")
def px4_responses():
    return measure("px4_quad"), load_profile("px4_quad").values["measured"]


@pytest.mark.parametrize("key", ["lean_lag_s", "climb_lag_s", "liftoff_delay_s"])
def test_sitl_reproduces_px4s_lean_lag_climb_lag_and_lift_off_delay_within_20_percent(px4_responses, key):
    """The profile's [measured] figures are outer-loop --identify on PX4 SIH; sitl's the same flight in process
    (tools.bench.response_probe), the encoder on the run-book's hover thrust as on the binary."""
    sitl_got, real = px4_responses
    assert sitl_got[key] == pytest.approx(real[key], rel=0.2)
    assert sitl_got["takeoff_overshoot_m"] <= 0.1


def _truth(flight) -> np.ndarray:
    return np.array(sorted(flight.truth))


def test_auto_picks_px4_quad_and_flies_a_hover_from_take_off_to_landing(tmp_path):
    """--vehicle auto reads PX4 from the heartbeat; setpoints stream before OFFBOARD is asked (PX4 refuses the
    switch otherwise); the take-off does not overshoot; AUTO.LAND ends it disarmed."""
    flight = LockstepFlight(PX4_SITL, ("--scheme", "grnn", "--trajectory", "hover", "--duration", "4", "--settle",
                                       "3", "--log", str(tmp_path / "o.qblog")))
    r = flight.fly()
    out = r["stdout"] + r["stderr"]
    assert r["returncode"] == 0, out
    assert "profile px4_quad (from the vehicle's parameters)" in out
    ap = flight.sitl.sim.autopilot
    assert ap.counters["setpoints_outside_offboard"] >= 19   # 1 s at 20 Hz before the switch
    assert ap.counters["offboard_losses"] == 0 and not ap.armed and ap.mode_name == "AUTO.LAND"
    _, rows = read_log(r["log"])
    track = rows[rows[:, COL["phase"]] == PHASES.index("track")]
    truth = _truth(flight)
    before = truth[truth[:, 0] < track[0, COL["realtime"]]]
    assert before[:, 3].max() - track[0, COL["z_d"]] < 0.1
    during = truth[(truth[:, 0] >= track[0, COL["realtime"]]) & (truth[:, 0] <= track[-1, COL["realtime"]])]
    assert np.sqrt(np.mean((during[:, 3] - track[0, COL["z_d"]]) ** 2)) < 0.05


@pytest.mark.parametrize("outer, why", [
    (("--scheme", "ecpd", "--vehicle", "arducopter_quad"), "describes a vehicle with autopilot = 'ardupilot'"),
    (("--scheme", "amrc"), "PX4 1.14's mavlink receiver does not take that message"),
], ids=["another_autopilots_profile", "direct_law"])
def test_what_cannot_fly_px4_is_refused_before_arming(tmp_path, outer, why):
    flight = LockstepFlight(PX4_SITL, (*outer, "--log", str(tmp_path / "o.qblog")))
    r = flight.fly()
    assert r["returncode"] == 2 and why in r["stderr"], r["stderr"]
    assert not flight.sitl.sim.autopilot.armed


@pytest.mark.parametrize("param, why", [
    ("MPC_Z_VEL_MAX_UP=2.0", "MPC_Z_VEL_MAX_UP = 2 but profile"),
    ("COM_OBL_RC_ACT=7", "COM_OBL_RC_ACT = 7.0: when this outer loop's setpoints stop"),   # Disarm: it would fall
    ("COM_OBL_RC_ACT=3", "COM_OBL_RC_ACT = 3.0"),                                          # Return: climbs away
], ids=["climb_limit", "disarm_on_loss", "return_on_loss"])
def test_a_vehicle_set_up_otherwise_is_refused(tmp_path, param, why):
    flight = LockstepFlight((*PX4_SITL, "--param", param), ("--scheme", "ecpd", "--log", str(tmp_path / "o.qblog")))
    r = flight.fly()
    assert r["returncode"] == 2 and why in r["stderr"], r["stderr"]
    assert not flight.sitl.sim.autopilot.armed


def test_killed_mid_flight_px4s_offboard_loss_failsafe_lands_it(tmp_path):
    """SIGKILL of the outer loop (in lockstep: where it stands) with COM_OBL_RC_ACT = 4: after COM_OF_LOSS_T
    without a setpoint, AUTO.LAND; landed and disarmed after COM_DISARM_LAND."""
    flight = LockstepFlight((*PX4_SITL, "--param", "COM_OBL_RC_ACT=4"),
                            ("--scheme", "ecpd", "--trajectory", "hover", "--duration", "30", "--settle", "2",
                             "--log", str(tmp_path / "o.qblog")))
    killed, modes = [], []

    def kill_two_seconds_into_the_track():
        if flight.phase() == "track" and not killed:
            killed.append(flight.t_sim)
        if killed and flight.t_sim - killed[0] >= 2.0:
            raise OuterLoopKilled()
        return True

    flight.every(0.002, kill_two_seconds_into_the_track)
    r = flight.fly()
    assert r["returncode"] is None and killed
    t_kill = flight.t_sim
    ap = flight.sitl.sim.autopilot
    flight.every(0.01, lambda: modes.append((flight.t_sim - t_kill, ap.mode_name, ap.armed)) or True)
    flight.advance(12.0)
    land_s = next(t for t, mode, _ in modes if mode == "AUTO.LAND")
    disarmed_s = next(t for t, _, armed in modes if not armed)
    loss_s = flight.sitl.sim.params["COM_OF_LOSS_T"]
    assert loss_s <= land_s <= loss_s + 0.1   # COM_OF_LOSS_T after the last setpoint, within a few steps
    assert disarmed_s < 10.0 and flight.sitl.sim.vehicle.landed
    assert ap.counters["offboard_losses"] == 1
