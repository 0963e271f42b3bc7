"""A pymavlink client flies the live `sitl` as it would an ArduCopter in GUIDED_NOGPS."""
from __future__ import annotations

import math
import time

import numpy as np
import pytest

from bridge import frames
from tests.sitl_harness import arm_with_retries, set_interval, set_mode, set_param, sitl



class Flight:
    """Streams a setpoint at 50 Hz (wall) while recording what the vehicle reports (boot time)."""

    def __init__(self, m):
        self.m = m
        self.pos: list[tuple[float, float, float]] = []   # (t_boot_s, z_ned, vz_ned)
        self.att: list[tuple[float, float, float]] = []   # (t_boot_s, roll, pitch)
        self.texts: list[tuple[float, str]] = []
        self.modes: list[str] = []

    def _drain(self) -> None:
        while True:
            msg = self.m.recv_match(blocking=False)
            if msg is None:
                return
            kind = msg.get_type()
            if kind == "LOCAL_POSITION_NED":
                self.pos.append((msg.time_boot_ms / 1e3, msg.z, msg.vz))
            elif kind == "ATTITUDE":
                self.att.append((msg.time_boot_ms / 1e3, msg.roll, msg.pitch))
            elif kind == "STATUSTEXT":
                self.texts.append((self.now(), msg.text))
            elif kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
                self.modes.append(self.m.flightmode)

    def now(self) -> float:
        return self.pos[-1][0] if self.pos else 0.0

    def fly(self, seconds: float, roll_ned: float | None, thrust: float = 0.5) -> None:
        """Send (roll, 0, 0) + thrust at 50 Hz for `seconds` of vehicle time (None: send nothing)."""
        self._drain()
        t_end = self.now() + seconds
        q = frames.quat_from_euler(roll_ned or 0.0, 0.0, 0.0)  # NED roll = W roll; yaw 0 = north
        while self.now() < t_end:
            if roll_ned is not None:
                self.m.mav.set_attitude_target_send(0, self.m.target_system, 1, 7, [float(v) for v in q],
                                                    0, 0, 0, thrust)
            time.sleep(0.02)
            self._drain()

    def window(self, series, t0: float, t1: float) -> np.ndarray:
        a = np.array(series)
        return a[(a[:, 0] >= t0) & (a[:, 0] <= t1)]


def test_guided_nogps_climb_hold_tilt_and_setpoint_timeout(tmp_path):
    with sitl(tmp_path, "--warmup", "1") as v:
        m = v.connect()
        assert m.messages["HEARTBEAT"].type == 2 and m.messages["HEARTBEAT"].autopilot == 3
        assert m.flightmode == "STABILIZE" and not m.motors_armed()
        set_param(m, "GUID_TIMEOUT", 1.0)
        m.mav.param_request_read_send(m.target_system, 1, b"WPNAV_SPEED_UP", -1)
        up_cm_s = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=3).param_value
        set_interval(m, "LOCAL_POSITION_NED", 50)
        set_interval(m, "ATTITUDE", 50)
        set_mode(m, "GUIDED_NOGPS")
        arm_with_retries(m)
        f = Flight(m)

        # Thrust 0.6 is a climb rate of (0.6 - 0.5) * 2 * WPNAV_SPEED_UP.
        f.fly(5.0, 0.0, thrust=0.6)
        expected = (0.6 - 0.5) * 2 * up_cm_s / 100.0
        w = f.window(f.pos, f.now() - 1.5, f.now())
        climb = -w[:, 2].mean()
        assert climb == pytest.approx(expected, rel=0.05), (climb, expected)

        # 0.5 holds altitude: the climb decays with the climb loop's ~0.7 s time constant, then stays put.
        f.fly(5.0, 0.0, thrust=0.5)
        w = f.window(f.pos, f.now() - 2.0, f.now())
        assert np.abs(w[:, 2]).max() < 0.01
        assert np.ptp(w[:, 1]) < 0.02

        # A 10 deg roll target is flown within 1 deg.
        f.fly(2.0, math.radians(10.0))
        w = f.window(f.att, f.now() - 0.5, f.now())
        assert np.degrees(np.abs(w[:, 1] - math.radians(10.0))).max() < 1.0
        t_last = f.now()

        # Setpoints stop: after GUID_TIMEOUT it levels (within 0.5 s), holds altitude, says so, keeps its mode.
        f.fly(4.0, None)
        timeout_texts = [t for t, text in f.texts if "no setpoint" in text]
        assert timeout_texts, f.texts
        level_by = t_last + 1.0 + 0.5
        w = f.window(f.att, level_by, f.now())
        assert np.degrees(np.abs(w[:, 1:3])).max() < 1.0
        z = f.window(f.pos, t_last + 1.0, f.now())[:, 1]
        assert np.abs(z - z[0]).max() < 0.1
        assert f.modes and set(f.modes) == {"GUIDED_NOGPS"}
        assert m.motors_armed()
