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
import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from bridge import frames
from bridge.lab import runbook
from bridge.mavlink_v2 import mavutil
from outer_loop.flight_log import COL, PHASES, read_log
from outer_loop.references import by_name
from tools.flights.live_experiment import ROOT, TruthRecorder, free_port, run_label, score, score_window, stop_process

LAYOUTS = ("gps", "mocap")
SIM_STAND_INS = {"gps": {}, "mocap": {"SIM_GPS1_ENABLE": 0}}
LAND, GUIDED_NOGPS = 9, 20
LEVEL_TILT_RAD = math.radians(2.0)
# The monitor speaks as a component of the vehicle's own system: under the run-book's MAV_OPTIONS bit 0 that
# and outer-loop's id are all ArduCopter hears (bridge.identities).
MONITOR_SYSID, MONITOR_COMPONENT = 1, 25   # MAV_COMP_ID_USER1


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def port_free(port: int, kind: int) -> bool:
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind(("127.0.0.1", port))
            return True
        except OSError:
            return False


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


class Monitor:
    """The vehicle's HEARTBEAT, ATTITUDE and STATUSTEXT, stamped on arrival (CLOCK_REALTIME)."""

    def __init__(self, port: int):
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=MONITOR_SYSID,
                                               source_component=MONITOR_COMPONENT)
        self.heartbeats: list[tuple[float, int, bool]] = []
        self.attitude: list[tuple[float, float, float]] = []
        self.texts: list[tuple[float, str]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        asked = 0.0
        while not self._stop.is_set():
            msg = self.conn.recv_match(blocking=True, timeout=0.1)
            now = time.time()
            if self.heartbeats and now - asked > 5.0:   # (re)ask for the attitude at 50 Hz
                self.conn.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                mavutil.mavlink.MAVLINK_MSG_ID_ATTITUDE, 20000, 0, 0, 0, 0, 0)
                asked = now
            if msg is None:
                continue
            kind = msg.get_type()
            if kind == "HEARTBEAT" and msg.get_srcSystem() == 1 and msg.autopilot != mavutil.mavlink.MAV_AUTOPILOT_INVALID:
                armed = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                self.heartbeats.append((now, msg.custom_mode, armed))
            elif kind == "ATTITUDE":
                self.attitude.append((now, msg.roll, msg.pitch))
            elif kind == "STATUSTEXT":
                self.texts.append((now, msg.text))
            if len(self.heartbeats) % 50 == 1 and kind == "HEARTBEAT":
                self.conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                             mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.conn.close()


def after_kill(monitor: Monitor, truth: np.ndarray, t_kill: float) -> dict:
    """What the vehicle did on its own after outer-loop was killed at t_kill (CLOCK_REALTIME)."""
    att = np.array([a for a in monitor.attitude if a[0] >= t_kill]) if monitor.attitude else np.zeros((0, 3))
    level = None
    if len(att):
        tilt = np.hypot(att[:, 1], att[:, 2])
        for i in range(len(att)):   # first instant from which the tilt stays under the bound for 0.5 s
            window = (att[:, 0] >= att[i, 0]) & (att[:, 0] <= att[i, 0] + 0.5)
            if np.all(tilt[window] < LEVEL_TILT_RAD) and att[-1, 0] >= att[i, 0] + 0.5:
                level = float(att[i, 0] - t_kill)
                break
    land = next((t - t_kill for t, mode, _ in monitor.heartbeats if t >= t_kill and mode == LAND), None)
    disarmed = next((t - t_kill for t, _, armed in monitor.heartbeats if t >= t_kill and not armed), None)
    seg = truth[truth[:, 0] >= t_kill] if len(truth) else truth
    out = {"level_s": level, "land_mode_s": land, "disarmed_s": disarmed,
           "texts": [txt for t, txt in monitor.texts if t >= t_kill]}
    if len(seg):
        p0 = seg[0, 1:4]
        out["max_climb_m"] = float(np.max(seg[:, 3]) - p0[2])
        out["max_horizontal_m"] = float(np.max(np.hypot(seg[:, 1] - p0[0], seg[:, 2] - p0[1])))
    return out


def takeoff_overshoot(truth: np.ndarray, log: np.ndarray, trajectory: str) -> float:
    """The truth's highest point before tracking starts, above the trajectory's start height [m]."""
    track = log[:, COL["phase"]] == PHASES.index("track")
    t_track = log[np.argmax(track), COL["realtime"]] if track.any() else log[-1, COL["realtime"]]
    before = truth[truth[:, 0] < t_track]
    return float(np.max(before[:, 3]) - by_name(trajectory).sample(0.0)[2])


def parameter_file(layout: str, out: Path) -> Path:
    values = dict(SIM_STAND_INS[layout])
    text = runbook.parm_text() if layout == "mocap" else ""
    text += "".join(f"{k} {v:g}\n" for k, v in values.items())
    path = out / f"{layout}.parm"
    path.write_text(text)
    return path


