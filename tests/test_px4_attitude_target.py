"""SET_ATTITUDE_TARGET as PX4 reads it (bridge.px4_attitude_target), and PX4's parameter encoding."""
from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from bridge.attitude_target import ATTITUDE_IGNORE, THROTTLE_IGNORE, THRUST_BODY_SET, WIRE_SIZE, to_wire_float32
from bridge.autopilot_dialect import ARDUPILOT, PX4
from bridge.px4_attitude_target import (PX4_ATTITUDE, PX4_EULER, PX4_NON_FINITE, PX4_NOT_ATTITUDE, PX4_QUATERNION_NORM,
                                        PX4_TARGET_SIZE, PX4_THRUST, PX4_TYPE_MASK, PX4_YAW_RATE, decode_px4,
                                        encode_px4_fields, px4_thrust)


def _sent(roll, pitch, yaw, yaw_rate, thrust):
    fields = np.zeros(WIRE_SIZE)
    encode_px4_fields(roll, pitch, yaw, yaw_rate, thrust, fields)
    to_wire_float32(fields)
    return fields


@pytest.mark.parametrize("roll, pitch, yaw, yaw_rate", [(0.1, -0.2, 1.0, 0.3), (-0.4, 0.35, -3.0, -1.2),
                                                        (0.0, 0.0, 0.0, 0.0)])
def test_what_is_sent_is_what_px4_reads_back_in_w(roll, pitch, yaw, yaw_rate):
    target = np.zeros(PX4_TARGET_SIZE)
    assert decode_px4(PX4_TYPE_MASK, _sent(roll, pitch, yaw, yaw_rate, 0.55), target) == PX4_ATTITUDE
    assert target[PX4_EULER:PX4_EULER + 3] == pytest.approx([roll, pitch, yaw], abs=1e-6)
    assert target[PX4_YAW_RATE] == pytest.approx(yaw_rate, abs=1e-6)
    assert target[PX4_THRUST] == pytest.approx(0.55, abs=1e-7)


def test_the_yaw_feed_forward_turns_about_neds_down_axis():
    # W's yaw is counter-clockwise seen from above; NED's clockwise: the wire's yaw rate is its negative
    assert _sent(0.0, 0.0, 0.0, 0.5, 0.5)[6] == pytest.approx(-0.5)


@pytest.mark.parametrize("mask", [0, ATTITUDE_IGNORE | PX4_TYPE_MASK, THROTTLE_IGNORE | PX4_TYPE_MASK,
                                  THRUST_BODY_SET | PX4_TYPE_MASK])
def test_what_px4_would_not_fly_as_an_attitude_setpoint_is_told_apart(mask):
    # mask 0: roll and pitch rates given, so PX4 flies them as a rate setpoint of its own beside the attitude
    assert decode_px4(mask, _sent(0.1, 0.1, 0.0, 0.0, 0.5), np.zeros(PX4_TARGET_SIZE)) == PX4_NOT_ATTITUDE


def test_a_non_finite_field_or_a_quaternion_off_unit_is_refused():
    fields = _sent(0.1, 0.1, 0.0, 0.0, 0.5)
    bad = fields.copy()
    bad[7] = math.nan
    assert decode_px4(PX4_TYPE_MASK, bad, np.zeros(PX4_TARGET_SIZE)) == PX4_NON_FINITE
    bad = fields.copy()
    bad[0:4] *= 1.01
    assert decode_px4(PX4_TYPE_MASK, bad, np.zeros(PX4_TARGET_SIZE)) == PX4_QUATERNION_NORM


def test_the_thrust_hovers_at_the_vehicles_hover_thrust_and_stays_in_range():
    assert px4_thrust(0.3, 0.3, 0.0, 0.0, 0.42, 0.35, 9.81, 0.6) == pytest.approx(0.42)
    # tilted, the vertical share of the thrust is kept; past the tilt limit, no more than the limit's
    assert px4_thrust(0.0, 0.0, 0.3, 0.0, 0.42, 0.35, 9.81, 0.6) == pytest.approx(0.42 / math.cos(0.3))
    assert px4_thrust(0.0, 0.0, 1.2, 0.0, 0.42, 0.35, 9.81, 0.6) == pytest.approx(0.42 / math.cos(0.6))
    assert px4_thrust(50.0, 0.0, 0.0, 0.0, 0.42, 0.35, 9.81, 0.6) == 1.0
    assert px4_thrust(-50.0, 0.0, 0.0, 0.0, 0.42, 0.35, 9.81, 0.6) == 0.0


def test_a_vehicle_flying_the_thrust_climbs_with_the_laws_first_order_time_constant():
    """A point mass whose thrust is proportional to the command, hovering at the hover thrust: the climb rate
    reaches 1 - 1/e of a step in climb at tau_climb, as the embedded controller's climb loop does ((5))."""
    hover, tau, g, dt = 0.42, 0.35, 9.81, 1e-4
    zdot, t, crossed = 0.0, 0.0, None
    while t < 4.0:   # 11 time constants
        thrust = px4_thrust(1.0, zdot, 0.0, 0.0, hover, tau, g, 0.6)
        zdot += (g * thrust / hover - g) * dt
        t += dt
        if crossed is None and zdot >= 1.0 - math.exp(-1.0):
            crossed = t
    assert crossed == pytest.approx(tau, rel=0.01)
    assert zdot == pytest.approx(1.0, abs=1e-3)


def test_px4_parameters_are_read_from_their_bytes_and_arducopters_as_values():
    bits_15 = struct.unpack("<f", struct.pack("<i", 15))[0]   # EKF2_EV_CTRL = 15 as PX4 sends it
    assert PX4.param_value(bits_15, M.MAV_PARAM_TYPE_INT32) == 15.0
    assert PX4.param_value(struct.unpack("<f", struct.pack("<i", -1))[0], M.MAV_PARAM_TYPE_INT32) == -1.0
    assert PX4.param_value(0.5, M.MAV_PARAM_TYPE_REAL32) == 0.5   # MPC_THR_HOVER
    assert ARDUPILOT.param_value(15.0, M.MAV_PARAM_TYPE_INT32) == 15.0
