"""The one delay line (bridge.delay_line) and the command path the batch loop flies (tools.flights.batch_flight).

The delay line: release order, ties, the full line, growth. The wire: what the batch loop
decodes is bit for bit what sitl decodes from the MAVLink frame outer-loop sends."""
from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from bridge import attitude_target
from bridge.actuator_target import DirectScale, decode, decode_controls, encode, encode_controls
from bridge.command_encoding import CommandScale, NormalizedEncoder, encode_normalized, scale_array
from bridge.delay_line import DelayLine, delay_pop, delay_push, new_delay_line


def test_samples_leave_in_due_order_and_equal_due_times_in_the_order_they_came():
    line = DelayLine(capacity=2)   # grows as it fills
    for due, name in ((0.3, "c"), (0.1, "a"), (0.3, "d"), (0.2, "b"), (0.3, "e")):
        line.push(due, name)
    assert len(line) == 5 and line.next_due() == 0.1
    assert line.pop(0.05) is None
    assert line.due(0.2) == ["a", "b"]
    assert line.due(0.3 - 1e-10) == ["c", "d", "e"]   # within the release tolerance of its due time
    assert len(line) == 0 and line.next_due() == math.inf and line.pop(1.0) is None


def test_the_compiled_line_says_when_it_is_full_and_frees_what_it_releases():
    due, order, used, counter = new_delay_line(2)
    assert delay_push(due, order, used, counter, 1.0) >= 0 and delay_push(due, order, used, counter, 0.5) >= 0
    assert delay_push(due, order, used, counter, 0.7) == -1
    first = delay_pop(due, order, used, 0.6)
    assert due[first] == 0.5 and not used[first]
    assert delay_push(due, order, used, counter, 0.7) == first


def _over_mavlink(t: attitude_target.AttitudeTarget) -> attitude_target.AttitudeTarget:
    """t packed as outer-loop's Commander sends it and parsed back as sitl's server receives it."""
    mav = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    frame = mav.set_attitude_target_encode(0, 1, 1, t.type_mask, list(t.q), *t.body_rates_frd, t.thrust).pack(mav)
    m = mavlink.MAVLink(None).parse_char(frame)
    return attitude_target.AttitudeTarget(m.type_mask, tuple(m.q), (m.body_roll_rate, m.body_pitch_rate,
                                                                     m.body_yaw_rate), m.thrust)


@pytest.mark.parametrize("u", [(0.1, -0.05, 0.02, 0.5), (1.0, 1.0, -0.3, -1.0), (0.0, 0.0, 0.0, 0.0),
                               (-0.013, 0.4, 0.9, 0.07)])
def test_the_batch_loops_wire_is_the_mavlink_frame(u):
    climb = attitude_target.ClimbScale(2.5, 1.5)
    scale = CommandScale(1.611824669, 1.611824669, 7.7168, 1.19)
    live = NormalizedEncoder(scale, climb, 0.61, yaw0_rad=3.0)
    sent = _over_mavlink(live.encode(u, 0.002))
    fields, asked, yaw = np.zeros(attitude_target.WIRE_SIZE), np.zeros(3), np.array([3.0])
    assert encode_normalized(scale_array(scale, climb, 0.61), np.array(u, dtype=float), np.zeros(3), 0.002, 0.0, yaw,
                             fields, asked)
    attitude_target.to_wire_float32(fields)
    assert np.array_equal(fields, sent.fields())
    decoded = np.zeros(attitude_target.TARGET_SIZE)
    assert attitude_target.decode_fields(0, fields, 2.5, 1.5, False, decoded) == attitude_target.ACCEPTED
    assert np.array_equal(decoded, attitude_target.decode(sent, climb).packed())


def test_the_batch_loops_actuator_controls_are_the_mavlink_frame():
    scale = DirectScale(48.0, (2.4, 2.4, 0.8))
    controls = encode(17.3, (0.11, -0.37, 0.05), scale)
    mav = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    frame = mav.set_actuator_control_target_encode(0, 0, 1, 1, controls).pack(mav)
    received = mavlink.MAVLink(None).parse_char(frame).controls
    c = np.zeros(4)
    encode_controls(17.3, 0.11, -0.37, 0.05, 48.0, np.array([2.4, 2.4, 0.8]), c)
    attitude_target.to_wire_float32(c)
    assert np.array_equal(c, np.array(received[:4]))
    wrench = np.zeros(4)
    assert decode_controls(c, 48.0, np.array([2.4, 2.4, 0.8]), wrench)
    thrust, tau = decode(0, received, scale)
    assert np.array_equal(wrench, np.array([thrust, *tau]))
    assert not decode_controls(np.array([0.0, 1.5, 0.0, 0.5]), 48.0, np.array([2.4, 2.4, 0.8]), wrench)
