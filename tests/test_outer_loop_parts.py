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
from outer_loop.flight_plan import HOLD, LAND, SETTLE, TAKEOFF, TRACK, FlightPlan
from outer_loop.pose_input import PoseInput
from outer_loop.references import by_name

SCALE = CommandScale(1.611824669, 1.611824669, 7.7168, 1.19)
CLIMB = attitude_target.ClimbScale(2.5, 1.5)


def test_plan_takes_off_smoothly_to_the_start_point_then_flies_the_trajectory():
    plan = FlightPlan(by_name("lemniscate"), np.array([0.0, 0.0, 0.0, 0.3]))
    first = by_name("lemniscate").sample(0.0)
    assert plan.phase(0.0) == TAKEOFF and plan.phase(plan.takeoff_s + 0.1) == SETTLE
    assert plan.phase(plan.track_start_s + 1) == TRACK and plan.phase(plan.track_end_s + 0.5) == HOLD
    assert plan.phase(plan.land_s + 0.1) == LAND
    assert np.allclose(plan.reference(0.0)[0:8], [0, 0, 0, 0.3, 0, 0, 0, 0])
    assert np.allclose(plan.reference(plan.takeoff_s - 1e-9)[0:4], first[0:4], atol=1e-6)
    assert np.allclose(plan.reference(plan.track_start_s + 12.3), by_name("lemniscate").sample(12.3))
    # velocity is the derivative of position along the take-off
    t, h = 1.1, 1e-6
    assert np.allclose((plan.reference(t + h)[0:4] - plan.reference(t)[0:4]) / h, plan.reference(t)[4:8], atol=1e-4)


def test_normalized_command_becomes_the_targets_of_7_10_clamped_with_the_yaw_integrated():
    enc = NormalizedEncoder(SCALE, CLIMB, tilt_max_rad=math.radians(35), yaw0_rad=0.2)
    phi, theta, climb, yaw_rate = enc.targets([0.1, -0.05, 0.02, 0.5])
    assert theta == pytest.approx(0.1 * 1.611824669) and phi == pytest.approx(-0.05 * 1.611824669)
    assert climb == pytest.approx(0.02 * 7.7168) and yaw_rate == pytest.approx(0.595)
    phi, theta, _, _ = enc.targets([1.0, 1.0, 0.0, 0.0])
    assert math.hypot(phi, theta) == pytest.approx(math.radians(35))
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
