"""`px4-mocap`: motion capture of a vehicle flown by PX4's SITL with its built-in simulator (SIH), on Zenoh.

    px4 ... (PX4_SIM_MODEL=sihsim_quadx)                   # the real autopilot and its physics
    px4-mocap --mavlink udpin:127.0.0.1:19410 --rate-hz 50  # -> qball/qball2_0/mocap/pose

SIH publishes its physics state as PX4's ground-truth topics, and PX4's SIH
display link (UDP from 19450 + I to 127.0.0.1:19410 + I, started by its
start-up script for sihsim) streams them as HIL_STATE_QUATERNION: the
attitude as a quaternion (FRD in NED), the position geodetic (latitude and
longitude in 1e-7 deg, altitude in mm); its time_usec is left 0 by PX4 1.14's
stream (HIL_STATE_QUATERNION.hpp sets no time).
This program asks for the stream at STATE_RATE_HZ, takes each message as the
truth a motion-capture system would see and hands it to the camera model
(tools.flights.sim_mocap: the one ardupilot-mocap uses), in W about the
origin (bridge.frames: x north, y west, z up).

So each state is stamped from its arrival as ardupilot-mocap stamps its
packets (tools.flights.sim_mocap.StepClock: the stream is evenly spaced, and
the lower envelope of arrival - k T takes the link's queueing out). Latitude
and longitude sit on a grid of about 1.1 cm and 0.8 cm here (1e-7 deg):
StepLine takes a least-squares line through the last 80 ms of states, lag-free
for uniform motion, as ardupilot-mocap does for its grid.
Every message is range-checked before use; a bad one is counted by reason and
dropped.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from collections import deque

import numpy as np

from bridge import cli, frames
from bridge.mavlink_v2 import mavutil
from tools.flights.px4_sitl import SIH_DISPLAY_REMOTE
from tools.flights.sim_mocap import (POLL_S, SimMocap, StateRefused, StepClock, StepLine, add_camera_args,
                                    check_geodetic, state_at)

M = mavutil.mavlink
# SIH's default location (SIH_LOC_LAT0, SIH_LOC_LON0, SIH_LOC_H0 at release/1.14): where it starts, W's zero here
SIH_ORIGIN = (45.4671160, -73.7578370, 32.34)
STATE_RATE_HZ = 250.0      # HIL_STATE_QUATERNION asked for at this rate (25 Hz by default)
ASK_AGAIN_S = 2.0          # ... again this often until it arrives that fast
QUATERNION_NORM_TOLERANCE = 1e-3
StateError = StateRefused   # a message that is not a usable state


def state_of_hil(msg, origin) -> np.ndarray:
    """The sitl state layout (position W at 0:3, quaternion FLU->W at 6:10) of one HIL_STATE_QUATERNION, checked."""
    q = np.array(msg.attitude_quaternion, dtype=float)
    if not np.all(np.isfinite(q)):
        raise StateError("non_finite")
    if abs(float(np.linalg.norm(q)) - 1.0) > QUATERNION_NORM_TOLERANCE:
        raise StateError("quaternion_norm")
    lat, lon, alt = msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3
    check_geodetic(lat, lon, alt)
    return state_at(origin, lat, lon, alt, frames.quat_ned_to_world(q / np.linalg.norm(q)))


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="px4-mocap", description=__doc__.splitlines()[0])
    ap.add_argument("--mavlink", type=cli.mavlink_url, default=f"udpin:127.0.0.1:{SIH_DISPLAY_REMOTE}",
                    help="where PX4's SIH display link sends (udpin:127.0.0.1:19410 + its instance)")
    add_camera_args(ap, origin_default=SIH_ORIGIN)
    return ap


class Px4Mocap(SimMocap):
    name = "px4-mocap"

    def __init__(self, args):
        # the stream's states are evenly spaced at STATE_RATE_HZ: half a second of them for the clock's fit, 80 ms
        # for the position's line
        super().__init__(args, StepClock(window=int(STATE_RATE_HZ / 2), refresh=int(STATE_RATE_HZ / 10)),
                         StepLine(window=int(0.08 * STATE_RATE_HZ)))
        self.source = f"HIL_STATE_QUATERNION on {args.mavlink}"
        self.conn = mavutil.mavlink_connection(args.mavlink, source_system=255, source_component=197)
        self._asked = -math.inf
        self._recent: deque[float] = deque(maxlen=50)   # arrival times, for the stream's rate

    def _ask_rate(self, now: float) -> None:
        """SET_MESSAGE_INTERVAL for the state, until it arrives at least at 80 % of STATE_RATE_HZ."""
        fast = len(self._recent) == self._recent.maxlen and \
            (self._recent[-1] - self._recent[0]) / (len(self._recent) - 1) < 1.25 / STATE_RATE_HZ
        if fast or now - self._asked < ASK_AGAIN_S or self.counts["packets"] == 0:
            return
        self._asked = now
        self.conn.mav.command_long_send(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                        M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, 1e6 / STATE_RATE_HZ, 0, 0, 0, 0, 0)

    def poll(self) -> None:
        """The next HIL_STATE_QUATERNION within POLL_S; ask for the stream's rate while it is slower."""
        msg = self.conn.recv_match(type="HIL_STATE_QUATERNION", blocking=True, timeout=POLL_S)
        now = time.time()
        if msg is not None:
            self._recent.append(now)
            self.take(now, msg)
        self._ask_rate(now)

    def state(self, msg) -> np.ndarray:
        return state_of_hil(msg, self.args.origin)

    def close_source(self) -> None:
        self.conn.close()


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return cli.start("px4-mocap", lambda: Px4Mocap(args)).run()


if __name__ == "__main__":
    sys.exit(main())
