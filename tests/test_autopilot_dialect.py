"""The autopilot dialects (bridge.autopilot_dialect): which family a heartbeat names, how each carries a mode."""
from __future__ import annotations

import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from bridge.autopilot_dialect import (ARDUPILOT, PX4, PX4_AUTO_LAND, PX4_AUTO_LOITER, PX4_MAIN_AUTO,
                                      PX4_MAIN_OFFBOARD, UnknownAutopilot, dialect_of, px4_custom_mode, px4_main_sub)
from tests.sitl_harness import vehicle_heartbeating_to_commander


def test_px4_custom_mode_packs_main_and_sub_mode_as_its_heartbeat_does():
    # px4_custom_mode.h: a uint16 reserved, then the main mode's byte, then the sub mode's
    loiter = px4_custom_mode(PX4_MAIN_AUTO, PX4_AUTO_LOITER)
    assert loiter.to_bytes(4, "little") == bytes([0, 0, PX4_MAIN_AUTO, PX4_AUTO_LOITER])
    assert px4_main_sub(loiter) == (PX4_MAIN_AUTO, PX4_AUTO_LOITER)
    assert PX4.mode_name(loiter) == "AUTO.LOITER" and PX4.mode_name(PX4.flown_mode) == "OFFBOARD"
    assert px4_main_sub(PX4.flown_mode) == (PX4_MAIN_OFFBOARD, 0)


def test_do_set_mode_carries_the_mode_each_autopilot_reads():
    flag = float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
    # PX4's commander takes param2 as the main mode and param3 as the sub mode
    assert PX4.set_mode_params(PX4.land_mode) == (flag, float(PX4_MAIN_AUTO), float(PX4_AUTO_LAND))
    assert PX4.set_mode_params(PX4.flown_mode) == (flag, float(PX4_MAIN_OFFBOARD), 0.0)
    # ArduPilot's takes param2 as the custom mode number itself
    assert ARDUPILOT.set_mode_params(ARDUPILOT.flown_mode) == (flag, float(ARDUPILOT.flown_mode), 0.0)
    assert ARDUPILOT.mode_name(ARDUPILOT.flown_mode) == "GUIDED_NOGPS" and ARDUPILOT.mode_name(99) == "ArduCopter mode 99"


def test_a_heartbeat_names_its_dialect_and_any_other_autopilot_is_refused():
    assert dialect_of(M.MAV_AUTOPILOT_ARDUPILOTMEGA) is ARDUPILOT
    assert dialect_of(M.MAV_AUTOPILOT_PX4) is PX4
    with pytest.raises(UnknownAutopilot, match="MAV_AUTOPILOT_GENERIC"):
        dialect_of(M.MAV_AUTOPILOT_GENERIC)
    with pytest.raises(UnknownAutopilot, match="autopilot 200"):
        dialect_of(200)


def _commands_sent(autopilot: int, act) -> list:
    """A vehicle of this autopilot type heartbeats to a Commander over UDP; `act(commander)` runs; the
    COMMAND_LONGs the vehicle received are returned."""
    with vehicle_heartbeating_to_commander(autopilot) as (c, vehicle, _):
        vehicle.settimeout(0.05)
        dialect = c.wait_vehicle(2.0)
        assert dialect is dialect_of(autopilot) and c.dialect is dialect
        act(c)
        parser, got = M.MAVLink(None), []
        t_end = time.monotonic() + 2.0
        while time.monotonic() < t_end and not any(m.get_type() == "COMMAND_LONG" for m in got):
            try:
                got += parser.parse_buffer(vehicle.recv(4096)) or []
            except TimeoutError:
                pass
        return [m for m in got if m.get_type() == "COMMAND_LONG"]


@pytest.mark.parametrize("autopilot, dialect", [(M.MAV_AUTOPILOT_PX4, PX4),
                                                (M.MAV_AUTOPILOT_ARDUPILOTMEGA, ARDUPILOT)])
def test_the_commander_lands_in_the_vehicles_own_dialect(autopilot, dialect):
    sent = _commands_sent(autopilot, lambda c: c.land())
    assert sent, "no COMMAND_LONG reached the vehicle"
    m = sent[0]
    assert m.command == M.MAV_CMD_DO_SET_MODE
    assert (m.param1, m.param2, m.param3) == dialect.set_mode_params(dialect.land_mode)


def test_the_commander_refuses_a_vehicle_of_an_unknown_autopilot():
    with pytest.raises(UnknownAutopilot):
        _commands_sent(M.MAV_AUTOPILOT_GENERIC, lambda c: None)
