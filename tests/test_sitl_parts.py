"""The pure parts of the live `sitl`: autopilot behaviour, target translation, parameters, mocap, timing stats."""
from __future__ import annotations

import math

import numpy as np
import pytest

from bridge import actuator_target, attitude_target
from bridge.attitude_target import DecodedTarget
from bridge.clock import monotonic_ns
from bridge.realtime import DeadlineClock, LatenessStats
from sitl.autopilot import GUIDED_NOGPS, LAND, Autopilot, CommandRefused
from sitl.ground import ground_contact
from sitl.guided_target import GuidedTranslator, TargetOutOfRange, check_ranges
from sitl.simulation import Simulation
from sitl.mocap_emulator import MocapEmulator
from sitl.params import FORCE_ARM_MAGIC, ParamStore, SetRefused, vehicle_params
from sitl.scenario import load_scenario
from sitl.vehicle import ATTITUDE_THRUST, DIRECT, TARGETS
from sitl.vehicle_profile import load_profile

PROFILE = load_profile("qball2")
DT = 0.002


def autopilot(warmup=1.0) -> Autopilot:
    params = ParamStore(vehicle_params(PROFILE))
    return Autopilot(params, GuidedTranslator(0.61, 48.0), warmup)


def test_arming_waits_for_the_checks_unless_forced_and_never_in_land():
    ap = autopilot(warmup=2.0)
    with pytest.raises(CommandRefused, match="PreArm"):
        ap.arm(t=1.0)
    ap.arm(t=1.0, force_code=FORCE_ARM_MAGIC)
    assert ap.armed
    ap.disarm(t=1.0, landed=True)
    ap.set_mode(LAND, 3.0)
    with pytest.raises(CommandRefused, match="not armable"):
        ap.arm(t=3.0)
    with pytest.raises(CommandRefused, match="unknown mode"):
        ap.set_mode(99, 3.0)


def test_disarming_in_the_air_needs_force():
    ap = autopilot(0.0)
    ap.arm(0.0)
    with pytest.raises(CommandRefused):
        ap.disarm(1.0, landed=False)
    ap.disarm(1.0, landed=False, force_code=FORCE_ARM_MAGIC)
    assert not ap.armed


def test_armed_on_the_ground_without_a_climb_disarms_after_disarm_delay():
    ap = autopilot(0.0)
    ap.set_mode(GUIDED_NOGPS, 0.0)
    ap.arm(0.0)
    out = np.zeros(4)
    t = 0.0
    while ap.armed and t < 20.0:
        ap.step(t, DT, 0.0, 1.0, 0.0, landed=True, out=out)
        t += DT
    assert t == pytest.approx(ap.params["DISARM_DELAY"], abs=0.01)
    assert any("Auto disarm" in e.text for e in ap.events)


def test_land_descends_at_land_speed_and_disarms_a_second_after_touchdown():
    ap = autopilot(0.0)
    ap.arm(0.0)
    ap.set_mode(LAND, 0.0)
    out = np.zeros(4)
    assert ap.step(0.0, DT, 0.0, 1.0, 0.0, landed=False, out=out) == TARGETS
    assert tuple(out) == (0.0, 0.0, -0.5, 0.0)
    t = 1.0
    while ap.armed:
        ap.step(t, DT, 0.0, 1.0, 0.0, landed=True, out=out)
        t += DT
    assert t - 1.0 == pytest.approx(1.0, abs=0.01)


def test_guided_timeout_levels_says_so_keeps_the_mode_and_setpoints_resume():
    ap = autopilot(0.0)
    ap.set_mode(GUIDED_NOGPS, 0.0)
    ap.arm(0.0)
    tilt = DecodedTarget((0.2, 0.0, 0.0), None, 0.3, None)
    ap.attitude_target(tilt, 0.0)
    out = np.zeros(4)
    timeout = ap.params["GUID_TIMEOUT"]   # the profile's (the QBall's 0.5 s)
    ap.step(timeout - 0.1, DT, 0.0, 1.0, 0.0, False, out)
    assert out[0] == 0.2 and not ap.timed_out
    ap.step(timeout + 0.01, DT, 0.0, 1.0, 0.0, False, out)
    # level; the altitude hold's climb starts at the last one asked (bumpless), and pulls back from there
    assert ap.timed_out and tuple(out[:2]) == (0.0, 0.0) and out[2] == pytest.approx(0.3) and ap.mode == GUIDED_NOGPS
    assert ap.system_status == "CRITICAL"
    ap.attitude_target(tilt, timeout + 1.0)
    ap.step(timeout + 1.0, DT, 0.0, 1.0, 0.0, False, out)
    assert out[0] == 0.2 and not ap.timed_out
    assert [e.text for e in ap.events][-1] == "Guided: setpoints resumed"


