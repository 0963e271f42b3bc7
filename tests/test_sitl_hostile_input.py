"""sitl against hostile frames, in process: every handled field range-checked, refused as ArduPilot refuses it."""
from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from sitl.inprocess import InProcessSitl

GET, SET = M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAV_CMD_SET_MESSAGE_INTERVAL
ATTITUDE = M.MAVLINK_MSG_ID_ATTITUDE


def _ack(replies, command):
    acks = [m for m in replies if m.get_type() == "COMMAND_ACK" and m.command == command]
    assert len(acks) == 1, replies
    return acks[0].result


@pytest.mark.parametrize("msg_id", [70000, -1, 1e20, 0.5, 65536])
def test_get_message_interval_of_an_id_outside_uint16_is_refused_and_counted(msg_id):
    v = InProcessSitl()
    replies = v.command(GET, msg_id)
    assert _ack(replies, GET) == M.MAV_RESULT_FAILED
    assert not [m for m in replies if m.get_type() == "MESSAGE_INTERVAL"]
    assert v.server.rejected["message_id_out_of_range"] == 1
    assert _ack(v.command(SET, msg_id, 20000), SET) == M.MAV_RESULT_DENIED


def test_an_interval_beyond_int32_is_capped_at_60_s_and_answered():
    v = InProcessSitl()
    assert _ack(v.command(SET, ATTITUDE, 1e12), SET) == M.MAV_RESULT_ACCEPTED
    replies = v.command(GET, ATTITUDE)
    assert _ack(replies, GET) == M.MAV_RESULT_ACCEPTED
    (mi,) = [m for m in replies if m.get_type() == "MESSAGE_INTERVAL"]
    assert mi.message_id == ATTITUDE and mi.interval_us == 60_000_000


def test_a_negative_interval_other_than_minus_one_is_refused():
    v = InProcessSitl()
    assert _ack(v.command(SET, ATTITUDE, -5), SET) == M.MAV_RESULT_DENIED
    assert v.server.rejected["interval_out_of_range"] == 1
    assert _ack(v.command(SET, ATTITUDE, -1), SET) == M.MAV_RESULT_ACCEPTED


def test_a_handler_that_raises_is_counted_and_the_vehicle_runs_on(monkeypatch):
    v = InProcessSitl()

    def broken(peer, m):
        raise RuntimeError("a bug a hostile frame found")
    monkeypatch.setitem(v.server._handlers, "TIMESYNC", broken)
    v.send(M.MAVLink_timesync_message(0, 1))
    assert v.server.rejected["handler_error:TIMESYNC"] == 1
    v.step(0.1)
    assert v.sim.t > 0.09
