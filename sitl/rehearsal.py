"""Before sitl's loop clock starts: fly every path the loop can take once, on a throwaway vehicle.

numba compiles (or loads from its cache) a kernel at its first call; a kernel
first met inside the 500 Hz loop stalls it (a fresh machine's first flight
stalled 1.1-3.1 s at the first GUIDED_NOGPS setpoint, when the guided
translator and the vertical controller were first called). So sitl rehearses
a flight here through its real MAVLink server, in process (sitl.inprocess):
arming, GUIDED_NOGPS (a PX4 profile: OFFBOARD, its fallback), each kind of SET_ATTITUDE_TARGET (climb rate, collective
thrust, body rates alone, a rejected one), direct thrust and torques,
GUID_TIMEOUT's hold, LAND, external navigation poses, every telemetry
message and every pose it puts on Zenoh. Compilation follows types, not
branches, so one call of each kernel with the loop's argument types is
enough. bridge.kernel_watch checks afterwards that the loop compiled nothing.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav2

from bridge import pose_codec
from bridge.attitude_target import WIRE_SIZE, encode as encode_attitude
from bridge.autopilot_dialect import PX4, px4_main_sub
from bridge.px4_attitude_target import PX4_TYPE_MASK, encode_px4_fields
from sitl.autopilot import GUIDED_NOGPS, LAND
from sitl.inprocess import SYSID, InProcessSitl
from sitl.mocap_emulator import truth_pose
from sitl.params import FORCE_ARM_MAGIC
from sitl.telemetry import ID

M = mav2
_ALL_FIELDS = 0   # SET_ATTITUDE_TARGET type mask: attitude, rates and thrust all given


def _attitude_target(v: InProcessSitl, type_mask: int, q, rates, thrust: float) -> None:
    v.send(mav2.MAVLink_set_attitude_target_message(0, SYSID, 1, type_mask, q, *rates, thrust))


def rehearse(profile, scenario, seed: int = 0) -> None:
    """Fly the throwaway vehicle through every mode and setpoint kind sitl serves (profile and scenario as
    loaded for the real one)."""
    v = InProcessSitl(scenario, warmup_s=0.0, seed=seed, profile=profile)
    sim = v.sim
    for msg_id in ID.values():   # every telemetry message, streamed for a step, then no more (Python's time)
        v.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 2000)
    v.step(sim.dt)
    for msg_id in ID.values():
        v.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, -1)
    if sim.dialect is PX4:
        _rehearse_px4(v)
    else:
        _rehearse_arducopter(v)
    pose = truth_pose(0, sim.t, sim.vehicle.x)
    for p in [*sim.mocap.due(math.inf), pose]:   # the poses' wire form
        pose_codec.encode(dataclasses.replace(p, capture_time_s=1.0, publish_time_ns=1))


def _rehearse_px4(v: InProcessSitl) -> None:
    """PX4's: setpoints streamed, OFFBOARD, armed, attitude and thrust (with and without the yaw feed-forward,
    a rate setpoint, a non-finite one), the stream lost (the fallback) and regained, AUTO.LAND, an integer
    parameter set byte-wise."""
    sim = v.sim
    fields = np.zeros(WIRE_SIZE)
    encode_px4_fields(0.02, -0.01, 0.1, 0.05, 0.55, fields)
    q, rates, thrust = tuple(fields[0:4]), tuple(fields[4:7]), float(fields[7])
    _attitude_target(v, PX4_TYPE_MASK, q, rates, thrust)
    v.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, *px4_main_sub(PX4.flown_mode))
    v.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, FORCE_ARM_MAGIC)
    _attitude_target(v, PX4_TYPE_MASK, q, rates, thrust)
    v.step(0.05)
    _attitude_target(v, PX4_TYPE_MASK | M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE, q, rates, thrust)
    v.step(0.01)
    _attitude_target(v, _ALL_FIELDS, q, (0.01, 0.02, 0.03), thrust)   # rates beside it: not flown, the hold
    v.step(0.01)
    _attitude_target(v, PX4_TYPE_MASK, (math.nan, 0.0, 0.0, 0.0), rates, thrust)
    v.step(float(sim.params["COM_OF_LOSS_T"]) + 0.02)   # no setpoint: the fallback
    _attitude_target(v, PX4_TYPE_MASK, q, rates, thrust)   # back to OFFBOARD
    v.step(0.01)
    v.send(mav2.MAVLink_param_set_message(SYSID, 1, b"COM_OBL_RC_ACT", PX4.param_wire(4, M.MAV_PARAM_TYPE_INT32),
                                          M.MAV_PARAM_TYPE_INT32))
    v.send(mav2.MAVLink_vision_position_estimate_message(int(sim.t * 1e6), 0.0, 0.0, -0.1, 0.0, 0.0, 0.0))
    v.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, *px4_main_sub(PX4.land_mode))
    v.step(0.05)
    v.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE_ARM_MAGIC)
    v.step(0.01)


def _rehearse_arducopter(v: InProcessSitl) -> None:
    """ArduCopter's (the QBall's firmware answers as it does): GUIDED_NOGPS, each kind of target, the timeout's
    hold, LAND."""
    sim = v.sim
    v.send(mav2.MAVLink_param_set_message(SYSID, 1, b"GUID_TIMEOUT", 0.1, M.MAV_PARAM_TYPE_REAL32))
    v.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED_NOGPS)
    v.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, FORCE_ARM_MAGIC)
    climb = encode_attitude(0.02, -0.01, 0.1, 0.05, 0.5, sim.climb_scale())
    _attitude_target(v, climb.type_mask, climb.q, climb.body_rates_frd, climb.thrust)
    v.step(0.05)
    _attitude_target(v, M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE, (1.0, 0.0, 0.0, 0.0), (0.01, 0.02, 0.03), 0.6)
    v.step(0.01)
    _attitude_target(v, _ALL_FIELDS, (math.nan, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.5)   # rejected: the hold
    v.step(0.01)
    v.send(mav2.MAVLink_param_set_message(SYSID, 1, b"GUID_OPTIONS", 8.0, M.MAV_PARAM_TYPE_INT32))
    _attitude_target(v, climb.type_mask, climb.q, climb.body_rates_frd, 0.6)   # collective thrust
    v.step(0.01)
    v.send(mav2.MAVLink_param_set_message(SYSID, 1, b"GUID_OPTIONS", 0.0, M.MAV_PARAM_TYPE_INT32))
    v.send(mav2.MAVLink_param_set_message(SYSID, 1, b"QB_DIRECT_ENABLE", 1.0, M.MAV_PARAM_TYPE_INT8))
    v.send(mav2.MAVLink_set_actuator_control_target_message(0, 0, SYSID, 1, [0.01, 0.0, 0.0, 0.5, 0, 0, 0, 0]))
    v.step(0.01)
    v.step(float(sim.params["GUID_TIMEOUT"]) + 0.02)   # no setpoint: the timeout's hold
    v.send(mav2.MAVLink_vision_position_estimate_message(int(sim.t * 1e6), 0.0, 0.0, -0.1, 0.0, 0.0, 0.0))
    v.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, LAND)
    v.step(0.05)
    v.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE_ARM_MAGIC)
    v.step(0.01)
