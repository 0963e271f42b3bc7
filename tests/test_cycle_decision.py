"""outer_loop.cycle.decide: every row of its table and every priority between two rows, in milliseconds."""
from __future__ import annotations

import itertools
import math

import pytest

from outer_loop import cycle as c

STALE, LOST = c.STALE_POSE_S, c.LOST_POSE_S
NOMINAL = dict(plan_phase=c.TRACK, pose_age_s=0.01, command_valid=True, telemetry_gap=False, direct=False,
               armed=True, landing_cause=-1, taken_over=False, alarm=c.NO_ALARM, stop_signal=False, shadow=False)

# Each fact as the change from NOMINAL that makes it true, with the (failsafe, action) it alone leads to.
FACTS = {
    "taken_over": (dict(taken_over=True), (c.MODE_CHANGED, c.STOP)),
    "disarmed": (dict(armed=False), (c.DISARMED, c.STOP)),
    "signal": (dict(stop_signal=True), (c.SIGNAL, c.LAND_NOW)),
    "pose_lost": (dict(pose_age_s=LOST + 0.1), (c.POSE_LOST, c.LAND_NOW)),
    "params_changed": (dict(alarm=c.PARAM_CHANGED), (c.PARAM_CHANGED, c.LAND_NOW)),
    "foreign_command": (dict(alarm=c.FOREIGN_COMMAND), (c.FOREIGN_COMMAND, c.LAND_NOW)),
    "floor_contact": (dict(alarm=c.FLOOR_CONTACT), (c.FLOOR_CONTACT, c.LAND_NOW)),
    "planned_land": (dict(plan_phase=c.LAND), (c.PLANNED_LAND, c.LAND_NOW)),
    "stale_pose": (dict(pose_age_s=STALE + 0.05), (c.STALE_POSE, c.LEVEL)),
    "invalid_command": (dict(command_valid=False), (c.INVALID_COMMAND, c.LEVEL)),
    "telemetry_gap": (dict(telemetry_gap=True), (c.TELEMETRY_GAP, c.LAW)),
}
ORDER = list(FACTS)   # the module's table, highest priority first


def _decide(**changes):
    a = NOMINAL | changes
    return c.decide(a["plan_phase"], a["pose_age_s"], STALE, LOST, a["command_valid"], a["telemetry_gap"],
                    a["direct"], a["armed"], a["landing_cause"], a["taken_over"], a["alarm"],
                    a["stop_signal"], a["shadow"])


def test_nothing_wrong_flies_the_law():
    assert _decide() == (c.TRACK, c.NONE, c.LAW)


@pytest.mark.parametrize("fact", ORDER)
def test_each_fact_alone(fact):
    change, expected = FACTS[fact]
    assert _decide(**change)[1:] == expected


@pytest.mark.parametrize("high, low", list(itertools.combinations(ORDER, 2)))
def test_the_higher_fact_wins(high, low):
    if {high, low} == {"pose_lost", "stale_pose"}:   # one age cannot be both; lost wins by the age itself
        return
    alarms = {"params_changed", "foreign_command", "floor_contact"}
    if {high, low} <= alarms:   # one alarm a cycle: the watches' single argument
        return
    assert _decide(**(FACTS[low][0] | FACTS[high][0]))[1:] == FACTS[high][1]


def test_a_telemetry_gap_levels_a_direct_law_and_only_it():
    assert _decide(telemetry_gap=True, direct=True)[1:] == (c.TELEMETRY_GAP, c.LEVEL)
    assert _decide(direct=True) == (c.TRACK, c.NONE, c.LAW)


def test_before_the_plan_nothing_is_sent_but_a_land_still_lands():
    assert _decide(plan_phase=c.WAIT) == (c.WAIT, c.NONE, c.NOTHING)
    assert _decide(plan_phase=c.WAIT, stop_signal=True)[1:] == (c.SIGNAL, c.LAND_NOW)
    assert _decide(plan_phase=c.WAIT, pose_age_s=STALE + 0.05) == (c.WAIT, c.NONE, c.NOTHING)


def test_a_landing_once_started_is_carried_through_and_ends_on_the_disarm():
    assert _decide(landing_cause=c.POSE_LOST) == (c.LAND, c.POSE_LOST, c.LAND_NOW)   # poses back: still landing
    assert _decide(landing_cause=c.PLANNED_LAND, stop_signal=True) == (c.LAND, c.PLANNED_LAND, c.LAND_NOW)
    assert _decide(landing_cause=c.PARAM_CHANGED, armed=False) == (c.DONE_PHASE, c.PARAM_CHANGED, c.DONE)
    assert _decide(landing_cause=c.SIGNAL, taken_over=True)[1:] == (c.MODE_CHANGED, c.STOP)


@pytest.mark.parametrize("age", [math.nan, -1e-6, -math.inf, math.inf, LOST + 1e-9])
def test_any_age_not_finite_non_negative_and_within_the_bound_lands(age):
    assert _decide(pose_age_s=age)[1:] == (c.POSE_LOST, c.LAND_NOW)


def test_a_shadow_run_watches_neither_mode_nor_arming_and_stops_where_it_would_land():
    assert _decide(shadow=True, armed=False, taken_over=True) == (c.TRACK, c.NONE, c.LAW)
    assert _decide(shadow=True, plan_phase=c.LAND)[1:] == (c.PLANNED_LAND, c.STOP)
    assert _decide(shadow=True, telemetry_gap=True) == (c.TRACK, c.NONE, c.LAW)


@pytest.mark.parametrize("action, failsafe, code", [
    (c.STOP, c.MODE_CHANGED, 5), (c.STOP, c.DISARMED, 6), (c.STOP, c.PLANNED_LAND, 0),
    (c.DONE, c.PLANNED_LAND, 0), (c.DONE, c.POSE_LOST, 0), (c.DONE, c.SIGNAL, 0), (c.DONE, c.PARAM_CHANGED, 7),
    (c.DONE, c.FOREIGN_COMMAND, 9), (c.DONE, c.FLOOR_CONTACT, 10)])
def test_exit_codes(action, failsafe, code):
    assert c.exit_code(action, failsafe) == code


def test_the_log_names_every_failsafe_the_decision_returns():
    from outer_loop.flight_log import FAILSAFES, PHASES

    names = {c.NONE: "none", c.STALE_POSE: "stale_pose", c.POSE_LOST: "pose_lost",
             c.INVALID_COMMAND: "invalid_command", c.SIGNAL: "signal", c.TELEMETRY_GAP: "telemetry_gap",
             c.MODE_CHANGED: "mode_changed", c.DISARMED: "disarmed", c.PARAM_CHANGED: "param_changed",
             c.PLANNED_LAND: "planned_land", c.FOREIGN_COMMAND: "foreign_command", c.FLOOR_CONTACT: "floor_contact"}
    assert all(FAILSAFES[i] == n for i, n in names.items()) and len(FAILSAFES) == len(names)
    assert PHASES.index("track") == c.TRACK and PHASES.index("land") == c.LAND and PHASES.index("wait") == c.WAIT