MOCAPS = ("lab", "ideal")   # the lab scenario's cameras, or the physics state itself (ardupilot-mocap --ideal)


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

    def start(name: str, cmd: list[str], cwd: Path = ROOT) -> subprocess.Popen:
        f = open(out / f"{name}.log", "w")
        logs.append(f)
        p = subprocess.Popen(cmd, cwd=cwd, stdout=f, stderr=subprocess.STDOUT)
        procs.append(p)
        return p

    start("arducopter", [str(binary), "--model", "quad", "-I", str(instance), "-w", "--home", home,
                         "--defaults", f"{defaults},{parameter_file(layout, out)}", "--enable-fgview",
                         "--serial0", f"udpclient:127.0.0.1:{ports['outer']}",
                         "--serial1", f"udpclient:127.0.0.1:{ports['vision']}",
                         "--serial2", f"udpclient:127.0.0.1:{ports['monitor']}"], cwd=scratch)
    monitor = truth = None
    result: dict = {"layout": layout, "scheme": scheme, "trajectory": trajectory, "mocap": mocap}
    try:
        start("ardupilot_mocap", [sys.executable, "-m", "tools.flights.ardupilot_mocap", "--fdm",
                                  f"127.0.0.1:{5503 + 10 * instance}", "--rate-hz", "50", "--zenoh-listen", zen,
                                  *(("--ideal",) if mocap == "ideal" else ()),
                                  "--report", str(out / "ardupilot_mocap.json")])
        monitor = Monitor(ports["monitor"])
        time.sleep(1.0)
        truth = TruthRecorder(zen)
        if layout == "mocap":
            start("vision_forwarder", [sys.executable, "-m", "bridge.lab.vision_forwarder", "--mavlink",
                                       f"udpin:127.0.0.1:{ports['vision']}", "--rate-hz", "50", "--zenoh-connect",
                                       zen, "--report", str(out / "vision_forwarder.json")])
        log_path = out / f"outer-{run_label(scheme, trajectory)}.qblog"
        outer_cmd = [sys.executable, "-m", "outer_loop.main", "--scheme", scheme, "--trajectory", trajectory,
                     "--mavlink", f"udpin:127.0.0.1:{ports['outer']}", "--zenoh-connect", zen,
                     "--duration", str(duration), "--log", str(log_path), "--arm-timeout-s", "120",
                     "--report", str(out / "outer_loop.json"), *extra_outer]
        outer = subprocess.Popen(outer_cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        lines: list[str] = []
        armed_at: list[float] = []

        def read_outer() -> None:
            for line in outer.stdout:
                lines.append(line)
                if "armed after" in line and not armed_at:
                    armed_at.append(time.time())
        reader = threading.Thread(target=read_outer, daemon=True)
        reader.start()
        t_kill = None
        t_end = time.monotonic() + duration + 240
        while outer.poll() is None and time.monotonic() < t_end:
            if kill_after_s is not None and armed_at and time.time() >= armed_at[0] + kill_after_s:
                os.kill(outer.pid, signal.SIGKILL)
                t_kill = time.time()
                break
            time.sleep(0.02)
        if outer.poll() is None and t_kill is None:
            stop_process(outer)
        outer.wait()
        reader.join(2.0)
        if t_kill is not None:   # the vehicle on its own: wait for it to disarm (or give up after a minute)
            t_wait = time.monotonic() + 60.0
            while time.monotonic() < t_wait and not any(t > t_kill and not a for t, _, a in monitor.heartbeats):
                time.sleep(0.1)
            time.sleep(0.5)
        samples = truth.array()
        result |= {"returncode": outer.returncode, "stdout": "".join(lines), "log": str(log_path), "truth": samples}
        if t_kill is not None:
            result["after_kill"] = after_kill(monitor, samples, t_kill)
        if log_path.exists() and outer.returncode == 0:
            _, log = read_log(log_path)
            result["takeoff_overshoot_m"] = takeoff_overshoot(samples, log, trajectory)
            try:
                result["score"] = score(samples, log, trajectory, score_window(duration))
            except ValueError as exc:
                result["score"], result["score_error"] = None, str(exc)
        result["texts"] = [txt for _, txt in monitor.texts]
    finally:
        if truth is not None:
            truth.close()
        if monitor is not None:
            monitor.close()
        for p in reversed(procs):
            stop_process(p)
        for f in logs:
            f.close()
    # each program writes its report as it stops
    for name in ("vision_forwarder", "ardupilot_mocap", "outer_loop"):
        path = out / f"{name}.json"
        if path.exists():
            result[name] = json.loads(path.read_text())
    return result


RUNS_BEGIN, RUNS_END = "<!-- ardupilot-runs:begin -->", "<!-- ardupilot-runs:end -->"


def record(result: dict, path: Path, binary: Path) -> None:
    """Keep this flight's figures in the runs file (one entry per layout, scheme and kind of run)."""
    runs = json.loads(path.read_text()) if path.exists() else {}
    key = f"{result['layout']}/{result['scheme']}/{result['mocap']}" + ("/kill" if "after_kill" in result else "")
    entry = {"exit": result["returncode"], "binary": binary.name,
             "takeoff_overshoot_m": result.get("takeoff_overshoot_m"), "score": result.get("score")}
    if "after_kill" in result:
        entry["kill_after_s"] = result.get("kill_after_s")
        entry["after_kill"] = {k: v for k, v in result["after_kill"].items() if k != "texts"}
    runs[key] = entry
    path.write_text(json.dumps(runs, indent=2, sort_keys=True) + "\n")


def runs_markdown(runs: dict) -> str:
    def f(v, fmt):
        return "-" if v is None else format(v, fmt)
    rows = ["| layout | scheme | mocap | exit | x~ [m] | y~ [m] | z~ [m] | psi~ [deg] | take-off overshoot [m] |",
            "|---|---|---|---|---|---|---|---|---|"]
    kills = ["| layout | scheme | mocap | killed after arming [s] | level (tilt < 2 deg) [s] | LAND (FS_GCS) [s] | "
             "disarmed [s] | climb meanwhile [m] | drift meanwhile [m] |", "|---|---|---|---|---|---|---|---|---|"]
    for key in sorted(runs):
        r = runs[key]
        layout, scheme, mocap, *kill = key.split("/")
        if kill:
            k = r["after_kill"]
            kills.append(f"| {layout} | {scheme.upper()} | {mocap} | {f(r.get('kill_after_s'), '.0f')} | {f(k['level_s'], '.2f')} | "
                         f"{f(k['land_mode_s'], '.2f')} | {f(k['disarmed_s'], '.1f')} | {f(k.get('max_climb_m'), '.2f')} | "
                         f"{f(k.get('max_horizontal_m'), '.2f')} |")
        else:
            s = r["score"] or {}
            rows.append(f"| {layout} | {scheme.upper()} | {mocap} | {r['exit']} | {f(s.get('x'), '.4f')} | {f(s.get('y'), '.4f')} | "
                        f"{f(s.get('z'), '.4f')} | {f(s.get('psi_deg'), '.2f')} | {f(r['takeoff_overshoot_m'], '.3f')} |")
    return "\n".join(rows) + "\n\n" + "\n".join(kills) + "\n"


def update_doc(doc: Path, runs_path: Path) -> None:
    text = doc.read_text(encoding="utf-8")
    head, rest = text.split(RUNS_BEGIN, 1)
    _, tail = rest.split(RUNS_END, 1)
    doc.write_text(f"{head}{RUNS_BEGIN}\n{runs_markdown(json.loads(runs_path.read_text()))}{RUNS_END}{tail}",
                   encoding="utf-8")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.flights.ardupilot_flight", description=__doc__.splitlines()[0])
    ap.add_argument("--binary", default=default_binary(), help="the arducopter SITL binary (default $ARDUPILOT_SITL)")
    ap.add_argument("--defaults", type=Path, help="copter default parameters (default: the binary's source tree's)")
    ap.add_argument("--layout", choices=LAYOUTS, default="mocap")
    ap.add_argument("--scheme", default="ecpd")
    ap.add_argument("--trajectory", default="lemniscate")
    ap.add_argument("--duration", type=float, default=35.0)
    ap.add_argument("--kill-after-s", type=float, help="SIGKILL outer-loop this long after it armed")
    ap.add_argument("--mocap", choices=MOCAPS, default="lab", help="camera model (default: the lab scenario's)")
    ap.add_argument("--out", type=Path, default=Path("ardupilot_flight"))
    ap.add_argument("--record", type=Path, metavar="JSON", help="keep the figures in this runs file")
    ap.add_argument("--update-doc", type=Path, metavar="MD", help="rewrite the runs table of this file from --record")
    ap.add_argument("outer_args", nargs="*", help="extra outer-loop flags, after --")
    args = ap.parse_args(argv)
    # SIGTERM ends the flight through fly()'s clean-up, which stops every process it started by PID
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    if not args.binary or not Path(args.binary).is_file():
        print("ardupilot_flight: no SITL binary: give --binary or set ARDUPILOT_SITL", file=sys.stderr)
        return 2
    r = fly(Path(args.binary), args.layout, args.scheme, args.out, args.trajectory, args.duration, args.kill_after_s,
            tuple(args.outer_args), args.defaults, args.mocap)
    (args.out / "result.json").write_text(json.dumps(r, indent=2, default=str))
    if args.kill_after_s is not None:
        r["kill_after_s"] = args.kill_after_s
    if args.record:
        record(r, args.record, Path(args.binary))
        if args.update_doc:
            update_doc(args.update_doc, args.record)
    s = r.get("score") or {}
    print(f"{args.layout} {args.scheme}: exit {r['returncode']}; " + (
        f"x~ {s['x']:.4f} y~ {s['y']:.4f} z~ {s['z']:.4f} m psi~ {s['psi_deg']:.2f} deg; " if s else "no score; ")
        + (f"take-off overshoot {r['takeoff_overshoot_m']:.3f} m" if "takeoff_overshoot_m" in r else ""))
    if "after_kill" in r:
        print(f"after SIGKILL: {json.dumps({k: v for k, v in r['after_kill'].items() if k != 'texts'})}")
    return 0 if r["returncode"] == 0 or args.kill_after_s is not None else 1


if __name__ == "__main__":
    sys.exit(main())
