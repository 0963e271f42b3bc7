"""Fly the paper's experiment live: `sitl` and `outer-loop` as processes, the table from what they recorded.

    live-experiment --scheme grnn --trajectory lemniscate            # 35 s of trajectory, ~50 s in all
    live-experiment --scheme ecpd --trajectory circle --scenario lab --seed 1

Starts `sitl` (loopback, free ports) and `outer-loop` against it, records the
simulator's ground truth from Zenoh while they fly (take-off, settle, the
trajectory, landing), then scores the flight exactly as the batch experiment
does: RMS of x~, y~, z~ [m] and psi~ [deg] over 10-35 s of the trajectory's
own time, truth against the reference. The batch result for the same scheme,
scenario and seed is printed beside it; figures go to --out.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import math
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from bridge import cli, frames, pose_codec
from bridge.keys import VehicleKeys
from bridge.zenoh_session import ZenohFlags, open_session
from outer_loop.flight_log import COL, read_log
from outer_loop.laws import DIRECT, LAWS
from outer_loop.main import QBALL_PROFILE, SCHEMES, default_gains
from outer_loop.references import by_name, check_feasible
from tools.flights.flight_progress import FlightProgress
from tools.flights.host_cpu import cpu_ticks, percent, stolen_share
from tools.flights.metrics import WINDOW_S, position_error_rms, tracking_scores, window_mask

ROOT = Path(__file__).resolve().parents[2]
IMPAIRED_KEY = "impaired/qball2_0/mocap/pose"
# outer-loop --align-to-poses for a live flight: its cycle wakes this long after each of sitl's ticks, late enough
# for the tick's poses to have crossed Zenoh and early enough for its command to reach the next tick (both
# loops at 500 Hz; docs/ARCHITECTURE.md, "Two clocks"). Measured on loopback (outer-loop --report,
# publish_to_decode_ms): at 0.8 ms over a tenth of the poses waited a further cycle (p90 2.65 ms), at 1.2 ms
# fewer than a tenth (p90 1.2 ms), and 99.5 % of the ticks still read exactly one setpoint.
CYCLE_OFFSET_S = 0.0012


def run_label(scheme: str, trajectory: str) -> str:
    """What a flight's files are named after: the scheme and the trajectory's name (a file's stem, never its
    path: a trajectory given as dir/file.toml or /abs/file.csv names its files file), in [A-Za-z0-9_.-]."""
    name = trajectory if "/" not in trajectory and not trajectory.endswith((".toml", ".csv")) \
        else Path(trajectory).stem
    return re.sub(r"[^A-Za-z0-9_.-]", "_", f"{scheme}-{name}")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class TruthRecorder:
    """The simulator's truth poses from Zenoh: (capture realtime [s], x, y, z, psi)."""

    def __init__(self, endpoint: str):
        self.rows: list[tuple] = []
        self._lock = threading.Lock()
        self.session = open_session(ZenohFlags(listen=(), connect=(endpoint,)))
        self.sub = self.session.declare_subscriber(VehicleKeys().truth_pose, self._on)

    def _on(self, sample) -> None:
        p = pose_codec.decode(bytes(sample.payload.to_bytes()))
        yaw = frames.euler_from_quat(p.quaternion)[2]
        with self._lock:
            self.rows.append((p.capture_time_s, *p.position, yaw))

    def array(self) -> np.ndarray:
        with self._lock:
            return np.array(sorted(self.rows))

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


def score(truth: np.ndarray, log: np.ndarray, trajectory: str, window=WINDOW_S) -> dict:
    """RMS over the window of the trajectory's own time, truth against the analytic reference."""
    ref = by_name(trajectory)
    rt, t_traj = log[:, COL["realtime"]], log[:, COL["t_traj"]]
    # Each truth sample's trajectory time, from the log's realtime -> trajectory-time map.
    tt = np.interp(truth[:, 0], rt, t_traj)
    m = window_mask(tt, window)
    refs = np.zeros((len(tt), 4))
    refs[m] = [ref.sample(t)[0:4] for t in tt[m]]   # the reference only where it is scored
    out = tracking_scores(tt, truth[:, 1:5], refs, window, min_samples=10)
    out["samples"] = int(m.sum())
    return out


