"""Fly `outer-loop` against the real PX4 SITL (SIH) in OFFBOARD, and score it.

    PX4_SITL=<PX4-Autopilot>/build/px4_sitl_default python -m tools.flights.px4_flight --scheme grnn
    python -m tools.flights.px4_flight --scheme ecpd --kill-after-s 20        # SIGKILL outer-loop mid-flight

PX4 is the binary built outside this repository (docs/HARDWARE.md), started
headless with its built-in simulator (tools.flights.px4_sitl: a working
directory of its own, PX4's own parameter defaults for sihsim_quadx). Its
ground truth (HIL_STATE_QUATERNION on its SIH display link) reaches
`px4-mocap` (tools/flights/px4_mocap.py), which publishes camera-like poses
(50 Hz, the lab scenario's latency and noise) and the truth on Zenoh.
Before anything flies, a monitor here (on PX4's ground-station link, as a
ground station would) sets the PX4 run-book's parameters
(bridge/lab/px4_runbook.toml) over MAVLink, PX4's integers byte-wise, reading
each back, and PX4 is restarted in the same working directory, as a user
reboots a flight controller after changing its estimator's sources (PX4 saves
its parameters as they change and loads them at boot; sensors it starts at
boot, and an EKF that started on other sources, need the reboot). The
monitor then reads every value back again and records HEARTBEAT, ATTITUDE,
STATUSTEXT and LOCAL_POSITION_NED throughout (PX4's own estimate, scored
against the truth: whether its EKF follows the poses).
outer-loop speaks on PX4's onboard link (UDP 14540 + instance), as a
companion computer does.

Layouts:
- gps: the run-book's offboard and landing parameters; PX4's EKF on SIH's
  GPS, barometer and magnetometer (the run-book's EKF2 entries replaced by
  GPS_STAND_INS), since nothing forwards the mocap to it.
- mocap: the run-book's table exactly, and SIH's simulated GPS receiver off
  (SENS_EN_GPSSIM 0: the lab has none); `vision-forwarder` sends the poses to
  PX4's EKF as VISION_POSITION_ESTIMATE on PX4's payload link (UDP 14030 +
  instance), checking PX4's run-book as it starts (PX4 needs no EKF origin:
  its vision-only EKF flies in its local frame).

Scored as tools.flights.ardupilot_flight scores (RMS of x~, y~, z~ [m], psi~
[deg] over 10-35 s, truth against the reference; the take-off overshoot).
With --kill-after-s the outer loop is SIGKILLed that long after arming and
the monitor measures PX4's own offboard-loss failsafe: when the vehicle is
level, when its heartbeat says AUTO.LAND (COM_OBL_RC_ACT 4, COM_OF_LOSS_T
after the last setpoint), when it disarms, and how far it went meanwhile.
"""
from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import time
from pathlib import Path

from bridge.autopilot_dialect import PX4
from bridge.lab import runbook
from bridge.mavlink_v2 import mavutil
from tools.flights import binary_flight, px4_sitl
from tools.flights.binary_flight import Monitor, run_outer
from tools.flights.live_experiment import TruthRecorder, free_port

M = mavutil.mavlink
LAYOUTS = ("gps", "mocap")
# What each layout sets beside the run-book: the gps layout flies on SIH's own sensors (the run-book's vision
# entries replaced by PX4's defaults for them); the mocap layout removes SIH's GPS receiver, as the lab has none
STAND_INS = {"gps": {"EKF2_EV_CTRL": 0, "EKF2_HGT_REF": 1, "EKF2_GPS_CTRL": 7, "EKF2_MAG_TYPE": 0},
             "mocap": {"SENS_EN_GPSSIM": 0}}
PARAM_SAVE_S = 3.0   # PX4 saves a changed parameter within 2.3 s (a 300 ms delay, at most every 2 s)
RUNS_BEGIN, RUNS_END = "<!-- px4-runs:begin -->", "<!-- px4-runs:end -->"
LAND_COLUMN = "AUTO.LAND (COM_OBL_RC_ACT)"


def layout_params(layout: str) -> dict[str, float]:
    """What the run-book sets, with the layout's stand-ins."""
    return {p.name: p.value for p in runbook.load_runbook(runbook.PX4_RUNBOOK)} | STAND_INS[layout]


