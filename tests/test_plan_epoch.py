"""Scenario events on the trajectory's clock: the plan's zero on the wire, and sitl scheduling from it."""
from __future__ import annotations

import math

import numpy as np
import pytest

from bridge import plan_epoch
from sitl.simulation import Simulation
from sitl.scenario import load_scenario
from sitl.vehicle_profile import load_profile

NOW = 1.8e9   # a CLOCK_REALTIME instant [s]


def test_an_epoch_round_trips():
    e = plan_epoch.PlanEpoch(NOW + 12.345678, 0xDEADBEEF)
    assert plan_epoch.decode(plan_epoch.encode(e), NOW) == e


@pytest.mark.parametrize("data, reason", [
    (b"", "size"),
    (plan_epoch.encode(plan_epoch.PlanEpoch(NOW, 1))[:-1], "size"),
    (b"XXXX" + plan_epoch.encode(plan_epoch.PlanEpoch(NOW, 1))[4:], "magic"),
    (plan_epoch.encode(plan_epoch.PlanEpoch(NOW, 1))[:4] + b"\x02" + plan_epoch.encode(plan_epoch.PlanEpoch(NOW, 1))[5:],
     "version"),
    (plan_epoch.encode(plan_epoch.PlanEpoch(NOW, 1))[:8] + np.float64(np.nan).tobytes()
     + plan_epoch.encode(plan_epoch.PlanEpoch(NOW, 1))[16:], "non_finite"),
    (plan_epoch.encode(plan_epoch.PlanEpoch(NOW + 2 * 86400.0, 1)), "clock_distance"),
])
def test_a_bad_epoch_is_refused_by_reason(data, reason):
    with pytest.raises(plan_epoch.PlanEpochError) as e:
        plan_epoch.decode(data, NOW)
    assert e.value.reason == reason


def test_events_on_the_trajectory_clock_wait_for_the_plan_then_fire_at_their_trajectory_time():
    profile, scenario = load_profile("qball2"), load_scenario("payload")
    assert scenario.event_clock == "trajectory"
    payload_t = scenario.values["payload"]["time_s"]
    sim = Simulation(profile, scenario, seed=0)
    assert math.isinf(sim.vehicle.dp.payload_time_s)        # no plan yet: nothing scheduled
    assert sim.schedule_events(6.4)
    assert sim.vehicle.dp.payload_time_s == pytest.approx(6.4 + payload_t)
    assert not sim.schedule_events(9.0)                       # the first plan fixes the events
    assert sim.vehicle.dp.payload_time_s == pytest.approx(6.4 + payload_t)


def test_events_on_the_simulation_clock_ignore_the_plan(tmp_path):
    text = (load_scenario("payload").path and open(load_scenario("payload").path).read())
    other = tmp_path / "boot_clock.toml"
    other.write_text(text.replace('event_clock = "trajectory"', 'event_clock = "simulation"'))
    scenario = load_scenario(other)
    sim = Simulation(load_profile("qball2"), scenario, seed=0)
    assert sim.vehicle.dp.payload_time_s == scenario.values["payload"]["time_s"]
    assert not sim.schedule_events(6.4)
    assert sim.vehicle.dp.payload_time_s == scenario.values["payload"]["time_s"]


def test_sitl_counts_bad_and_strangers_plans_and_times_its_events_from_its_commanders(tmp_path):
    """A stranger's plan published first (it moved the payload event 12.5 s on a5dd7e6) is refused: sitl takes
    only the plan whose id the system that armed it sent over MAVLink (NAMED_VALUE_INT QB_PLAN)."""
    import time

    from bridge.keys import VehicleKeys
    from bridge.zenoh_session import ZenohFlags, open_session
    from tests.sitl_harness import arm_with_retries, report, set_mode, sitl

    rep_path = tmp_path / "sitl.json"
    with sitl(tmp_path, "--report", str(rep_path), scenario="payload") as v:
        s = open_session(ZenohFlags(connect=(v.zenoh_endpoint,), listen=()))
        commander, stranger = v.connect(source_system=245), v.connect(source_system=250)
        try:
            pub = s.declare_publisher(VehicleKeys("qball2_0").outer_loop_plan)
            time.sleep(0.5)
            now = time.time()
            pub.put(plan_epoch.encode(plan_epoch.PlanEpoch(now + 15.5, 99)))   # the stranger's, first
            time.sleep(0.2)
            set_mode(commander, "GUIDED_NOGPS")
            arm_with_retries(commander)
            stranger.mav.named_value_int_send(0, plan_epoch.PLAN_BINDING.encode(), 99)   # not the commander
            commander.mav.named_value_int_send(0, plan_epoch.PLAN_BINDING.encode(), plan_epoch.binding_value(7))
            time.sleep(0.3)
            pub.put(plan_epoch.encode(plan_epoch.PlanEpoch(now + 15.5, 99)))   # again, after the binding
            good = plan_epoch.encode(plan_epoch.PlanEpoch(now + 3.0, 7))
            for data in (b"junk", good[:8] + np.float64(np.inf).tobytes() + good[16:], good,
                         plan_epoch.encode(plan_epoch.PlanEpoch(now + 9.0, 8))):
                pub.put(data)
                time.sleep(0.2)
            time.sleep(0.5)
        finally:
            s.close()
            commander.close()
            stranger.close()
        v.connect().close()        # still serving
    rep = report(rep_path)
    ev = rep["events"]
    assert ev["rejected"] == {"size": 1, "non_finite": 1, "not_the_commanders": 2}
    assert ev["plan_id"] == 7 and ev["plans_ignored"] == 1
    assert ev["zero_realtime_s"] == pytest.approx(now + 3.0)
    assert rep["mavlink"]["rejected"]["plan_binding_not_from_commander"] == 1


def test_a_plan_id_above_int32_survives_named_value_ints_signed_field():
    assert plan_epoch.binding_value(0xFFFF_FFFF) == -1 and plan_epoch.binding_value(-1 & 0xFFFF_FFFF) & 0xFFFF_FFFF \
        == 0xFFFF_FFFF
    assert plan_epoch.binding_value(7) == 7 and plan_epoch.binding_value(1 << 31) & 0xFFFF_FFFF == 1 << 31