SHORT_FLIGHT_S = WINDOW_S[0] + 5.0


def score_window(duration: float) -> tuple[float, float]:
    """The paper's 10-35 s, cut at the end of a shorter trajectory; a trajectory shorter than 15 s is scored
    over its last two thirds (the first third is the transient the paper's 10 s leave out)."""
    if duration < SHORT_FLIGHT_S:
        return duration / 3.0, duration
    return WINDOW_S[0], min(WINDOW_S[1], duration)


def batch_twin(scheme_gains: str, trajectory: str, scenario: str, seed: int, impairment=None,
               duration: float = WINDOW_S[1], settle_s: float = 4.0, preflight_s: float | None = None):
    """The batch flight standing for a live one (the same plan: settle_s as outer-loop's --settle; preflight_s
    when the live plan started on sitl's clock, plan_zero_sim_s: tools.flights.batch_flight.PREFLIGHT_S, the lockstep
    pair's, by default): its FlightResult. impairment: a name, a file or a loaded Impairment."""
    from sitl.scenario import load_scenario
    from sitl.vehicle_profile import load_profile
    from tools.flights.batch_flight import FlightSetup, fly

    from bridge.impairment import load_impairment

    timing = {} if preflight_s is None else {"preflight_s": preflight_s}
    return fly(FlightSetup(load_profile("qball2"), load_scenario(scenario), scheme_gains, by_name(trajectory),
                           seed=seed, duration_s=duration, settle_s=settle_s, **timing,
                           impairment=load_impairment(impairment) if isinstance(impairment, (str, Path)) else impairment))


def twin_score(twin, duration: float) -> dict:
    """A batch twin's RMS over the live flight's window (score_window), and its position RMS."""
    from tools.flights.metrics import tracking_rms

    rms = tracking_rms(twin, score_window(duration))
    return rms | {"pos": position_error_rms(rms), "diverged": twin.diverged}


def batch_score(scheme_gains: str, trajectory: str, scenario: str, seed: int, impairment=None,
                duration: float = WINDOW_S[1], settle_s: float = 4.0, preflight_s: float | None = None) -> dict:
    """The batch twin's score (batch_twin, twin_score)."""
    return twin_score(batch_twin(scheme_gains, trajectory, scenario, seed, impairment, duration, settle_s,
                                 preflight_s), duration)


class Started:
    """Every process a live flight starts, stopped by PID in reverse order of starting (`stop_all`); while
    a flight runs in the main thread (`stopping_on_sigterm`), SIGTERM unwinds as Ctrl-C does (SystemExit),
    so the caller's cleanup runs: a signal's default action would leave sitl and the rest flying. A SIGTERM
    that comes while a process is being started waits until it is on the list (raised inside Popen, the
    child would be nobody's to stop)."""

    def __init__(self):
        self.procs: list[subprocess.Popen] = []
        self._starting = False
        self._exit_code: int | None = None

    def start(self, cmd: list[str], **popen) -> subprocess.Popen:
        self._starting = True
        try:
            proc = subprocess.Popen(cmd, cwd=ROOT, **popen)
            self.procs.append(proc)
        finally:
            self._starting = False
        if self._exit_code is not None:
            sys.exit(self._exit_code)
        return proc

    def stop_all(self) -> None:
        for proc in reversed(self.procs):
            stop_process(proc)

    def _on_sigterm(self, signum, _frame) -> None:
        if self._starting:
            self._exit_code = 128 + signum
        else:
            sys.exit(128 + signum)

    @contextlib.contextmanager
    def stopping_on_sigterm(self):
        if threading.current_thread() is not threading.main_thread():   # only there can a handler be set
            yield
            return
        before = signal.signal(signal.SIGTERM, self._on_sigterm)
        try:
            yield
        finally:
            signal.signal(signal.SIGTERM, before)