def set_params(monitor: Monitor, values: dict[str, float]) -> None:
    """Each parameter set as PX4 takes it (its type read first: an integer's bytes travel in the float), checked
    against PX4's echo."""
    for name, value in values.items():
        _, ptype = monitor.read_param(name)
        echo, ptype = monitor.set_param(name, PX4.param_wire(value, ptype), ptype)
        _check_held(name, PX4.param_value(echo, ptype), value)


def read_params(monitor: Monitor, values: dict[str, float]) -> dict[str, float]:
    """The values PX4 holds for these parameters, each checked against the one wanted."""
    held = {}
    for name, value in values.items():
        wire, ptype = monitor.read_param(name)
        held[name] = _check_held(name, PX4.param_value(wire, ptype), value)
    return held


def _check_held(name: str, held: float, value: float) -> float:
    if abs(held - value) > 1e-6 * max(1.0, abs(value)):
        raise RuntimeError(f"PX4 holds {name} = {held:g}, not the {value:g} it was set to")
    return held


def configured_px4(build: Path, work: Path, values: dict[str, float]) -> px4_sitl.Px4Sitl:
    """PX4 started, the parameters set, PX4 stopped once they are saved, and started again on them."""
    px4 = px4_sitl.start(build, work)
    monitor = None
    try:
        monitor = Monitor(px4.gcs_url, vehicle_sysid=px4.sysid)
        set_params(monitor, values)
        time.sleep(PARAM_SAVE_S)
    finally:
        if monitor is not None:
            monitor.close()
        px4.stop()
    return px4_sitl.start(build, work, instance=px4.instance)


def fly(build: Path, layout: str, scheme: str, out: Path, trajectory: str = "lemniscate", duration: float = 35.0,
        kill_after_s: float | None = None, extra_outer: tuple = (), mocap: str = "lab") -> dict:
    """One flight; returns the score, exit code, what the vehicle did after a kill, and the log paths."""
    if layout not in LAYOUTS:
        raise ValueError(f"layout {layout!r}: not one of {LAYOUTS}")
    out.mkdir(parents=True, exist_ok=True)
    zen = f"tcp/127.0.0.1:{free_port()}"
    procs: list[subprocess.Popen] = []
    logs = []
    values = layout_params(layout)
    px4 = configured_px4(build, out / "px4", values)
    monitor = truth = None
    result: dict = {"layout": layout, "scheme": scheme, "trajectory": trajectory, "mocap": mocap,
                    "instance": px4.instance}
    try:
        binary_flight.start_mocap(out, "px4_mocap", ["--mavlink", px4.sih_display_url], zen, mocap, procs, logs)
        monitor = Monitor(px4.gcs_url, vehicle_sysid=px4.sysid)
        result["params"] = read_params(monitor, values)
        truth = TruthRecorder(zen)
        if layout == "mocap":
            binary_flight.start_vision_forwarder(out, px4.payload_url, zen, procs, logs)
        time.sleep(1.0)
        result |= run_outer(out, scheme, trajectory, duration, px4.commander_url, zen, monitor, truth, PX4.land_mode,
                            kill_after_s, extra_outer)
    finally:
        binary_flight.close_flight(truth, monitor, procs, logs)
        px4.stop()
    return result | binary_flight.read_reports(out, ("vision_forwarder", "px4_mocap", "outer_loop"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.flights.px4_flight", description=__doc__.splitlines()[0])
    ap.add_argument("--build", type=Path, default=px4_sitl.default_build(),
                    help="PX4's build folder, <PX4-Autopilot>/build/px4_sitl_default (default $PX4_SITL)")
    binary_flight.add_flight_args(ap, LAYOUTS, "gps", "px4_flight")
    args = ap.parse_args(argv)
    # SIGTERM ends the flight through fly()'s clean-up, which stops every process it started
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    if not px4_sitl.usable_build(args.build):
        print("px4_flight: no PX4 SITL build: give --build or set PX4_SITL (docs/HARDWARE.md)", file=sys.stderr)
        return 2
    r = fly(args.build, args.layout, args.scheme, args.out, args.trajectory, args.duration, args.kill_after_s,
            tuple(args.outer_args), args.mocap)
    return binary_flight.finish(r, args, f"PX4 SITL ({args.build.name})", RUNS_BEGIN, RUNS_END, LAND_COLUMN)


if __name__ == "__main__":
    sys.exit(main())