def test_setpoints_outside_guided_and_direct_without_the_setting_are_ignored():
    ap = autopilot(0.0)
    ap.arm(0.0)
    ap.attitude_target(DecodedTarget((0.3, 0.0, 0.0), None, 1.0, None), 0.0)   # STABILIZE
    out = np.zeros(4)
    assert ap.step(0.0, DT, 0.0, 1.0, 0.0, True, out) == DIRECT and not out.any()
    ap.set_mode(GUIDED_NOGPS, 0.0)
    ap.direct_target(np.array([30.0, 0.1, 0.0, 0.0]), 0.0)
    assert ap.direct is None and ap.counters["refused_commands"] == 2
    ap.params.set("QB_DIRECT_ENABLE", 1)
    ap.direct_target(np.array([30.0, 0.1, 0.0, 0.0]), 0.0)
    assert ap.step(0.0, DT, 0.0, 1.0, 0.0, False, out) == DIRECT and tuple(out) == (30.0, 0.1, 0.0, 0.0)


def test_outer_loop_encoding_gives_exactly_its_yaw_rate():
    """psi_q integrated by the sender, psidot as feed-forward -> psidot_d == psidot_max * u.

    The sender's yaw runs a step ahead of the vehicle's target here (it integrates,
    then sends): that offset of rate * dt decays with QB_YAW_TC; then the rates agree
    to rounding, at the sender's 100 Hz as at the vehicle's 500 Hz."""
    scale = attitude_target.ClimbScale(2.5, 1.5)
    for sender_every in (1, 5):
        tr = GuidedTranslator(0.61, 48.0)
        out = np.zeros(4)
        tr.inputs(DT, 0.4, 1.0, 0.0, False, 0.5, out)        # held: the yaw target follows the vehicle (0.4 rad)
        yaw, rate = 0.4, 1.19 * 0.7
        flown = []
        for k in range(5000):
            if k % sender_every == 0:
                yaw += rate * DT * sender_every
                tr.set(attitude_target.decode(attitude_target.encode(0.1, -0.05, yaw, rate, 0.2, scale), scale))
            tr.inputs(DT, 0.0, 1.0, 0.0, False, 0.5, out)
            flown.append(out[3])
        assert abs(flown[0] - rate) < rate * DT * sender_every / 0.5 + 1e-12
        assert np.abs(np.array(flown[-1000:]) - rate).max() < 1e-6 * rate
        assert out[0] == pytest.approx(0.1) and out[1] == pytest.approx(-0.05) and out[2] == pytest.approx(0.2)


def test_absolute_yaw_is_reached_through_the_yaw_target_and_rates_alone_integrate_tilt():
    tr = GuidedTranslator(0.61, 48.0)
    out = np.zeros(4)
    tr.inputs(DT, 1.0, 1.0, 0.0, False, 0.5, out)
    tr.set(DecodedTarget((0.0, 0.0, 0.0), None, 0.0, None))   # identity: nose north
    for _ in range(2500):
        tr.inputs(DT, 1.0, 1.0, 0.0, False, 0.5, out)
    assert tr.yaw_t == pytest.approx(0.0, abs=1e-3)
    tr.set(DecodedTarget(None, (1.0, 0.0, 0.0), None, 0.5))      # roll at 1 rad/s, thrust as thrust
    for _ in range(1000):
        kind = tr.inputs(DT, 0.0, 1.0, 0.0, False, 0.5, out)
    assert kind == ATTITUDE_THRUST and out[2] == pytest.approx(24.0)
    assert out[0] == pytest.approx(0.61)                        # clamped: no wind-up past the tilt limit


def test_out_of_range_rates_are_refused():
    with pytest.raises(TargetOutOfRange):
        check_ranges(DecodedTarget(None, (0.0, 0.0, 1e6), 0.0, None))


def test_parameters_refuse_what_arducopter_refuses():
    store = ParamStore(vehicle_params(PROFILE))
    assert store.set("DISARM_DELAY", 4.6) == 5.0             # integer type: rounded
    for name, value in (("WPNAV_SPEED_UP", 5.0), ("GUID_TIMEOUT", math.nan), ("ANGLE_MAX", 3000),
                        ("NO_SUCH_PARAM", 1.0)):
        with pytest.raises(SetRefused):
            store.set(name, value)
    assert store["ANGLE_MAX"] == 3500 and store["WPNAV_SPEED_UP"] == 250.0


