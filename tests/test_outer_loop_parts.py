"""The pure parts of the outer-loop process: the flight plan, the command encoding, the log, the pose input."""
from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest

from bridge import attitude_target, pose_codec
from bridge.command_encoding import CommandScale, NonFiniteCommand, NormalizedEncoder, encode_direct
from bridge.actuator_target import DirectScale
from outer_loop.flight_log import COLUMNS, read_log
from outer_loop.flight_plan import (HOLD, LAND, SETTLE, TAKEOFF, TAKEOFF_ACCEL_M_S2, TAKEOFF_LEAD_M, TAKEOFF_SPEED_M_S,
                                     TRACK, FlightPlan)
from outer_loop.pose_input import PoseInput
from outer_loop.references import by_name

SCALE = CommandScale(1.611824669, 1.611824669, 7.7168, 1.19)
CLIMB = attitude_target.ClimbScale(2.5, 1.5)


def _fly_plan(plan, lift_at_s: float, lag_s: float = 0.3, until_s: float = 60.0, dt: float = 0.002):
    """A vehicle that stays on the ground until lift_at_s, then follows the reference with a first-order lag."""
    pos = plan.start_w[0:3].copy()
    vel = np.zeros(3)
    rows = []
    for k in range(int(until_s / dt)):
        t = k * dt
        plan.advance(t, pos, vel)
        ref = plan.reference(t)
        if t >= lift_at_s:
            # on the ground the outer loop asks for a plain climb (TAKEOFF_SPEED_M_S); airborne, it flies the law
            if plan.on_ground:
                target = pos + np.array([0.0, 0.0, TAKEOFF_SPEED_M_S * dt])
            else:
                target = pos + (ref[0:3] - pos) * dt / lag_s
            vel = (target - pos) / dt
            pos = target
        rows.append((t, plan.phase(t), *pos, *ref[0:8]))
    return rows


def test_take_off_waits_for_a_vehicle_that_has_not_lifted_and_arrives_at_rest():
    traj = by_name("lemniscate")
    first = traj.sample(0.0)
    plan = FlightPlan(traj, np.array([0.0, 0.0, 0.09, 0.3]))
    rows = _fly_plan(plan, lift_at_s=3.5)
    takeoff = [r for r in rows if r[1] == TAKEOFF]
    lead = max(r[7] - r[4] for r in takeoff)     # reference height above the vehicle's
    # the lead bound plus the braking distance
    assert lead < TAKEOFF_LEAD_M + TAKEOFF_SPEED_M_S ** 2 / (2 * TAKEOFF_ACCEL_M_S2) + 1e-3
    assert max(r[7] for r in rows[:len(takeoff)]) <= first[2] + 1e-9      # the reference never overshoots
    assert plan.takeoff_s is not None and plan.takeoff_s > 3.5
    on_ground = [r for r in takeoff if r[0] < 3.5]
    assert all(r[7] == 0.09 for r in on_ground)      # the reference waits at rest until the vehicle lifts
    # arrives at the start point with zero velocity; yaw turned to the trajectory's
    end = plan.reference(plan.takeoff_s)
    assert np.allclose(end[0:4], first[0:4], atol=1e-6) and np.allclose(end[4:8], 0.0)
    assert max(np.max(np.abs(r[8:12])) for r in takeoff) <= TAKEOFF_SPEED_M_S + 1e-9
    # then settle, track on the trajectory's own clock, hold, land
    t0 = plan.track_start_s
    assert plan.phase(t0 - 0.1) == SETTLE and plan.phase(t0 + 1) == TRACK
    assert np.allclose(plan.reference(t0 + 12.3), traj.sample(12.3))
    assert plan.phase(t0 + 35.0 + 0.5) == HOLD and plan.phase(t0 + 35.0 + 3.1) == LAND


def test_take_off_that_never_lifts_goes_to_land_after_the_timeout():
    from outer_loop.flight_plan import TAKEOFF_TIMEOUT_S
    plan = FlightPlan(by_name("hover"), np.array([0.0, 0.0, 0.0, 0.0]))
    rows = _fly_plan(plan, lift_at_s=1e9, until_s=TAKEOFF_TIMEOUT_S + 1.0, dt=0.01)
    assert rows[-1][1] == LAND and plan.takeoff_s is None
    assert max(r[7] for r in rows if r[1] == TAKEOFF) <= TAKEOFF_LEAD_M + TAKEOFF_SPEED_M_S ** 2 / (2 * TAKEOFF_ACCEL_M_S2) + 1e-3


