"""Fly `outer-loop` against the real ArduCopter SITL binary, in either layout of docs/HARDWARE.md, and score it.

    python -m tools.flights.ardupilot_flight --binary $ARDUPILOT_SITL --layout mocap --scheme ecpd --out /tmp/ap
    python -m tools.flights.ardupilot_flight --layout mocap --scheme grnn --kill-after-s 20   # SIGKILL outer-loop mid-flight

The binary is ArduPilot's own (built outside this repository; named by --binary
or ARDUPILOT_SITL), with its built-in quad physics, its copter default
parameters, a wiped EEPROM and the lab origin as home. Its physics state reaches
`ardupilot-mocap` (tools/flights/ardupilot_mocap.py), which publishes camera-like poses
(50 Hz, the lab scenario's latency and noise) and the truth on Zenoh.
Everything is loopback: each MAVLink serial port of the binary is a UDP client
of one program's own port (outer-loop, vision-forwarder, and a monitor here
that records HEARTBEAT, ATTITUDE and STATUSTEXT).

Layouts:
- gps: the copter defaults and the simulator's GPS; outer-loop alone.
- mocap: the run-book's parameter table exactly (bridge/lab/ardupilot_runbook.toml),
  the simulator's GPS receiver removed (SIM_GPS1_ENABLE 0: the lab has none);
  vision-forwarder sends the poses as VISION_POSITION_ESTIMATE and sets the EKF origin.

Scored as the live experiment scores: RMS of x~, y~, z~ [m], psi~ [deg] over
10-35 s of the trajectory's time, truth against the reference; the take-off
overshoot is the truth's highest point before tracking starts minus the start
point's height. With --kill-after-s the outer loop is SIGKILLed that long after
arming and the monitor measures what the vehicle does on its own: when its tilt
is back under 2 deg, when it enters LAND (the ground-station failsafe), when it
disarms, and how far it went meanwhile.
"""
from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from bridge import frames
from bridge.autopilot_dialect import ARDUCOPTER_LAND
from bridge.lab import runbook
from tools.flights import binary_flight
from tools.flights.binary_flight import Monitor, free_udp_port, port_free, run_outer, start_logged
from tools.flights.live_experiment import TruthRecorder, free_port

LAYOUTS = ("gps", "mocap")
SIM_STAND_INS = {"gps": {}, "mocap": {"SIM_GPS1_ENABLE": 0}}
RUNS_BEGIN, RUNS_END = "<!-- ardupilot-runs:begin -->", "<!-- ardupilot-runs:end -->"
LAND_COLUMN = "LAND (FS_GCS)"


def free_instance() -> int:
    """An ArduPilot SITL instance number whose fixed ports (5760 + 10 I for TCP serials, 5501/5503 + 10 I
    for RC input and the FDM output) are free here."""
    for i in range(1, 60):
        if all(port_free(5760 + 10 * i + k, socket.SOCK_STREAM) for k in range(3)) and \
                all(port_free(p + 10 * i, socket.SOCK_DGRAM) for p in (5501, 5503)):
            return i
    raise RuntimeError("no free ArduPilot SITL instance number")


def default_binary() -> str | None:
    return os.environ.get("ARDUPILOT_SITL") or None


def copter_defaults(binary: Path) -> Path:
    """ArduPilot's copter default parameters, in the source tree the binary was built in."""
    return binary.resolve().parents[3] / "Tools" / "autotest" / "default_params" / "copter.parm"


def parameter_file(layout: str, out: Path) -> Path:
    values = dict(SIM_STAND_INS[layout])
    text = runbook.parm_text() if layout == "mocap" else ""
    text += "".join(f"{k} {v:g}\n" for k, v in values.items())
    path = out / f"{layout}.parm"
    path.write_text(text)
    return path


def fly(binary: Path, layout: str, scheme: str, out: Path, trajectory: str = "lemniscate", duration: float = 35.0,
        kill_after_s: float | None = None, extra_outer: tuple = (), defaults: Path | None = None,
        mocap: str = "lab") -> dict:
    """One flight; returns the score, exit code, what the vehicle did after a kill, and the log paths."""
    if layout not in LAYOUTS:
        raise ValueError(f"layout {layout!r}: not one of {LAYOUTS}")
    out.mkdir(parents=True, exist_ok=True)
    scratch = out / "ardupilot"
    scratch.mkdir(exist_ok=True)
    instance = free_instance()
    ports = {name: free_udp_port() for name in ("outer", "vision", "monitor")}
    zen = f"tcp/127.0.0.1:{free_port()}"
    home = ",".join(f"{v:.7f}" for v in frames.LAB_ORIGIN) + ",0"
    defaults = defaults or copter_defaults(binary)
    procs: list[subprocess.Popen] = []
    logs = []

    start_logged(out, "arducopter", [str(binary), "--model", "quad", "-I", str(instance), "-w", "--home", home,
                                     "--defaults", f"{defaults},{parameter_file(layout, out)}", "--enable-fgview",
                                     "--serial0", f"udpclient:127.0.0.1:{ports['outer']}",
                                     "--serial1", f"udpclient:127.0.0.1:{ports['vision']}",
                                     "--serial2", f"udpclient:127.0.0.1:{ports['monitor']}"], procs, logs, cwd=scratch)
    monitor = truth = None
    result: dict = {"layout": layout, "scheme": scheme, "trajectory": trajectory, "mocap": mocap}
    try:
        binary_flight.start_mocap(out, "ardupilot_mocap", ["--fdm", f"127.0.0.1:{5503 + 10 * instance}"], zen, mocap,
                                  procs, logs)
        monitor = Monitor(f"udpin:127.0.0.1:{ports['monitor']}")
        time.sleep(1.0)
        truth = TruthRecorder(zen)
        if layout == "mocap":
            binary_flight.start_vision_forwarder(out, f"udpin:127.0.0.1:{ports['vision']}", zen, procs, logs)
        result |= run_outer(out, scheme, trajectory, duration, f"udpin:127.0.0.1:{ports['outer']}", zen, monitor,
                            truth, ARDUCOPTER_LAND, kill_after_s, extra_outer)
    finally:
        binary_flight.close_flight(truth, monitor, procs, logs)
    return result | binary_flight.read_reports(out, ("vision_forwarder", "ardupilot_mocap", "outer_loop"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.flights.ardupilot_flight", description=__doc__.splitlines()[0])
    ap.add_argument("--binary", default=default_binary(), help="the arducopter SITL binary (default $ARDUPILOT_SITL)")
    ap.add_argument("--defaults", type=Path, help="copter default parameters (default: the binary's source tree's)")
    binary_flight.add_flight_args(ap, LAYOUTS, "mocap", "ardupilot_flight")
    args = ap.parse_args(argv)
    # SIGTERM ends the flight through fly()'s clean-up, which stops every process it started by PID
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    if not args.binary or not Path(args.binary).is_file():
        print("ardupilot_flight: no SITL binary: give --binary or set ARDUPILOT_SITL", file=sys.stderr)
        return 2
    r = fly(Path(args.binary), args.layout, args.scheme, args.out, args.trajectory, args.duration, args.kill_after_s,
            tuple(args.outer_args), args.defaults, args.mocap)
    return binary_flight.finish(r, args, Path(args.binary).name, RUNS_BEGIN, RUNS_END, LAND_COLUMN)


if __name__ == "__main__":
    sys.exit(main())