def test_direct_controls_round_trip_and_refuse_what_is_out_of_range():
    scale = actuator_target.DirectScale(48.0, (2.4, 2.4, 0.8))
    c = actuator_target.encode(20.0, (0.1, -0.2, 0.05), scale)
    thrust, tau = actuator_target.decode(0, c, scale)
    assert thrust == pytest.approx(20.0) and np.allclose(tau, (0.1, -0.2, 0.05))
    assert c[1] == pytest.approx(0.2 / 2.4) and c[2] == pytest.approx(-0.05 / 0.8)  # FRD: pitch, yaw flip
    for group, controls in ((1, c), (0, [1.5] + c[1:]), (0, c[:3] + [-0.2] + c[4:]), (0, [math.nan] + c[1:])):
        with pytest.raises(actuator_target.RejectedControls):
            actuator_target.decode(group, controls, scale)


def test_ground_holds_the_vehicle_level_until_thrust_lifts_it():
    x = np.zeros(17)
    x[2], x[5] = -0.01, -1.0
    x[6:10] = (math.cos(0.1), math.sin(0.1), 0.0, 0.0)   # rolled: the legs level it
    x[10:13] = 1.0
    assert ground_contact(x, 0.0)
    assert x[2] == 0.0 and x[5] == 0.0 and np.allclose(x[6:10], (1, 0, 0, 0)) and not x[10:13].any()
    x[2] = 0.001
    assert not ground_contact(x, 0.0)


def test_live_sim_rests_on_the_floor_disarmed_and_lifts_off_when_asked():
    sim = Simulation(PROFILE, load_scenario("nominal"), warmup_s=0.0)
    for _ in range(500):
        sim.step()
    assert sim.vehicle.landed and sim.vehicle.x[2] == 0.0 and not sim.vehicle.x[13:17].any()
    sim.autopilot.set_mode(GUIDED_NOGPS, sim.t)
    sim.autopilot.arm(sim.t)
    for _ in range(1000):   # a client's stream of setpoints, one a step
        sim.autopilot.attitude_target(DecodedTarget((0.0, 0.0, 0.0), None, 0.5, None), sim.t)
        sim.step()
    assert not sim.vehicle.landed and sim.vehicle.x[2] > 0.3


def test_mocap_frames_come_at_the_rate_late_and_some_lost():
    mocap = dict(load_scenario("lab").mocap, dropout_probability=0.1, latency_s=0.012, latency_jitter_s=0.0)
    emu = MocapEmulator(mocap, np.random.default_rng(3))
    x = np.zeros(17)
    x[6] = 1.0
    got = []
    for k in range(5000):   # 10 s
        t = k * DT
        emu.capture(t, x)
        got += [(t, p) for p in emu.due(t)]
    seqs = [p.seq for _, p in got]
    assert emu.next_frame == 300 and len(got) + emu.dropped == 300
    assert 0.05 < emu.dropped / 300 < 0.15
    assert seqs == sorted(seqs)
    assert all(0.012 - 1e-9 <= t - p.capture_time_s < 0.012 + DT for t, p in got)


def test_lateness_stats_percentiles_and_misses():
    st = LatenessStats(2_000_000)
    for late_us in list(range(100)) + [5000]:
        st.record(0, late_us * 1000)
    s = st.summary()
    # the 51st of 101 samples is 50 us, reported as the upper edge of its 1 us bin
    assert s["lateness_us"]["p50"] == 51.0 and s["lateness_us"]["max"] == 5000.0
    assert s["misses"] == 1 and s["over_1ms"] == 1 and s["samples"] == 101


def test_deadline_clock_keeps_absolute_deadlines():
    clock = DeadlineClock(1_000_000)
    for _ in range(200):
        clock.wait()
    elapsed = monotonic_ns() - clock.start_ns
    # Never early; how late is the machine's business (tools.bench.bench_sitl_timing), not a test's.
    assert elapsed >= 200 * 1_000_000
    assert clock.stats.count == 200


def test_sitl_collects_and_freezes_the_heap_before_its_loop_clock_starts(monkeypatch):
    """The collection takes tens of milliseconds in a process with numba, zenoh and pymavlink loaded: done
    after the loop's clock started, it made every run's first ticks late by that much."""
    import gc
    from types import SimpleNamespace

    from sitl.main import SitlProcess

    order = []
    monkeypatch.setattr(gc, "collect", lambda *a: order.append("collect"))
    monkeypatch.setattr(gc, "freeze", lambda: order.append("freeze"))
    proc = SimpleNamespace(stop_reason=None)
    proc.start = lambda: order.append("start")
    proc.loop = SimpleNamespace(wait=lambda: order.append("wait"))
    proc.step = lambda: (order.append("step"), setattr(proc, "stop_reason", "done"))
    proc.shutdown = lambda: order.append("shutdown") or 0
    assert SitlProcess.run(proc) == 0
    assert order == ["collect", "freeze", "start", "wait", "step", "shutdown"]
