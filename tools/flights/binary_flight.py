"""What a flight against a real autopilot binary needs whichever it is (ArduCopter SITL, PX4 SIH): free ports,
a monitor of the vehicle, the outer loop run (and SIGKILLed on request), the scores, and the runs table.

tools.flights.ardupilot_flight and tools.flights.px4_flight start their binary,
its mocap and their own helpers, then hand the outer loop to `run_outer`, which
returns the same result keys for both: exit code, output, log, truth, score,
take-off overshoot and, after a kill, what the vehicle did on its own.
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
from bridge.mavlink_v2 import mavutil
from outer_loop.flight_log import COL, PHASES, read_log
from outer_loop.references import by_name
from tools.flights.live_experiment import ROOT, run_label, score, score_window, stop_process

M = mavutil.mavlink
MOCAPS = ("lab", "ideal")   # the lab scenario's cameras, or the simulator's state itself (the mocap's --ideal)
LEVEL_TILT_RAD = math.radians(2.0)
# The monitor speaks as a component of the vehicle's own system: under ArduPilot's run-book MAV_OPTIONS bit 0 that
# and outer-loop's id are all ArduCopter hears (bridge.identities).
MONITOR_COMPONENT = 25   # MAV_COMP_ID_USER1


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


def start_logged(out: Path, name: str, cmd: list[str], procs: list, logs: list, cwd: Path = ROOT) -> subprocess.Popen:
    """One of a flight's programs started, its output in out/NAME.log; it and its log kept for close_flight."""
    f = open(out / f"{name}.log", "w")
    logs.append(f)
    p = subprocess.Popen(cmd, cwd=cwd, stdout=f, stderr=subprocess.STDOUT)
    procs.append(p)
    return p


def start_mocap(out: Path, name: str, source: list[str], zenoh: str, mocap: str, procs: list, logs: list) -> None:
    """The simulator's mocap program (tools.flights.NAME: `source` its flags naming where the state comes from),
    publishing 50 Hz camera-like poses (or --ideal ones) and the truth on the flight's Zenoh endpoint."""
    start_logged(out, name, [sys.executable, "-m", f"tools.flights.{name}", *source, "--rate-hz", "50",
                             "--zenoh-listen", zenoh, *(("--ideal",) if mocap == "ideal" else ()),
                             "--report", str(out / f"{name}.json")], procs, logs)


def start_vision_forwarder(out: Path, mavlink_url: str, zenoh: str, procs: list, logs: list) -> None:
    """vision-forwarder sending the poses to the autopilot's EKF at 50 Hz (the mocap layout)."""
    start_logged(out, "vision_forwarder", [sys.executable, "-m", "bridge.lab.vision_forwarder", "--mavlink",
                                           mavlink_url, "--rate-hz", "50", "--zenoh-connect", zenoh,
                                           "--report", str(out / "vision_forwarder.json")], procs, logs)


