"""`sitl --vehicle px4_quad` as a PX4 client sees it (sitl.px4_autopilot): in process, on the simulation's own
clock (sitl.inprocess), through the real MAVLink server. Each rule is PX4 1.14's (the module's docstring says
where in PX4 it is); the flights against the real binary are tests/test_px4_sitl.py."""
from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from bridge.autopilot_dialect import PX4, px4_main_sub
from bridge.px4_attitude_target import PX4_TYPE_MASK, encode_px4_fields
from sitl.inprocess import SYSID, InProcessSitl
from sitl.params import FORCE_ARM_MAGIC
from sitl.px4_autopilot import AUTO_LAND, AUTO_LOITER, OFFBOARD, POSCTL

HOVER = 1.0 * 9.80665 / (4 * 5.0)   # px4_quad's plant: SIH_MASS g over four SIH_T_MAX


@pytest.fixture
def v():
    return InProcessSitl("nominal", profile="px4_quad")


def setpoint(v, thrust: float, roll: float = 0.0, type_mask: int = PX4_TYPE_MASK, q=None) -> None:
    f = np.zeros(8)
    encode_px4_fields(roll, 0.0, 0.0, 0.0, thrust, f)
    v.send(M.MAVLink_set_attitude_target_message(0, SYSID, 1, type_mask, list(f[0:4]) if q is None else q,
                                                 *f[4:7], f[7]))


def set_mode(v, custom_mode: int) -> int:
    acks = [m for m in v.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                 *px4_main_sub(custom_mode)) if m.get_type() == "COMMAND_ACK"]
    return acks[-1].result


def arm(v, force: bool = False) -> int:
    acks = [m for m in v.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, FORCE_ARM_MAGIC if force else 0)
            if m.get_type() == "COMMAND_ACK"]
    return acks[-1].result


def fly(v, seconds: float, thrust: float, roll: float = 0.0) -> None:
    """Setpoints at 100 Hz for this long."""
    for _ in range(int(round(seconds * 100))):
        setpoint(v, thrust, roll)
        v.step(0.01)


def airborne(v) -> None:
    """Streamed, OFFBOARD, armed, climbed for 2 s and held at the plant's hover thrust for 1 s."""
    setpoint(v, 0.0)
    assert set_mode(v, OFFBOARD) == M.MAV_RESULT_ACCEPTED
    assert arm(v) == M.MAV_RESULT_ACCEPTED
    fly(v, 2.0, 0.6)
    fly(v, 1.0, HOVER)


def texts(v) -> list[str]:
    return [e.text for e in v.sim.autopilot.events]


def test_it_heartbeats_as_px4_booted_in_position_mode(v):
    hb = v.server.tm.heartbeat()
    assert hb.autopilot == M.MAV_AUTOPILOT_PX4 and hb.custom_mode == POSCTL
    assert px4_main_sub(hb.custom_mode) == (3, 0)
    version = v.server.tm.build(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert version.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert not version.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST


def test_offboard_needs_setpoints_first_and_only_recent_ones(v):
    assert set_mode(v, OFFBOARD) == M.MAV_RESULT_FAILED
    assert "Switching to Offboard is currently not available" in texts(v)
    setpoint(v, 0.0)
    v.step(1.2)   # older than COM_OF_LOSS_T (1 s)
    assert set_mode(v, OFFBOARD) == M.MAV_RESULT_FAILED
    setpoint(v, 0.0)
    assert set_mode(v, OFFBOARD) == M.MAV_RESULT_ACCEPTED
    assert v.server.tm.heartbeat().custom_mode == OFFBOARD
    assert v.sim.autopilot.counters["setpoints_outside_offboard"] == 2


def test_setpoints_outside_offboard_are_not_flown(v):
    """PX4 publishes the attitude setpoint only in OFFBOARD: armed in POSCTL, a full-thrust stream lifts nothing."""
    assert arm(v) == M.MAV_RESULT_ACCEPTED
    fly(v, 1.0, 1.0)
    assert v.sim.vehicle.landed and v.sim.autopilot.counters["setpoints"] == 0


def test_collective_thrust_is_thrust_on_the_rotors_full_scale(v):
    """Thrust above the plant's hover fraction climbs; at it the vertical speed decays (SIH's drag) and holds."""
    airborne(v)
    x = v.sim.vehicle.x
    assert x[2] > 0.5
    zdot_before = x[5]
    fly(v, 2.0, HOVER)
    assert abs(x[5]) < 0.2 * abs(zdot_before) + 0.02
    # a roll setpoint is flown as an attitude (W roll positive: the y (west) velocity goes negative)
    fly(v, 1.0, HOVER / math.cos(0.1), roll=0.1)
    assert v.sim.eta[0] == pytest.approx(0.1, abs=0.02) and x[4] < -0.05


@pytest.mark.parametrize("action, mode", [(0, POSCTL), (4, AUTO_LAND), (5, AUTO_LOITER)],
                         ids=["position", "land", "hold"])
def test_a_lost_stream_falls_back_to_com_obl_rc_act_and_returns(v, action, mode):
    v.sim.params.set("COM_OBL_RC_ACT", action)
    airborne(v)
    v.step(0.9)
    assert v.sim.autopilot.mode == OFFBOARD
    v.step(0.2)   # past COM_OF_LOSS_T
    assert v.server.tm.heartbeat().custom_mode == mode
    assert any(t.startswith("Failsafe: no offboard signal") for t in texts(v))
    z = v.sim.vehicle.x[2]
    v.step(2.0)
    if mode == AUTO_LAND:
        assert v.sim.vehicle.x[2] < z - 0.6   # descending at MPC_LAND_SPEED (0.7 m/s), from the climb it had
    else:   # holding: level, the height kept
        assert abs(v.sim.vehicle.x[2] - z) < 0.3 and abs(v.sim.eta[0]) < 0.02
    setpoint(v, HOVER)
    v.step(0.01)
    assert v.sim.autopilot.mode == OFFBOARD   # a mode fallback clears with its condition
    assert v.sim.autopilot.counters["offboard_losses"] == 1


def test_a_lost_stream_with_disarm_as_the_action_disarms(v):
    v.sim.params.set("COM_OBL_RC_ACT", 7)
    airborne(v)
    v.step(1.1)
    assert not v.sim.autopilot.armed


def test_auto_land_lands_and_disarms_after_com_disarm_land(v):
    airborne(v)
    assert set_mode(v, AUTO_LAND) == M.MAV_RESULT_ACCEPTED
    t = 0.0
    while v.sim.autopilot.armed and t < 20.0:
        v.step(0.1)
        t += 0.1
    assert not v.sim.autopilot.armed and v.sim.vehicle.landed
    assert "Landing detected: disarming" in texts(v)


def test_armed_without_a_take_off_disarms_after_com_disarm_prflt(v):
    setpoint(v, 0.0)
    set_mode(v, OFFBOARD)
    assert arm(v) == M.MAV_RESULT_ACCEPTED
    fly(v, 9.5, 0.0)
    assert v.sim.autopilot.armed
    fly(v, 1.0, 0.0)
    assert not v.sim.autopilot.armed


def test_disarming_in_the_air_needs_force(v):
    airborne(v)
    acks = v.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    assert acks[-1].result == M.MAV_RESULT_FAILED and v.sim.autopilot.armed
    acks = v.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE_ARM_MAGIC)
    assert acks[-1].result == M.MAV_RESULT_ACCEPTED and not v.sim.autopilot.armed