def test_normalized_command_becomes_the_targets_of_7_10_clamped_with_the_yaw_integrated():
    enc = NormalizedEncoder(SCALE, CLIMB, tilt_max_rad=math.radians(35), yaw0_rad=0.2)
    d = attitude_target.decode(enc.encode([0.1, -0.05, 0.02, 0.5], 0.0), CLIMB)
    phi, theta, yaw = d.euler_w
    assert theta == pytest.approx(0.1 * 1.611824669) and phi == pytest.approx(-0.05 * 1.611824669)
    assert yaw == pytest.approx(0.2) and enc.sent == pytest.approx((phi, theta, 0.02 * 7.7168))
    assert d.climb_rate_m_s == pytest.approx(0.02 * 7.7168)
    # the yaw rate rides as body-rate feed-forward: omega = W(eta) (0, 0, psidot)
    assert d.body_rates_flu == pytest.approx((-math.sin(theta) * 0.595, math.sin(phi) * math.cos(theta) * 0.595,
                                              math.cos(phi) * math.cos(theta) * 0.595))
    d = attitude_target.decode(enc.encode([1.0, 1.0, 0.0, 0.0], 0.0), CLIMB)
    assert math.hypot(*d.euler_w[0:2]) == pytest.approx(math.radians(35))
    for _ in range(100):
        msg = enc.encode([0.0, 0.0, 0.1, 0.5], 0.002)
    assert enc.yaw_target == pytest.approx(0.2 + 100 * 0.002 * 0.595)
    back = attitude_target.decode(msg, CLIMB)
    assert back.euler_w[2] == pytest.approx(enc.yaw_target)
    assert back.climb_rate_m_s == pytest.approx(min(0.1 * 7.7168, 2.5))
    with pytest.raises(NonFiniteCommand):
        enc.encode([math.nan, 0, 0, 0], 0.002)
    with pytest.raises(NonFiniteCommand):
        encode_direct([17.0, math.inf, 0, 0], DirectScale(48.0, (2.4, 2.4, 0.8)))
    level = attitude_target.decode(enc.level(), CLIMB)
    assert level.euler_w[0:2] == pytest.approx((0.0, 0.0)) and level.climb_rate_m_s == 0.0


def test_log_survives_a_sigkill_with_all_but_the_cycle_being_written(tmp_path):
    path = tmp_path / "k.qblog"
    code = (f"import os, signal\nfrom outer_loop.flight_log import FlightLogWriter\n"
            f"w = FlightLogWriter({str(path)!r}, {{'scheme': 'x'}})\n"
            f"for i in range(1000):\n    w.row[0] = i\n    w.write()\n"
            f"os.kill(os.getpid(), signal.SIGKILL)\n")
    p = subprocess.run([sys.executable, "-c", code], cwd=os.getcwd())
    assert p.returncode == -9
    meta, rows = read_log(path)
    assert meta["scheme"] == "x" and list(meta["columns"]) == list(COLUMNS)
    assert len(rows) == 1000 and np.array_equal(rows[:, 0], np.arange(1000))
    with open(path, "ab") as f:          # a torn record is dropped, not misread
        f.write(b"\x00" * 13)
    assert len(read_log(path)[1]) == 1000


class _Sample:
    def __init__(self, payload: bytes):
        self.payload = type("P", (), {"to_bytes": lambda _self: payload})()


def _ring(payloads):
    """A stand-in for the subscriber's try_recv over these payloads."""
    it = iter([_Sample(p) for p in payloads])
    return lambda: next(it, None)


def test_pose_input_orders_counts_and_refuses():
    pi = PoseInput()
    q = np.array([math.cos(0.2), 0, 0, math.sin(0.2)])
    payloads = [pose_codec.encode(pose_codec.Pose(seq, t, np.array([1.0, 2.0, 3.0]), q))
                for seq, t in ((2, 10.2), (1, 10.1))]
    payloads += [b"garbage", pose_codec.encode(pose_codec.Pose(3, 10.3, np.zeros(3), q, flags=pose_codec.FLAG_TRUTH))]
    got = pi.take(_ring(payloads), now_rt=10.35)
    assert [g[2] for g in got] == [1, 2]                 # capture order
    assert got[0][1] == pytest.approx((1.0, 2.0, 3.0, 0.4))
    c = pi.counters()
    assert c["received"] == 4 and c["accepted"] == 2 and c["rejected_total"] == 2