class Monitor:
    """The vehicle's HEARTBEAT, ATTITUDE and STATUSTEXT, stamped on arrival (CLOCK_REALTIME), on its own link
    (`url`: udpin where the autopilot sends to a port of ours, udpout where it answers whoever spoke first)."""

    def __init__(self, url: str, vehicle_sysid: int = 1):
        self.vehicle_sysid = vehicle_sysid
        self.conn = mavutil.mavlink_connection(url, source_system=vehicle_sysid, source_component=MONITOR_COMPONENT)
        self.heartbeats: list[tuple[float, int, bool]] = []
        self.attitude: list[tuple[float, float, float]] = []
        self.texts: list[tuple[float, str]] = []
        self.local: list[tuple[float, float, float, float]] = []   # the autopilot's LOCAL_POSITION_NED, if streamed
        self.params: dict[str, tuple[float, int]] = {}   # PARAM_VALUE as it came: (value field, type)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        asked = 0.0
        sent_heartbeat = -math.inf
        while not self._stop.is_set():
            now = time.time()
            if now - sent_heartbeat > 1.0:   # a udpout link is heard only once it has spoken
                with self._lock:
                    self.conn.mav.heartbeat_send(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                sent_heartbeat = now
            msg = self.conn.recv_match(blocking=True, timeout=0.1)
            now = time.time()
            if self.heartbeats and now - asked > 5.0:   # (re)ask for the attitude at 50 Hz
                with self._lock:
                    self.conn.mav.command_long_send(self.vehicle_sysid, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                    M.MAVLINK_MSG_ID_ATTITUDE, 20000, 0, 0, 0, 0, 0)
                asked = now
            if msg is None:
                continue
            kind = msg.get_type()
            if kind == "HEARTBEAT" and msg.get_srcSystem() == self.vehicle_sysid \
                    and msg.autopilot != M.MAV_AUTOPILOT_INVALID:
                armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
                self.heartbeats.append((now, msg.custom_mode, armed))
            elif kind == "ATTITUDE":
                self.attitude.append((now, msg.roll, msg.pitch))
            elif kind == "STATUSTEXT":
                self.texts.append((now, msg.text))
            elif kind == "LOCAL_POSITION_NED":
                self.local.append((now, msg.x, msg.y, msg.z))
            elif kind == "PARAM_VALUE":
                self.params[msg.param_id] = (msg.param_value, msg.param_type)

    def read_param(self, name: str, timeout_s: float = 5.0) -> tuple[float, int]:
        """PARAM_REQUEST_READ, resent until its PARAM_VALUE: (the value as the wire carries it, its type)."""
        return self._ask(name, lambda: self.conn.mav.param_request_read_send(self.vehicle_sysid, 1, name.encode(), -1),
                         timeout_s)

    def set_param(self, name: str, wire_value: float, param_type: int, timeout_s: float = 5.0) -> tuple[float, int]:
        """PARAM_SET (the value as the autopilot's wire carries it), resent until its PARAM_VALUE echo; that echo."""
        return self._ask(name, lambda: self.conn.mav.param_set_send(self.vehicle_sysid, 1, name.encode(), wire_value,
                                                                    param_type), timeout_s)

    def _ask(self, name: str, send, timeout_s: float) -> tuple[float, int]:
        t_end = time.monotonic() + timeout_s
        self.params.pop(name, None)
        while time.monotonic() < t_end:
            with self._lock:
                send()
            t_ask = time.monotonic() + 0.5
            while time.monotonic() < min(t_ask, t_end):
                if name in self.params:
                    return self.params[name]
                time.sleep(0.02)
        raise TimeoutError(f"no PARAM_VALUE for {name} within {timeout_s:g} s")

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.conn.close()


def after_kill(monitor: Monitor, truth: np.ndarray, t_kill: float, land_mode: int) -> dict:
    """What the vehicle did on its own after outer-loop was killed at t_kill (CLOCK_REALTIME): when its tilt was
    back under LEVEL_TILT_RAD, when its heartbeat first said land_mode, when it disarmed, how far it went."""
    att = np.array([a for a in monitor.attitude if a[0] >= t_kill]) if monitor.attitude else np.zeros((0, 3))
    level = None
    if len(att):
        tilt = np.hypot(att[:, 1], att[:, 2])
        for i in range(len(att)):   # first instant from which the tilt stays under the bound for 0.5 s
            window = (att[:, 0] >= att[i, 0]) & (att[:, 0] <= att[i, 0] + 0.5)
            if np.all(tilt[window] < LEVEL_TILT_RAD) and att[-1, 0] >= att[i, 0] + 0.5:
                level = float(att[i, 0] - t_kill)
                break
    land = next((t - t_kill for t, mode, _ in monitor.heartbeats if t >= t_kill and mode == land_mode), None)
    disarmed = next((t - t_kill for t, _, armed in monitor.heartbeats if t >= t_kill and not armed), None)
    seg = truth[truth[:, 0] >= t_kill] if len(truth) else truth
    out = {"level_s": level, "land_mode_s": land, "disarmed_s": disarmed,
           "texts": [txt for t, txt in monitor.texts if t >= t_kill]}
    if len(seg):
        p0 = seg[0, 1:4]
        out["max_climb_m"] = float(np.max(seg[:, 3]) - p0[2])
        out["max_horizontal_m"] = float(np.max(np.hypot(seg[:, 1] - p0[0], seg[:, 2] - p0[1])))
    return out


def estimate_error(monitor: Monitor, truth: np.ndarray) -> list[float] | None:
    """RMS per axis (W) of the autopilot's own position estimate (LOCAL_POSITION_NED, stamped on arrival) against
    the truth at the same instant, while both were recorded: whether its EKF followed the poses it was fed."""
    if len(monitor.local) < 10 or len(truth) < 10:
        return None
    local = np.array(monitor.local)
    inside = (local[:, 0] >= truth[0, 0]) & (local[:, 0] <= truth[-1, 0])
    if inside.sum() < 10:
        return None
    local = local[inside]
    w = np.array([frames.ned_to_world(p) for p in local[:, 1:4]])
    at = np.column_stack([np.interp(local[:, 0], truth[:, 0], truth[:, k]) for k in (1, 2, 3)])
    return np.sqrt(np.mean((w - at) ** 2, axis=0)).round(4).tolist()


def takeoff_overshoot(truth: np.ndarray, log: np.ndarray, trajectory: str) -> float:
    """The truth's highest point before tracking starts, above the trajectory's start height [m]."""
    track = log[:, COL["phase"]] == PHASES.index("track")
    t_track = log[np.argmax(track), COL["realtime"]] if track.any() else log[-1, COL["realtime"]]
    before = truth[truth[:, 0] < t_track]
    return float(np.max(before[:, 3]) - by_name(trajectory).sample(0.0)[2])


def run_outer(out: Path, scheme: str, trajectory: str, duration: float, mavlink_url: str, zenoh: str,
              monitor: Monitor, truth, land_mode: int, kill_after_s: float | None = None,
              extra_outer: tuple = ()) -> dict:
    """outer-loop as a process against the vehicle (its log and report in `out`), SIGKILLed kill_after_s after
    it armed if asked (then the vehicle is watched until it disarms, a minute at most); the result keys."""
    log_path = out / f"outer-{run_label(scheme, trajectory)}.qblog"
    outer_cmd = [sys.executable, "-m", "outer_loop.main", "--scheme", scheme, "--trajectory", trajectory,
                 "--mavlink", mavlink_url, "--zenoh-connect", zenoh,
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
    result = {"returncode": outer.returncode, "stdout": "".join(lines), "log": str(log_path), "truth": samples}
    if t_kill is not None:
        result["after_kill"] = after_kill(monitor, samples, t_kill, land_mode)
    if log_path.exists() and outer.returncode == 0:
        _, log = read_log(log_path)
        result["takeoff_overshoot_m"] = takeoff_overshoot(samples, log, trajectory)
        try:
            result["score"] = score(samples, log, trajectory, score_window(duration))
        except ValueError as exc:
            result["score"], result["score_error"] = None, str(exc)
    result["texts"] = [txt for _, txt in monitor.texts]
    result["estimate_rms_m"] = estimate_error(monitor, samples)
    return result


def close_flight(truth, monitor: Monitor | None, procs: list, logs: list) -> None:
    """A flight's own parts stopped, newest first: the truth recorder, the monitor, its programs, their logs."""
    if truth is not None:
        truth.close()
    if monitor is not None:
        monitor.close()
    for p in reversed(procs):
        stop_process(p)
    for f in logs:
        f.close()


def read_reports(out: Path, names: tuple[str, ...]) -> dict:
    """The reports the flight's programs wrote into `out` as they stopped (NAME.json), by name, where written."""
    return {name: json.loads((out / f"{name}.json").read_text()) for name in names if (out / f"{name}.json").exists()}


def record(result: dict, path: Path, binary: str) -> None:
    """Keep this flight's figures in the runs file (one entry per layout, scheme and kind of run)."""
    runs = json.loads(path.read_text()) if path.exists() else {}
    key = f"{result['layout']}/{result['scheme']}/{result['mocap']}" + ("/kill" if "after_kill" in result else "")
    key = key if result.get("trajectory", "lemniscate") == "lemniscate" else f"{key}@{result['trajectory']}"
    entry = {"exit": result["returncode"], "binary": binary,
             "takeoff_overshoot_m": result.get("takeoff_overshoot_m"), "score": result.get("score")}
    if "after_kill" in result:
        entry["kill_after_s"] = result.get("kill_after_s")
        entry["after_kill"] = {k: v for k, v in result["after_kill"].items() if k != "texts"}
    runs[key] = entry
    path.write_text(json.dumps(runs, indent=2, sort_keys=True) + "\n")


def runs_markdown(runs: dict, land_column: str) -> str:
    def f(v, fmt):
        return "-" if v is None else format(v, fmt)
    # a trajectory column once any run flew another trajectory than the lemniscate (its key says @trajectory)
    by_trajectory = any("@" in key for key in runs)
    rows = ["| layout | scheme |" + (" trajectory |" if by_trajectory else "") + " mocap | exit | x~ [m] | y~ [m] | "
            "z~ [m] | psi~ [deg] | take-off overshoot [m] |", "|---|---|---|---|---|---|---|---|---|" +
            ("---|" if by_trajectory else "")]
    kills = [f"| layout | scheme | mocap | killed after arming [s] | level (tilt < 2 deg) [s] | {land_column} [s] | "
             "disarmed [s] | climb meanwhile [m] | drift meanwhile [m] |", "|---|---|---|---|---|---|---|---|---|"]
    for key in sorted(runs):
        r = runs[key]
        key, _, trajectory = key.partition("@")
        layout, scheme, mocap, *kill = key.split("/")
        if kill:
            k = r["after_kill"]
            kills.append(f"| {layout} | {scheme.upper()} | {mocap} | {f(r.get('kill_after_s'), '.0f')} | {f(k['level_s'], '.2f')} | "
                         f"{f(k['land_mode_s'], '.2f')} | {f(k['disarmed_s'], '.1f')} | {f(k.get('max_climb_m'), '.2f')} | "
                         f"{f(k.get('max_horizontal_m'), '.2f')} |")
        else:
            s = r["score"] or {}
            column = f" {trajectory or 'lemniscate'} |" if by_trajectory else ""
            rows.append(f"| {layout} | {scheme.upper()} |{column} {mocap} | {r['exit']} | "
                        f"{f(s.get('x'), '.4f')} | {f(s.get('y'), '.4f')} | "
                        f"{f(s.get('z'), '.4f')} | {f(s.get('psi_deg'), '.2f')} | {f(r['takeoff_overshoot_m'], '.3f')} |")
    return "\n".join(rows) + "\n\n" + "\n".join(kills) + "\n"


def update_doc(doc: Path, runs_path: Path, begin: str, end: str, land_column: str) -> None:
    """Rewrite the runs table between the markers from the runs file."""
    text = doc.read_text(encoding="utf-8")
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    doc.write_text(f"{head}{begin}\n{runs_markdown(json.loads(runs_path.read_text()), land_column)}{end}{tail}",
                   encoding="utf-8")


def add_flight_args(ap: argparse.ArgumentParser, layouts: tuple, default_layout: str, out: str) -> None:
    """The flags every flight against a binary takes (after the binary's own)."""
    ap.add_argument("--layout", choices=layouts, default=default_layout)
    ap.add_argument("--scheme", default="ecpd")
    ap.add_argument("--trajectory", default="lemniscate")
    ap.add_argument("--duration", type=float, default=35.0)
    ap.add_argument("--kill-after-s", type=float, help="SIGKILL outer-loop this long after it armed")
    ap.add_argument("--mocap", choices=MOCAPS, default="lab", help="camera model (default: the lab scenario's)")
    ap.add_argument("--out", type=Path, default=Path(out))
    ap.add_argument("--record", type=Path, metavar="JSON", help="keep the figures in this runs file")
    ap.add_argument("--update-doc", type=Path, metavar="MD", help="rewrite the runs table of this file from --record")
    ap.add_argument("outer_args", nargs="*", help="extra outer-loop flags, after --")


def finish(r: dict, args, binary: str, begin: str, end: str, land_column: str) -> int:
    """A flight's result written (result.json), recorded (--record, --update-doc) and printed; the exit code."""
    if args.kill_after_s is not None:
        r["kill_after_s"] = args.kill_after_s
    (args.out / "result.json").write_text(json.dumps(r, indent=2, default=str))
    if args.record:
        record(r, args.record, binary)
        if args.update_doc:
            update_doc(args.update_doc, args.record, begin, end, land_column)
    s = r.get("score") or {}
    print(f"{args.layout} {args.scheme} {args.trajectory}: exit {r['returncode']}; " + (
        f"x~ {s['x']:.4f} y~ {s['y']:.4f} z~ {s['z']:.4f} m psi~ {s['psi_deg']:.2f} deg; " if s else "no score; ")
        + (f"take-off overshoot {r['takeoff_overshoot_m']:.3f} m" if "takeoff_overshoot_m" in r else ""))
    if r.get("estimate_rms_m") is not None:
        print(f"the autopilot's own position estimate against the truth, RMS x, y, z: {r['estimate_rms_m']} m")
    if "after_kill" in r:
        print(f"after SIGKILL: {json.dumps({k: v for k, v in r['after_kill'].items() if k != 'texts'})}")
    return 0 if r["returncode"] == 0 or args.kill_after_s is not None else 1