def test_what_sitl_cannot_fly_keeps_the_signal_and_holds(v):
    """A rate setpoint beside the attitude, no thrust, a non-finite quaternion: PX4 counts each as the offboard
    signal; sitl flies the hold instead (level, the height kept) and counts them."""
    airborne(v)
    z = v.sim.vehicle.x[2]
    for _ in range(100):
        setpoint(v, 1.0, roll=0.3, type_mask=0)                                        # roll and pitch rates given
        setpoint(v, 1.0, type_mask=PX4_TYPE_MASK | M.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE)
        setpoint(v, 1.0, q=[math.nan, 0.0, 0.0, 0.0])
        v.step(0.02)
    ap = v.sim.autopilot
    assert ap.mode == OFFBOARD and ap.counters["offboard_losses"] == 0 and ap.counters["setpoints_not_flown"] == 300
    assert abs(v.sim.vehicle.x[2] - z) < 0.3 and abs(v.sim.eta[0]) < 0.02
    assert v.server.rejected["attitude_target_nonfinite"] == 100


def test_integer_parameters_travel_byte_wise(v):
    """PARAM_VALUE carries COM_OBL_RC_ACT's int32 bytes; a PARAM_SET must carry them too: the value 4 sent cast
    to float reads as the int 1082130432, out of range, refused and answered with the value kept."""
    read = v.send(M.MAVLink_param_request_read_message(SYSID, 1, b"COM_OBL_RC_ACT", -1))[-1]
    assert read.param_type == M.MAV_PARAM_TYPE_INT32 and PX4.param_value(read.param_value, read.param_type) == 0
    v.send(M.MAVLink_param_set_message(SYSID, 1, b"COM_OBL_RC_ACT", 4.0, M.MAV_PARAM_TYPE_INT32))
    assert v.sim.params["COM_OBL_RC_ACT"] == 0 and v.server.rejected["parameter_refused"] == 1
    answer = v.send(M.MAVLink_param_set_message(SYSID, 1, b"COM_OBL_RC_ACT", PX4.param_wire(4, M.MAV_PARAM_TYPE_INT32),
                                                M.MAV_PARAM_TYPE_INT32))[-1]
    assert v.sim.params["COM_OBL_RC_ACT"] == 4
    assert PX4.param_value(answer.param_value, answer.param_type) == 4 and answer.param_value != 4.0
    hover = v.send(M.MAVLink_param_request_read_message(SYSID, 1, b"MPC_THR_HOVER", -1))[-1]
    assert hover.param_value == pytest.approx(0.5)   # a float parameter is its float


def test_mode_numbers_out_of_a_byte_are_refused(v):
    acks = v.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 256)
    assert acks[-1].result == M.MAV_RESULT_DENIED
    acks = v.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, math.nan)
    assert acks[-1].result == M.MAV_RESULT_DENIED
    acks = v.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 4)   # AUTO.MISSION
    assert acks[-1].result == M.MAV_RESULT_FAILED and v.sim.autopilot.mode == POSCTL
