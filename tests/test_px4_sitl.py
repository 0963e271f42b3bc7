"""outer-loop and its Commander speaking PX4's dialect to the real PX4 SITL (SIH) in OFFBOARD.

Run by hand: PX4_SITL=<PX4-Autopilot>/build/px4_sitl_default python -m pytest -m px4 -n0 tests/test_px4_sitl.py
(30-90 s a test; docs/HARDWARE.md says how to build PX4). Without PX4_SITL every test here is skipped,
saying so. The first two fly the Commander alone as PX4 requires it: setpoints streamed before the switch,
OFFBOARD, then arming; a climb to 1 m through the PX4 encoding's own climb loop (bridge.px4_attitude_target)
on PX4's LOCAL_POSITION_NED; then it lands, or the stream stops and PX4's offboard-loss failsafe takes over.
The rest fly `outer-loop` itself (tools.flights.px4_flight: px4-mocap's poses from SIH's ground truth, the
run-book's parameters): ECPD and GRNN on both of the paper's trajectories, z~ at most 5 cm and a take-off at
most 10 cm above the start height; killed mid-flight, PX4's offboard-loss failsafe lands it."""
from __future__ import annotations

import math
import struct
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from bridge.attitude_target import WIRE_SIZE, to_wire_float32
from bridge.autopilot_dialect import PX4
from bridge.px4_attitude_target import PX4_TYPE_MASK, encode_px4_fields, px4_thrust
from bridge.lab import runbook
from outer_loop.commander import Commander
from tools.flights import px4_flight, px4_sitl

BUILD = px4_sitl.default_build()
pytestmark = [pytest.mark.px4,
              pytest.mark.skipif(not px4_sitl.usable_build(BUILD),
                                 reason="no PX4 SITL build: set PX4_SITL to <PX4-Autopilot>/build/px4_sitl_default")]

TAU_CLIMB_S, GRAVITY, TILT_MAX = 0.35, 9.81, 0.6   # the encoder's climb loop (a profile's, later)
CLIMB_TO_M = 1.0
SETPOINT_PERIOD_S = 0.02                           # 50 Hz, past PX4's 2 Hz minimum


class Offboard:
    """A Commander and the setpoint stream PX4 needs around it (the Commander's idle sends it while waiting)."""

    def __init__(self, url: str):
        self.c = Commander(url)
        self.dialect = self.c.wait_vehicle(30.0)
        self.z = self.vz = float("nan")
        self.climb = 0.0
        self.hover = 0.5
        self.streaming = True
        self._next = 0.0
        self._fields = np.zeros(WIRE_SIZE)
        poll = self.c.poll

        def poll_and_track():
            got = poll()
            for m in got:
                if m.get_type() == "LOCAL_POSITION_NED":
                    self.z, self.vz = -m.z, -m.vz
            return got
        self.c.poll = poll_and_track
        self.c.idle = self.send_if_due

    def send_if_due(self) -> None:
        now = time.monotonic()
        if not self.streaming or now < self._next:
            return
        self._next = now + SETPOINT_PERIOD_S
        vz = 0.0 if math.isnan(self.vz) else self.vz   # none heard yet
        thrust = px4_thrust(self.climb, vz, 0.0, 0.0, self.hover, TAU_CLIMB_S, GRAVITY, TILT_MAX) if self.c.armed else 0.0
        encode_px4_fields(0.0, 0.0, 0.0, 0.0, thrust, self._fields)
        to_wire_float32(self._fields)
        f = [float(v) for v in self._fields]
        self.c.conn.mav.set_attitude_target_send(0, self.c.target, 1, PX4_TYPE_MASK, f[0:4], f[4], f[5], f[6], f[7])

    def set_int(self, name: str, value: int) -> None:
        """PARAM_SET of an INT32 parameter as PX4 takes it (its bytes in the float), read back to check."""
        bits = struct.unpack("<f", struct.pack("<i", value))[0]
        self.c.conn.mav.param_set_send(self.c.target, 1, name.encode(), bits, M.MAV_PARAM_TYPE_INT32)
        self.c.params.pop(name, None)
        assert self.c.read_params([name]).get(name) == value

    def take_off(self) -> dict:
        """Stream, OFFBOARD, arm, climb CLIMB_TO_M above the start; the times it took."""
        c = self.c
        self.hover = c.read_params(["MPC_THR_HOVER"])["MPC_THR_HOVER"]
        c.request_stream("LOCAL_POSITION_NED", 50.0)
        c.request_stream("EXTENDED_SYS_STATE", 4.0)
        c.wait(1.2)                      # setpoints streaming before the switch
        t0 = time.monotonic()
        c.set_mode(PX4.flown_mode)
        c.arm(10.0)
        t_armed = time.monotonic()
        z0 = self.z
        while time.monotonic() - t_armed < 10.0:
            self.climb = max(-0.5, min(0.5, (z0 + CLIMB_TO_M) - self.z))
            c.wait(SETPOINT_PERIOD_S)
        return {"z0": z0, "armed_s": t_armed - t0, "height_m": self.z - z0, "mode": c.custom_mode}

    def wait_disarmed(self, timeout_s: float) -> float:
        t0 = time.monotonic()
        while self.c.armed and time.monotonic() - t0 < timeout_s:
            self.c.wait(0.1)
        return time.monotonic() - t0