def fly_live(scheme: str, trajectory: str, scenario: str, seed: int, out: Path, gains: str | None = None,
             duration: float = 35.0, extra_outer: tuple = (), extra_sitl: tuple = (),
             impairment: str | None = None, layout: str = "direct", on_start=None,
             cpu_latency_us: int = 0) -> dict:
    """One live flight; returns the score, the outer loop's exit code and where the logs are.

    With an impairment file the whole file is applied, as the batch run applies it: the poses
    reach the outer loop through bridge.lab.impairment_bridge (which listens on its own endpoint:
    the outer loop hears only the impaired poses); when the command or telemetry link is
    impaired the outer loop talks to the vehicle through bridge.lab.mavlink_impairment_proxy; the
    process section's loop jitter goes to both loops and its busy workers (bridge.lab.cpu_load) run
    beside them. What each relay applied is recorded in out/applied*.jsonl.

    layout "hardware" wires the processes as a real lab would be: sitl stands for the autopilot
    and serves its mocap only as an OptiTrack NatNet server (no Zenoh poses of its own), which
    bridge.lab.mocap_bridge reads and puts on Zenoh for the outer loop; bridge.lab.vision_forwarder sends
    those poses to the autopilot as VISION_POSITION_ESTIMATE; bridge.lab.telemetry_bridge puts the
    telemetry on Zenoh. What each of them counted is returned under "hardware".

    on_start, if given, is called once everything but the outer loop runs, with the Zenoh endpoint
    sitl listens on and the PIDs started so far (a soak test watches them from there).

    cpu_latency_us is every real-time program's --cpu-latency-us (sitl, the outer loop and the impairment
    programs): 0 by default, so idle CPUs poll while the flight lasts and its loops keep time on a virtual
    machine (bridge.realtime.CpuLatencyHold); -1 asks for no bound."""
    from bridge.impairment import load_impairment

    if layout not in LAYOUTS:
        raise ValueError(f"layout {layout!r}: not one of {LAYOUTS}")
    if layout == "hardware" and impairment:
        raise ValueError("the hardware layout takes no impairment file (yet)")

    out.mkdir(parents=True, exist_ok=True)
    imp = load_impairment(impairment) if impairment else None   # a malformed file stops here
    mav, zen = free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{zen}"
    started = Started()      # sitl, proxy, load, bridge, the lab's programs, the outer loop: stopped by PID
    direct = ("--direct",) if LAWS[scheme].command_kind == DIRECT else ()   # sitl must accept thrust/torques
    latency = ("--cpu-latency-us", str(cpu_latency_us))
    jitter = ("--loop-jitter-s", str(imp.loop_jitter_s)) if imp is not None and imp.loop_jitter_s > 0 else ()
    natnet = free_port() if layout == "hardware" else None
    hardware = ("--natnet", f"127.0.0.1:{natnet}", "--no-zenoh-poses") if natnet else ()
    label = run_label(scheme, trajectory)
    sitl_log = open(out / f"sitl-{label}.log", "w")
    truth = None
    log_path = out / f"outer-{label}.qblog"
    vehicle_url = f"tcp:127.0.0.1:{mav}"
    on_sigterm = started.stopping_on_sigterm()
    on_sigterm.__enter__()
    ticks_before = cpu_ticks()
    try:
        sitl = started.start([sys.executable, "-m", "sitl.main", "--scenario", scenario, "--seed", str(seed),
                              "--mavlink", f"tcpin:127.0.0.1:{mav}", "--zenoh-listen", endpoint,
                              "--report", str(out / f"sitl-{label}.json"), *direct, *jitter,
                              *hardware, *latency, *extra_sitl],
                             stdout=sitl_log, stderr=subprocess.STDOUT)
        _wait_port(mav, sitl)
        truth = TruthRecorder(endpoint)
        pose_args: tuple = ("--zenoh-connect", endpoint)
        if layout == "hardware":
            pose_args = _start_hardware_layout(started, out, natnet, vehicle_url, endpoint)
        if imp is not None and not (imp.command.is_clean and imp.telemetry.is_clean):
            proxy_port = free_port()
            proxy = started.start([sys.executable, "-m", "bridge.lab.mavlink_impairment_proxy", "--impairment",
                                   impairment, "--seed", str(seed), "--listen", f"127.0.0.1:{proxy_port}",
                                   "--mavlink", f"127.0.0.1:{mav}", "--record", str(out / "applied_mavlink.jsonl"),
                                   *latency],
                                  stdout=subprocess.PIPE, text=True)
            proxy.stdout.readline()
            vehicle_url = f"tcp:127.0.0.1:{proxy_port}"
        if imp is not None and imp.cpu_load_workers > 0:
            started.start([sys.executable, "-m", "bridge.lab.cpu_load", "--impairment", impairment,
                           "--seconds", str(duration + 120)], stdout=subprocess.DEVNULL)
        if impairment:
            own = f"tcp/127.0.0.1:{free_port()}"
            bridge = started.start([sys.executable, "-m", "bridge.lab.impairment_bridge", "--impairment", impairment,
                                    "--seed", str(seed), "--pose-in", VehicleKeys().mocap_pose,
                                    "--pose-out", IMPAIRED_KEY, "--record", str(out / "applied.jsonl"),
                                    "--zenoh-connect", endpoint, "--zenoh-listen", own, *latency],
                                   stdout=subprocess.PIPE, text=True)
            bridge.stdout.readline()
            pose_args = ("--zenoh-connect", endpoint, "--zenoh-connect", own, "--pose-key", IMPAIRED_KEY)
        if on_start is not None:
            on_start({"endpoint": endpoint, "pids": {"sitl": sitl.pid,   # then the helpers; the outer loop is next
                                                      **{str(h.args[2]): h.pid for h in started.procs[1:]}}})
        outer = started.start([sys.executable, "-m", "outer_loop.main", "--scheme", scheme, "--trajectory", trajectory,
                               "--mavlink", vehicle_url, *pose_args, *jitter, "--align-to-poses", str(CYCLE_OFFSET_S),
                               "--duration", str(duration), "--log", str(log_path), "--seed", str(seed),
                               *(("--gains", gains) if gains else ()), *latency,
                               "--report", str(out / f"outer-{label}.json"), *extra_outer],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        outer_stdout, outer_stderr = outer.communicate(timeout=duration + 120)
        samples = truth.array()
    finally:
        started.stop_all()   # the outer loop (if it still runs), the helpers, sitl: the reverse of starting
        if truth is not None:
            truth.close()
        sitl_log.close()
        on_sigterm.__exit__(None, None, None)
    stolen = stolen_share(ticks_before, cpu_ticks())
    result = {"returncode": outer.returncode, "stdout": outer_stdout, "stderr": outer_stderr,
              "log": str(log_path), "truth": samples}
    sitl_report_path = out / f"sitl-{label}.json"
    sitl_report = json.loads(sitl_report_path.read_text()) if sitl_report_path.exists() else None
    result["host"] = host_timing(stolen, sitl_report, log_path)
    if sitl_report is not None:
        result["events"] = events_alignment(sitl_report, scenario)
    if layout == "hardware":
        result["hardware"] = {"external_nav": sitl_report["external_nav"], "natnet": sitl_report["natnet"]} | {
            name: json.loads((out / f"{name}.json").read_text()) for name in HARDWARE_PROGRAMS
            if (out / f"{name}.json").exists()}
    if outer.returncode == 0:
        _, log = read_log(log_path)
        if sitl_report is not None and len(log):   # where the batch twin's plan starts
            result["plan_zero_sim_s"] = plan_zero_sim_s(sitl_report, log)
        try:
            result["score"] = score(samples, log, trajectory, score_window(duration))
        except ValueError as exc:     # a flight a failsafe ended before the window: no score, and why
            result["score"], result["score_error"] = None, str(exc)
    return result


def host_timing(stolen: float | None, sitl_report: dict | None, log_path: Path) -> dict:
    """How punctual the host let the flight be: the share of CPU its hypervisor stole while the programs ran
    (tools.flights.host_cpu; None where it cannot be read), and the p99 of sitl's and the outer loop's wake-up
    lateness [ms] (None for a program that left no record, or one that cannot be read: the flight's result
    stands without it)."""
    sitl_p99 = None
    if sitl_report is not None and "timing" in sitl_report:
        sitl_p99 = sitl_report["timing"]["lateness_us"]["p99"] / 1e3
    outer_p99 = None
    try:
        _, log = read_log(log_path)
    except (OSError, ValueError):
        log = np.empty((0, len(COL)))
    if len(log):
        outer_p99 = float(np.percentile(log[:, COL["lateness_us"]], 99)) / 1e3
    return {"stolen_share": stolen, "sitl_lateness_p99_ms": sitl_p99, "outer_lateness_p99_ms": outer_p99}


def describe_host(host: dict) -> str:
    """One line for a flight's host timing (host_timing)."""
    def ms(v):
        return "n/a" if v is None else f"{v:.2f} ms"
    return (f"host: {percent(host['stolen_share'], ' ')} of the CPU stolen by the hypervisor; loop lateness p99 "
            f"sitl {ms(host['sitl_lateness_p99_ms'])}, outer loop {ms(host['outer_lateness_p99_ms'])}")


def plan_zero_realtime(log: np.ndarray) -> float:
    """When the outer loop's plan started, on its realtime clock [s] (its log's first record, less its plan time)."""
    return float(log[0, COL["realtime"]] - log[0, COL["t_plan"]])


def plan_zero_sim_s(sitl_report: dict, log: np.ndarray) -> float:
    """When the outer loop's plan started, on sitl's simulation clock [s]: the batch flight's preflight_s for
    this flight. Its seeded gusts and sensor noise run from sitl's boot, so a batch flight whose plan starts
    elsewhere flies them against other moments of the trajectory (real time: the outer loop's start-up)."""
    clock = sitl_report["clock"]
    return float((plan_zero_realtime(log) - clock["sim_zero_realtime_ns"] / 1e9) * clock["speed"])


def events_alignment(sitl_report: dict, scenario: str) -> dict:
    """sitl's account of its scenario events, and a warning when the scenario has events on the trajectory's
    clock that sitl could not time (it never heard the outer loop's plan: bridge.plan_epoch)."""
    from sitl.scenario import load_scenario

    ev = dict(sitl_report.get("events") or {})
    v = load_scenario(scenario).values
    has_events = v["payload"]["added_mass_kg"] != 0.0 or v["impulse"]["duration_s"] > 0.0
    if has_events and ev.get("clock") == "trajectory" and ev.get("zero_sim_s") is None:
        ev["warning"] = ("the scenario's events are timed from the trajectory's zero, which sitl never received: "
                         "they did not happen in this flight")
    return ev


def stop_process(p: subprocess.Popen, timeout_s: float = 15.0) -> None:
    """SIGTERM by PID, then SIGKILL if it has not gone in timeout_s."""
    p.terminate()
    try:
        p.wait(timeout_s)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()


LAYOUTS = ("direct", "hardware")
HARDWARE_PROGRAMS = ("mocap_bridge", "vision_forwarder", "telemetry_bridge")


def _start_hardware_layout(started: Started, out: Path, natnet_port: int, vehicle_url: str, sitl_endpoint: str):
    """Start the lab's programs around sitl (see fly_live); return the outer loop's pose flags."""
    bridge_endpoint = f"tcp/127.0.0.1:{free_port()}"
    commands = {
        "mocap_bridge": ["bridge.lab.mocap_bridge", "--natnet", f"127.0.0.1:{natnet_port}", "--rigid-body", "qball2",
                         "--axes", "y-up", "--zenoh-listen", bridge_endpoint],
        "vision_forwarder": ["bridge.lab.vision_forwarder", "--mavlink", vehicle_url, "--rate-hz", "30",
                             "--zenoh-connect", bridge_endpoint],
        "telemetry_bridge": ["bridge.lab.telemetry_bridge", "--mavlink", vehicle_url, "--zenoh-connect", sitl_endpoint],
    }
    for name, cmd in commands.items():
        with open(out / f"{name}.log", "w") as log:   # the child keeps its own copy of the descriptor
            p = started.start([sys.executable, "-m", *cmd, "--report", str(out / f"{name}.json")],
                              stdout=subprocess.PIPE, stderr=log, text=True)
        first = p.stdout.readline()
        if not first:
            raise RuntimeError(f"{name} did not start: {(out / f'{name}.log').read_text()}")
    return ("--zenoh-connect", bridge_endpoint)


def _wait_port(port: int, proc: subprocess.Popen, timeout: float = 60.0) -> None:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if proc.poll() is not None:
            raise RuntimeError(f"sitl exited with {proc.returncode}")
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                return
        except OSError:
            time.sleep(0.1)
    raise RuntimeError(f"sitl did not open port {port}")


def figure(result: dict, twin_log: np.ndarray, trajectory: str, duration: float, out: Path, title: str) -> Path:
    """The live flight (sitl's truth) over its batch twin and the reference: the path, x, y, height and yaw
    from the plan's start (take-off, settle, the trajectory, hold, landing), and the errors over the
    trajectory's time; the scored window shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from tools.flights.batch_flight import COL as BCOL, PREFLIGHT_S

    _, log = read_log(result["log"])
    truth = result["truth"]
    tp = truth[:, 0] - plan_zero_realtime(log)                               # live: plan time
    tt = np.interp(truth[:, 0], log[:, COL["realtime"]], log[:, COL["t_traj"]])   # live: trajectory time
    track = log[:, COL["t_traj"]] >= 0
    traj_zero = float(np.median(log[track, COL["t_plan"]] - log[track, COL["t_traj"]])) if track.any() else 0.0
    bp = twin_log[:, BCOL["t_sim"]] - result.get("plan_zero_sim_s", PREFLIGHT_S)   # twin: plan time
    bt = twin_log[:, BCOL["t"]]
    ref = by_name(trajectory)
    w0, w1 = score_window(duration)
    flying, twin_flying = (tt >= 0) & (tt <= duration), (bt >= 0) & (bt <= duration)
    d = np.array([ref.sample(t) for t in np.linspace(0, duration, 1000)])
    live_style = dict(color="C0", lw=2.0, alpha=0.7, label="live (sitl's truth)")
    twin_style = dict(color="C1", lw=1.0, ls="--", label="batch twin")
    ref_style = dict(color="k", lw=0.8, ls=":", label="reference")

    fig = plt.figure(figsize=(13, 9.5), layout="constrained")
    grid = fig.add_gridspec(3, 3, height_ratios=(1, 1, 1.1))
    ax = fig.add_subplot(grid[0:2, 0])
    ax.plot(d[:, 0], d[:, 1], **ref_style)
    ax.plot(truth[flying, 1], truth[flying, 2], **live_style)
    ax.plot(twin_log[twin_flying, BCOL["x"]], twin_log[twin_flying, BCOL["y"]], **twin_style)
    ax.set(xlabel="x [m]", ylabel="y [m]", title=f"path, trajectory time 0-{duration:g} s", aspect="equal")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.1), ncols=2, fontsize=10)
    ts = np.linspace(-1.0, tp.max(), 3000)
    refs = np.array([ref.sample(min(t - traj_zero, duration)) if t >= traj_zero else np.full(12, np.nan)
                     for t in ts])   # the trajectory's reference from its time 0 (the take-off has its own)
    for spec, key, i, label in ((grid[0, 1], "x", 1, "x [m]"), (grid[0, 2], "y", 2, "y [m]"),
                                (grid[1, 1], "z", 3, "height z [m]"), (grid[1, 2], "psi", 4, "yaw psi [deg]")):
        a = fig.add_subplot(spec)
        scale = math.degrees(1.0) if key == "psi" else 1.0
        a.plot(ts, refs[:, i - 1] * scale, **ref_style)
        a.plot(tp, truth[:, i] * scale, **live_style)
        a.plot(bp, twin_log[:, BCOL[key]] * scale, **twin_style)
        a.axvspan(traj_zero + w0, traj_zero + w1, color="0.9", zorder=0)
        a.axvline(traj_zero, color="0.6", lw=0.8, zorder=0)
        a.set(xlabel="plan time [s] (grey line: trajectory time 0)", ylabel=label,
              xlim=(-1.0, ts[-1]))   # from the plan's start: before it the vehicle sat while the programs started
    a = fig.add_subplot(grid[2, :])
    live_ref = np.array([ref.sample(t) for t in tt[flying]])
    for i, axis in enumerate(("x", "y", "z")):
        a.plot(tt[flying], truth[flying, 1 + i] - live_ref[:, i], color=f"C{i + 2}", lw=2.0, alpha=0.6,
               label=f"{axis}~ live")
        a.plot(bt[twin_flying], twin_log[twin_flying, BCOL[axis]] - twin_log[twin_flying, BCOL[f"{axis}_d"]],
               color=f"C{i + 2}", lw=0.9, ls="--", label=f"{axis}~ batch twin")
    a.axvspan(w0, w1, color="0.9", zorder=0, label=f"scored window {w0:g}-{w1:g} s")
    a.set(xlabel="trajectory time [s]", ylabel="error [m]", title="tracking errors, truth minus reference")
    a.legend(loc="upper right", ncols=4, fontsize=9)
    fig.suptitle(title, fontsize=13)
    path = out / f"live_{run_label('x', trajectory)[2:]}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 epilog="exit codes: 0 scored; 1 flown but not scored (the reason in one line); "
                                        "2 refused before flying; otherwise the outer loop's (outer-loop --help)")
    ap.add_argument("--scheme", default="grnn", choices=SCHEMES)
    ap.add_argument("--gains")
    ap.add_argument("--trajectory", default="lemniscate")
    ap.add_argument("--scenario", default="lab")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=cli.number(0.1, 3600.0), default=35.0,
                    help="seconds of trajectory (scored over 10-35 s of it; under 15 s, over its last two thirds)")
    ap.add_argument("--impairment", help="an impairment file (bridge/impairments), applied whole: pose link, "
                    "command and telemetry links, loop jitter and CPU load")
    ap.add_argument("--layout", choices=LAYOUTS, default="direct",
                    help="hardware: sitl as the autopilot with a NatNet mocap server, and the lab's bridges")
    ap.add_argument("--out", default="results/live",
                    help="where each run's folder goes (<out>/<date>-<time>-<scheme>-<trajectory>/: the tlog, the "
                         "outer loop's log and its MCAP, the reports, the figure)")
    ap.add_argument("--gcs", metavar="URL", type=cli.mavlink_url, action="append", default=[],
                    help="one more MAVLink link of sitl's for a ground station (udpout:127.0.0.1:14550 for "
                         "MAVProxy's or QGroundControl's default), repeatable")
    ap.add_argument("--foxglove", metavar="PORT", type=cli.integer(0, 65535),
                    help="serve the flight live to Foxglove on ws://127.0.0.1:PORT (outer-loop --foxglove)")
    args = ap.parse_args(argv)
    from sitl.scenario import load_scenario
    from sitl.vehicle_profile import load_profile

    gains = args.gains or default_gains(load_profile(QBALL_PROFILE), args.scheme)
    try:   # the files, and the trajectory within the vehicle's limits (outer-loop would refuse it too, after
        # connecting): said before anything starts
        trajectory, scenario = by_name(args.trajectory), load_scenario(args.scenario)
        check_feasible(trajectory, load_profile("qball2").values["limits"], args.duration)
    except (ValueError, OSError) as e:
        print(f"live-experiment: {e}", file=sys.stderr)
        return 2
    label = run_label(args.scheme, args.trajectory)
    out = run_folder(Path(args.out), label)
    print(f"live flight: {args.scheme.upper()}:{gains} on {trajectory.name}, scenario {scenario.name}, "
          f"seed {args.seed} (take-off, settle, {args.duration:g} s of trajectory, landing); run folder {out}",
          flush=True)
    with FlightProgress(out / f"outer-{label}.qblog", args.duration):
        r = fly_live(args.scheme, args.trajectory, args.scenario, args.seed, out, args.gains, args.duration,
                     impairment=args.impairment, layout=args.layout,
                     extra_outer=() if args.foxglove is None else ("--foxglove", str(args.foxglove)),
                     extra_sitl=("--tlog", str(out / "sitl.tlog"),
                                 *(a for url in args.gcs for a in ("--mavlink", url))))
    print(r["stdout"].strip())
    keep_viewable(Path(r["log"]))
    if r.get("truth") is not None and len(r["truth"]):   # sitl's truth as recorded from Zenoh: the scored poses
        np.savetxt(out / "truth.csv", r["truth"], delimiter=",", fmt="%.17g",
                   header="realtime_s,x_m,y_m,z_m,psi_rad (sitl's true pose, world frame W, z up)", comments="")
    if "warning" in r.get("events", {}):
        print(f"live-experiment: WARNING: {r['events']['warning']}", file=sys.stderr)
    if r["returncode"] != 0:
        print(r["stderr"].strip(), file=sys.stderr)
        return r["returncode"]
    live = r.get("score")
    if live is None:   # flown and landed, but nothing to score (exit 1): say why in one line
        print(f"live-experiment: no score: {r.get('score_error', 'the flight left no log')}; logs: {r['log']}",
              file=sys.stderr)
        return 1
    # the batch flight of this one: its plan starts when the live one's did on sitl's clock
    twin = batch_twin(gains, args.trajectory, args.scenario, args.seed, args.impairment,
                      duration=args.duration, preflight_s=r.get("plan_zero_sim_s"))
    batch = twin_score(twin, args.duration)
    w0, w1 = score_window(args.duration)
    print(f"\nExperiment {trajectory.name} - scenario {scenario.name} - seed {args.seed} - RMS over {w0:g}-{w1:g} s"
          + (f" (on sitl's clock t_sim: the plan began at {r['plan_zero_sim_s']:.2f} s"
             + (f", the trajectory at {r['events']['zero_sim_s']:.2f} s"
                if (r.get("events") or {}).get("zero_sim_s") is not None else "")
             + ", live and batch)" if "plan_zero_sim_s" in r else ""))
    print(f"{'':12}{'live':>12}{'batch':>12}{'live/batch':>12}")
    for key, name in (("x", "x~ [m]"), ("y", "y~ [m]"), ("z", "z~ [m]"), ("psi_deg", "psi~ [deg]"),
                      ("pos", "pos~ [m]")):
        print(f"{name:12}{live[key]:12.4f}{batch[key]:12.4f}{live[key] / batch[key]:12.2f}")
    path = figure(r, twin.log, args.trajectory, args.duration, out,
                  f"{args.scheme.upper()} ({gains}) on the {trajectory.name}, scenario {scenario.name}, seed {args.seed}")
    print(describe_host(r["host"]))
    print(f"\nrun folder {out}: the figure {path.name}, the outer loop's log {Path(r['log']).name} and its "
          f"MCAP (Foxglove: File > Open local file), sitl's tlog sitl.tlog (flight-log converts both), sitl's "
          f"truth truth.csv")
    return 0


def run_folder(base: Path, label: str) -> Path:
    """A new folder for one run, <base>/<local date>-<time>-<label> (a second run in the same second gets -2...)."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    for n in range(1, 1000):
        path = base / (f"{stamp}-{label}" + (f"-{n}" if n > 1 else ""))
        try:
            path.mkdir(parents=True)
            return path
        except FileExistsError:
            continue
    raise RuntimeError(f"{base}: no free run folder name for {stamp}-{label}")


def keep_viewable(log_path: Path) -> None:
    """The flight log's Foxglove MCAP beside it; a log that cannot be converted is said, never fatal (the
    flight and its table stand without it)."""
    from tools.flight_export import export_mcap

    if not log_path.exists():
        return
    try:
        export_mcap(log_path, log_path.with_suffix(".mcap"))
    except (OSError, ValueError, KeyError) as e:
        print(f"live-experiment: no MCAP of {log_path}: {e}", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
