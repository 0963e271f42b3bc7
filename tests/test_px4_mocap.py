"""px4-mocap's reading of PX4 SIH's ground truth (HIL_STATE_QUATERNION): W positions and attitudes, every field
checked, a bad message refused by reason."""
from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from bridge import frames
from tools.flights.px4_mocap import SIH_ORIGIN, StateError, state_of_hil

LAT0, LON0, ALT0 = SIH_ORIGIN


def hil(q=(1.0, 0.0, 0.0, 0.0), north_m=0.0, east_m=0.0, up_m=0.0):
    """A HIL_STATE_QUATERNION this far from SIH's origin (small offsets: the local tangent plane)."""
    lat = LAT0 + math.degrees(north_m / 6378137.0)
    lon = LON0 + math.degrees(east_m / (6378137.0 * math.cos(math.radians(LAT0))))
    return M.MAVLink_hil_state_quaternion_message(0, list(q), 0.0, 0.0, 0.0, int(round(lat * 1e7)),
                                                  int(round(lon * 1e7)), int(round((ALT0 + up_m) * 1e3)),
                                                  0, 0, 0, 0, 0, 0, 0, 0)


def test_the_position_is_w_about_the_origin_to_the_grid():
    x = state_of_hil(hil(north_m=2.0, east_m=1.0, up_m=1.5), SIH_ORIGIN)
    # W: x north, y west, z up; latitude and longitude on PX4's 1e-7 deg grid (1.1 cm, 0.8 cm here)
    assert x[0:3] == pytest.approx([2.0, -1.0, 1.5], abs=0.012)


def test_the_attitude_is_flu_in_w():
    roll, pitch, yaw = 0.1, -0.2, 0.5   # NED/FRD, as PX4 sends it
    q_ned = frames.quat_from_euler(roll, pitch, yaw)   # FRD in NED: the same Euler convention
    x = state_of_hil(hil(q=tuple(q_ned)), SIH_ORIGIN)
    got = frames.euler_from_quat(x[6:10])
    assert got == pytest.approx(frames.euler_ned_to_world(roll, pitch, yaw), abs=1e-6)


@pytest.mark.parametrize("msg, reason", [
    (hil(q=(math.nan, 0.0, 0.0, 0.0)), "non_finite"),
    (hil(q=(0.5, 0.0, 0.0, 0.0)), "quaternion_norm"),
    (hil(north_m=2e4), "far_from_origin"),
], ids=["nan", "norm", "far"])
def test_a_bad_state_is_refused_by_reason(msg, reason):
    with pytest.raises(StateError) as e:
        state_of_hil(msg, SIH_ORIGIN)
    assert e.value.reason == reason


def test_a_position_off_the_globe_is_refused():
    msg = hil()
    msg.lat = 95 * 10**7
    with pytest.raises(StateError, match="position_range"):
        state_of_hil(msg, SIH_ORIGIN)
    assert np.all(np.isfinite(state_of_hil(hil(), SIH_ORIGIN)))
