"""The vehicle flies only its commander's commands: a second MAVLink client streaming its own SET_ATTITUDE_TARGET
while outer-loop flies (in lockstep, tools.flights.lockstep).

Without MAV_OPTIONS bit 0 the autopilot obeys whichever setpoint came last; outer-loop's command watch
(outer_loop.target_watch) sees targets it never sent in ATTITUDE_TARGET and lands (exit 9). With the bit set
and MAV_GCS_SYSID = outer-loop's id, sitl drops the stranger's frames unanswered (as ArduCopter's
accept_packet does), counts them by sender, and the flight is flown to its end."""
from __future__ import annotations

import json

import numpy as np
import pytest

from bridge.attitude_target import AttitudeTarget
from bridge.identities import SYSTEM_IDS
from outer_loop.flight_log import COL, FAILSAFES, read_log
from outer_loop.target_watch import TargetWatch
from tools.flights.lockstep import LockstepFlight

ROGUE = 201
ENFORCE = ("--param", f"MAV_GCS_SYSID={SYSTEM_IDS['outer-loop']}", "--param", "MAV_OPTIONS=1")


def _rogue_flight(tmp_path, thrust: float, sitl_extra=()):
    """A hover; from the track phase on, a stranger streams a level setpoint with `thrust` at 500 Hz (as fast as
    the outer loop, the rate a rogue needs to own the vehicle). Returns (exit code, stderr, report, log rows,
    the truth's heights after the rogue began, sitl's final status)."""
    report = tmp_path / "outer.json"
    flight = LockstepFlight(("--warmup", "0.5", *sitl_extra),
                            ("--scheme", "ecpd", "--trajectory", "hover", "--duration", "12", "--settle", "0.5",
                             "--log", str(tmp_path / "outer.qblog"), "--report", str(report)))
    rogue = flight.client(source_system=ROGUE)
    level = AttitudeTarget(0b0000_0111, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), thrust)
    began = []

    def stream():
        if not began and flight.phase() == "track":
            began.append(flight.t_sim)
        if began:
            rogue.mav.set_attitude_target_send(0, 1, 1, level.type_mask, list(level.q), 0.0, 0.0, 0.0, level.thrust)
        return True

    flight.every(0.002, stream)
    r = flight.fly()
    status = flight.stop_sitl()
    _, rows = read_log(r["log"])
    truth = r["truth"]
    after = truth[truth[:, 0] >= 0] if len(truth) else truth
    return r["returncode"], r["stderr"], json.loads(report.read_text()), rows, after, status, began


@pytest.mark.parametrize("thrust", [1.0, 0.0])
def test_a_rogue_commander_is_seen_in_the_autopilots_target_and_the_vehicle_lands(tmp_path, thrust):
    code, err, rep, rows, _, status, began = _rogue_flight(tmp_path, thrust)
    assert began, "the flight never reached its track phase"
    assert code == 9, err
    assert rep["failsafe_events"].get("foreign_command") == 1 and rep["exit_code"] == 9
    assert "did not send" in err and rep["target_watch"]["foreign"] >= 3
    fs = [FAILSAFES[int(f)] for f in rows[:, COL["failsafe"]]]
    assert "foreign_command" in fs and np.isfinite(rows).all()
    # sitl heard the stranger (nothing refuses it here) and the vehicle ended landed and disarmed
    assert "not_from_gcs" not in status["mavlink"]["rejected"]
    assert not status["armed"]


def test_with_the_ground_station_enforced_a_rogue_is_refused_and_the_flight_is_flown(tmp_path):
    code, err, rep, rows, after, status, began = _rogue_flight(tmp_path, 1.0, ENFORCE)
    assert began
    assert code == 0, err
    assert rep["failsafe_events"] == {"planned_land": 1} and rep["target_watch"]["foreign"] == 0
    assert rep["target_watch"]["reports"] > 100
    assert status["mavlink"]["rejected"]["not_from_gcs"] > 1000
    assert status["mavlink"]["refused_sources"] == {str(ROGUE): status["mavlink"]["rejected"]["not_from_gcs"]}
    # the hover held: the rogue's full climb never flew
    assert np.max(after[:, 3]) < 1.2


def test_the_watch_needs_several_foreign_reports_and_a_heartbeat_in_our_mode():
    """A single odd report, or reports while another mode flies, raise nothing; three within a second,
    confirmed by a heartbeat in our mode that came after them, do."""
    w = TargetWatch(window_s=0.3, compare_thrust=True)
    for k in range(1000):
        w.sent(k * 0.002, 0.01, -0.02, 0.55)
    assert w.reported(0.35, 0.012, -0.021, 0.56) is None          # what we sent
    assert w.reported(0.36, 0.3, -0.02, 0.55) is None             # one foreign report
    assert w.confirm(0.37, True) is None
    for t in (1.50, 1.55, 1.60):                                  # the odd one is over a second old by now
        w.sent(t, 0.01, -0.02, 0.55)
        w.reported(t, 0.01, -0.02, 0.95)                           # thrust far above what was sent
    assert w.suspect is not None and w.alarm is None
    assert w.confirm(1.59, True) is None                           # a heartbeat older than the suspicion
    assert w.confirm(1.7, True) is w.alarm and w.alarm is not None
    assert "thrust +0.950" in w.alarm.describe()


def test_another_mode_clears_the_suspicion_and_thrust_is_compared_only_where_the_profile_says():
    w = TargetWatch(window_s=0.3, compare_thrust=False)
    for k in range(300):
        w.sent(k * 0.002, 0.0, 0.0, 0.5)
    for t in (0.5, 0.55, 0.6):
        w.sent(t, 0.0, 0.0, 0.5)
        assert w.reported(t, 0.0, 0.0, 0.9) is None                # ArduCopter's throttle: not compared
    for t in (0.61, 0.62, 0.63):
        w.sent(t, 0.0, 0.0, 0.5)
        w.reported(t, 0.2, 0.0, 0.5)
    assert w.suspect is not None
    assert w.confirm(0.7, False) is None and w.suspect is None     # the heartbeat shows another mode