@pytest.fixture
def vehicle(tmp_path):
    sitl = px4_sitl.start(BUILD, tmp_path / "px4")
    v = None
    try:
        v = Offboard(sitl.commander_url)
        yield v
    finally:
        if v is not None:
            v.c.close()
        sitl.stop()


def test_offboard_after_streamed_setpoints_then_the_dialects_land_disarms_it(vehicle):
    assert vehicle.dialect is PX4
    up = vehicle.take_off()
    print(f"PX4 SIH: armed {up['armed_s']:.2f} s after OFFBOARD was asked; {up['height_m']:.3f} m up after 10 s")
    assert up["mode"] == PX4.flown_mode
    assert 0.6 * CLIMB_TO_M < up["height_m"] < 1.5 * CLIMB_TO_M
    t0 = time.monotonic()
    vehicle.c.land()
    while vehicle.c.custom_mode != PX4.land_mode and time.monotonic() - t0 < 3.0:
        vehicle.c.wait(0.1)
    assert vehicle.c.custom_mode == PX4.land_mode
    took = vehicle.wait_disarmed(40.0)
    print(f"PX4 SIH: AUTO.LAND disarmed it {took:.1f} s after land()")
    assert not vehicle.c.armed
    # down on the floor by PX4's own land detector (EXTENDED_SYS_STATE), not by its height estimate: on SIH's
    # GPS that drifted 0.26 m between the take-off and the landing in one run
    assert vehicle.c.landed is True


def test_when_the_setpoints_stop_px4s_offboard_loss_failsafe_lands_it(vehicle):
    vehicle.set_int("COM_OBL_RC_ACT", 4)          # the offboard-loss action: Land mode
    loss_s = vehicle.c.read_params(["COM_OF_LOSS_T"])["COM_OF_LOSS_T"]
    up = vehicle.take_off()
    assert 0.6 * CLIMB_TO_M < up["height_m"]
    vehicle.streaming = False                     # the outer loop is gone
    t0 = time.monotonic()
    while vehicle.c.custom_mode == PX4.flown_mode and time.monotonic() - t0 < loss_s + 5.0:
        vehicle.c.wait(0.02)
    left = time.monotonic() - t0
    assert vehicle.c.custom_mode == PX4.land_mode, PX4.mode_name(vehicle.c.custom_mode)
    took = vehicle.wait_disarmed(60.0)
    print(f"PX4 SIH: left OFFBOARD for AUTO.LAND {left:.2f} s after the last setpoint (COM_OF_LOSS_T {loss_s:g} s), "
          f"disarmed {took:.1f} s later")
    # PX4 declares the signal lost COM_OF_LOSS_T after the last setpoint (its offboardCheck); the mode is seen
    # in the next HEARTBEAT, which its onboard link sends at 1 Hz
    assert left < loss_s + 1.0 + 1.0
    assert not vehicle.c.armed


@pytest.mark.parametrize("scheme", ["ecpd", "grnn"])
@pytest.mark.parametrize("trajectory", ["lemniscate", "circle"])
@pytest.mark.parametrize("layout", px4_flight.LAYOUTS)
def test_outer_loop_flies_the_papers_trajectories_on_px4(tmp_path, layout, scheme, trajectory):
    r = px4_flight.fly(BUILD, layout, scheme, tmp_path, trajectory)
    assert r["returncode"] == 0, r["stdout"]
    s = r["score"]
    print(f"PX4 SIH {layout} {scheme} {trajectory}: x~ {s['x']:.4f} y~ {s['y']:.4f} z~ {s['z']:.4f} m, take-off "
          f"overshoot {r['takeoff_overshoot_m']:.3f} m; PX4's estimate RMS {r['estimate_rms_m']} m")
    assert s["z"] <= 0.05
    assert r["takeoff_overshoot_m"] <= 0.1
    assert r["outer_loop"]["inertial_check"]["failed"] is None
    if layout == "mocap":   # the run-book as written, and PX4's EKF on the forwarded poses, not on SIH's GPS
        assert r["vision_forwarder"]["parameter_warnings"] == []
        assert r["vision_forwarder"]["counts"]["sent"] > 1000
        # on SIH's GPS its estimate sat 0.2-0.5 m RMS off the truth on some axis in every flight; on the poses
        # within about 0.05 m in x and z, and within 0.14 m in y on the lemniscate (its fastest axis: the lag of the
        # estimate, the monitor stamping on arrival, included)
        assert max(r["estimate_rms_m"]) < 0.2


def test_killed_mid_flight_px4s_offboard_loss_failsafe_lands_it(tmp_path):
    params = {p.name: p.value for p in runbook.load_runbook(runbook.PX4_RUNBOOK)}
    r = px4_flight.fly(BUILD, "mocap", "grnn", tmp_path, kill_after_s=20.0)
    k = r["after_kill"]
    print(f"PX4 SIH after SIGKILL: {k}")
    # PX4 declares the signal lost COM_OF_LOSS_T after the last setpoint; the monitor sees the mode in the next
    # HEARTBEAT (1 Hz on PX4's ground-station link)
    assert k["land_mode_s"] is not None and k["land_mode_s"] <= params["COM_OF_LOSS_T"] + 1.0 + 0.2
    assert k["disarmed_s"] is not None and k["max_climb_m"] < 0.2