def test_a_telemetry_gap_is_not_a_lost_vehicle_but_a_missing_heartbeat_is():
    """Silence past the link timeout is a gap (the caller flies on or levels); only a HEARTBEAT gone for
    HEARTBEAT_LOST_S (or a closed link) is a lost vehicle."""
    import time

    from outer_loop.commander import HEARTBEAT_LOST_S, Commander, VehicleLost
    from tests.sitl_harness import free_port

    c = Commander(f"udpin:127.0.0.1:{free_port()}", link_timeout_s=0.5)
    try:
        now = time.monotonic()
        c.last_rx = c.last_heartbeat = now
        assert not c.telemetry_gap()
        c.check_link()
        c.last_rx = now - 0.6
        c.last_heartbeat = now - 0.6
        assert c.telemetry_gap()
        c.check_link()                                    # a gap: no exception
        c.last_heartbeat = now - HEARTBEAT_LOST_S - 0.1
        with pytest.raises(VehicleLost, match="no vehicle HEARTBEAT"):
            c.check_link()
        c.last_heartbeat, c.closed = now, True
        with pytest.raises(VehicleLost, match="closed"):
            c.check_link()
    finally:
        c.conn.close()


def test_the_commander_records_a_change_of_any_watched_parameter_and_only_those():
    """ArduPilot broadcasts PARAM_VALUE when anyone sets a parameter: a watched one that changes is recorded
    (the cycle decision then lands the vehicle), an unwatched one or the same value is not."""
    from pymavlink.dialects.v20 import ardupilotmega as M

    from outer_loop.commander import Commander
    from tests.sitl_harness import free_port

    vehicle = M.MAVLink(None, srcSystem=1, srcComponent=1)
    parser = M.MAVLink(None)

    def frames(*msgs):
        out = []
        for m in msgs:
            out += parser.parse_buffer(bytes(m.pack(vehicle))) or []
        return out

    c = Commander(f"udpin:127.0.0.1:{free_port()}")
    try:
        c.watch({"GUID_OPTIONS": 0.0, "WPNAV_SPEED_UP": 250.0})
        pv = lambda name, value: M.MAVLink_param_value_message(name.encode(), value, 9, 30, 0)  # noqa: E731
        c._read = lambda: frames(pv("GUID_OPTIONS", 0.0), pv("WPNAV_SPEED_UP", 250.0), pv("LAND_SPEED", 10.0))
        c.poll()
        assert c.changed_params == {}
        c._read = lambda: frames(pv("GUID_OPTIONS", 8.0))
        c.poll()
        assert c.changed_params == {"GUID_OPTIONS": 8.0}
    finally:
        c.close()


def test_over_udp_the_commander_replies_to_the_vehicle_it_heard_and_heartbeats_as_outer_loop():
    """udpin: the vehicle (ArduPilot SITL's udpclient serial port) speaks first; every reply must go back to
    the address it spoke from, under outer-loop's own system id (bridge.identities)."""
    import time

    from pymavlink.dialects.v20 import ardupilotmega as M

    from bridge.identities import SYSTEM_IDS
    from tests.sitl_harness import vehicle_heartbeating_to_commander

    with vehicle_heartbeating_to_commander(M.MAV_AUTOPILOT_ARDUPILOTMEGA) as (c, vehicle, _):
        c.wait_vehicle(2.0)
        c.conn.mav.param_request_read_send(1, 1, b"WPNAV_SPEED_UP", -1)
        parser = M.MAVLink(None)
        got = []
        t_end = time.monotonic() + 2.0
        while time.monotonic() < t_end and not any(m.get_type() == "PARAM_REQUEST_READ" for m in got):
            got += parser.parse_buffer(vehicle.recv(4096)) or []
        assert any(m.get_type() == "PARAM_REQUEST_READ" for m in got)
        assert {m.get_srcSystem() for m in got} == {SYSTEM_IDS["outer-loop"]}


@pytest.mark.parametrize("now_ns, anchor_ns", [(10_000_000, 3_000_000), (10_000_000, 10_000_000),
                                               (10_000_000, 17_999_999), (5, 1_000_000_007)])
def test_an_aligned_loop_starts_on_the_other_loops_grid_plus_its_offset(now_ns, anchor_ns):
    from bridge.realtime import aligned_start_ns

    period, offset = 2_000_000, 800_000
    start = aligned_start_ns(now_ns, anchor_ns, period, offset)
    assert now_ns <= start < now_ns + period
    assert (start - anchor_ns - offset) % period == 0
