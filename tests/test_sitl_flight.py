"""A pymavlink client flies `sitl` as it would an ArduCopter in GUIDED_NOGPS (in lockstep: tools.flights.lockstep, the
client's frames over a socketpair to sitl's own code, simulated time)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink import mavutil

from bridge import frames
from tools.flights.lockstep import LockstepSitl

M = mavutil.mavlink


class Flight:
    """Streams a setpoint at 50 Hz while recording what the vehicle reports (boot time)."""

    def __init__(self, v: LockstepSitl, m):
        self.v, self.m = v, m
        self.pos: list[tuple[float, float, float]] = []   # (t_boot_s, z_ned, vz_ned)
        self.att: list[tuple[float, float, float]] = []   # (t_boot_s, roll, pitch)
        self.texts: list[tuple[float, str]] = []
        self.modes: list[str] = []

    def _record(self, msgs) -> None:
        for msg in msgs:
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
        """Send (roll, 0, 0) + thrust at 50 Hz for `seconds` (None: send nothing)."""
        q = [float(x) for x in frames.quat_from_euler(roll_ned or 0.0, 0.0, 0.0)]  # NED roll = W roll; yaw 0 = north
        send = None if roll_ned is None else (
            lambda mav: mav.set_attitude_target_send(0, 1, 1, 7, q, 0, 0, 0, thrust))
        self._record(self.v.stream(self.m, seconds, send))

    def window(self, series, t0: float, t1: float) -> np.ndarray:
        a = np.array(series)
        return a[(a[:, 0] >= t0) & (a[:, 0] <= t1)]


def _param(v, m, name: str, value: float | None = None) -> float:
    """PARAM_SET (value given) or PARAM_REQUEST_READ; the vehicle's PARAM_VALUE answer."""
    if value is None:
        m.mav.param_request_read_send(1, 1, name.encode(), -1)
    else:
        m.mav.param_set_send(1, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
    (pv, *_) = [x for x in v.stream(m, 0.1) if x.get_type() == "PARAM_VALUE" and x.param_id == name]
    return pv.param_value


def test_guided_nogps_climb_hold_tilt_and_setpoint_timeout():
    v = LockstepSitl(("--warmup", "1", "--scenario", "nominal"))
    m = v.client()
    v.stream(m, 1.5)
    assert m.messages["HEARTBEAT"].type == 2 and m.messages["HEARTBEAT"].autopilot == 3
    assert m.flightmode == "STABILIZE" and not m.motors_armed()
    assert _param(v, m, "GUID_TIMEOUT", 1.0) == 1.0
    up_cm_s = _param(v, m, "WPNAV_SPEED_UP")
    for name in ("LOCAL_POSITION_NED", "ATTITUDE"):
        assert v.command(m, M.MAV_CMD_SET_MESSAGE_INTERVAL, getattr(M, f"MAVLINK_MSG_ID_{name}"), 20000) == 0
    assert v.command(m, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                     m.mode_mapping()["GUIDED_NOGPS"]) == 0
    assert v.command(m, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    f = Flight(v, m)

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
