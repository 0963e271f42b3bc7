"""A live flight's faults and hostile input: the vehicle's or the outer loop's death, garbage on the pose key,
another client's mode switch, disarm or parameter change. Most in lockstep (tools.flights.lockstep); the real-time
smoke test kills a real outer-loop process beside a real sitl over TCP and Zenoh."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from bridge.keys import VehicleKeys
from outer_loop.flight_log import COL, FAILSAFES, PHASES, read_log
from tests.sitl_harness import ROOT, free_port, mavutil, sitl
from tools.flights.live_experiment import batch_score, fly_live
from tools.flights.lockstep import LockstepFlight


def _outer(tmp_path, v, *extra, report=None):
    log = tmp_path / "outer.qblog"
    cmd = [sys.executable, "-m", "outer_loop.main", "--scheme", "ecpd", "--trajectory", "hover",
           "--mavlink", v.url, "--zenoh-connect", v.zenoh_endpoint, "--log", str(log), *extra]
    if report:
        cmd += ["--report", str(report)]
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True), log


def _wait_phase(proc, log, phase: str, timeout: float = 120.0) -> None:
    """Until the outer loop's log shows `phase`; a generous deadline (a busy machine starts and climbs slowly:
    40 s was once too short beside bridge.lab.cpu_load), and an outer loop that ended first is named at once."""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if log.exists() and log.stat().st_size > 1000:
            _, rows = read_log(log)
            if len(rows) and PHASES[int(rows[-1, COL["phase"]])] == phase:
                return
        if proc.poll() is not None:
            raise AssertionError(f"outer-loop ended ({proc.returncode}) before {phase}:\n{proc.stderr.read()}")
        time.sleep(0.1)
    raise AssertionError(f"outer-loop never reached {phase} in {timeout:g} s")


def _lockstep(tmp_path, *outer):
    """A hover flown by ECPD in lockstep (not yet started: the caller arranges what happens during it)."""
    report = tmp_path / "outer.json"
    flight = LockstepFlight(("--warmup", "0.5"), ("--scheme", "ecpd", "--trajectory", "hover", "--log",
                                                  str(tmp_path / "outer.qblog"), "--report", str(report), *outer))
    return flight, report


def test_killing_sitl_mid_flight_is_noticed_at_once(tmp_path):
    """The vehicle's link closes mid-flight: exit 3 at the next cycle (the close, not the 3 s heartbeat
    time-out), the log intact."""
    flight, _ = _lockstep(tmp_path, "--duration", "30")
    killed = []
    flight.when(lambda: flight.phase() == "track", lambda: (flight.kill_sitl(), killed.append(flight.clock.monotonic())))
    r = flight.fly()
    noticed = flight.clock.monotonic() - killed[0]
    assert r["returncode"] == 3 and "vehicle lost" in r["stderr"] and "closed" in r["stderr"], r["stderr"]
    assert noticed < 0.05, noticed
    _, rows = read_log(r["log"])
    assert len(rows) > 1000 and np.isfinite(rows).all()
    assert PHASES[int(rows[-1, COL["phase"]])] == "track"


def test_killing_outer_loop_leaves_sitl_level_and_holding(tmp_path):
    with sitl(tmp_path, "--warmup", "0.5") as v:
        watch = v.connect(source_system=250)
        watch.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                    mavutil.mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20000, 0, 0, 0, 0, 0)
        watch.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                    mavutil.mavlink.MAVLINK_MSG_ID_ATTITUDE, 20000, 0, 0, 0, 0, 0)
        proc, log = _outer(tmp_path, v, "--duration", "30")
        _wait_phase(proc, log, "track")
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        samples, texts = [], []
        t_end = time.monotonic() + 6.0
        while time.monotonic() < t_end:
            msg = watch.recv_match(blocking=True, timeout=0.5)
            if msg is None:
                continue
            if msg.get_type() == "STATUSTEXT":
                texts.append((time.monotonic(), msg.text))
            elif msg.get_type() == "LOCAL_POSITION_NED":
                samples.append((time.monotonic(), msg.z))
            elif msg.get_type() == "ATTITUDE":
                samples.append((time.monotonic(), None, msg.roll, msg.pitch))
        assert any("no setpoint" in t for _, t in texts), texts
        t_timeout = next(t for t, text in texts if "no setpoint" in text)
        late = [s for s in samples if s[0] > t_timeout + 1.0]
        atts = [s for s in late if s[1] is None]
        zs = [s[1] for s in late if s[1] is not None]
        assert atts and max(max(abs(s[2]), abs(s[3])) for s in atts) < np.radians(1.0)
        assert zs and np.ptp(zs) < 0.1 and -max(zs) > 0.5     # still flying, holding altitude
    _, rows = read_log(log)
    assert len(rows) > 500 and np.isfinite(rows).all()    # SIGKILL lost at most the cycle being written


def test_after_the_outer_loop_dies_mid_hover_the_vehicle_holds_within_a_tenth_of_a_metre(tmp_path):
    """GRNN hovering at 1 m under lab, killed where it stands (in lockstep): the last setpoint runs for
    GUID_TIMEOUT, then sitl's altitude hold takes over from that climb (bumpless). On a5dd7e6 the vehicle moved
    0.29 m in the 10 s after the kill (3 s of the last, noisy climb request; a hold that started from zero
    climb); bound 0.25 m in issue 27, 0.1 m here."""
    from tools.flights.lockstep import OuterLoopKilled

    flight = LockstepFlight(("--warmup", "0.5", "--scenario", "lab", "--seed", "1"),
                            ("--scheme", "grnn", "--trajectory", "hover", "--duration", "30", "--settle", "2",
                             "--log", str(tmp_path / "outer.qblog")))
    track, killed = [], []

    def kill_six_seconds_into_the_track():
        if flight.phase() == "track":
            track.append(flight.t_sim)
            if flight.t_sim - track[0] >= 6.0:
                killed.append(flight.t_sim)
                raise OuterLoopKilled()
        return True

    flight.every(0.002, kill_six_seconds_into_the_track)
    r = flight.fly()
    assert r["returncode"] is None and killed
    flight.advance(10.5)
    truth = np.array(sorted(flight.truth))
    t = truth[:, 0] - flight.sitl.realtime_of(killed[0])
    z0 = truth[np.argmin(np.abs(t)), 3]
    after = (t > 0.0) & (t < 10.0)
    assert after.sum() > 500 and z0 > 0.9
    assert np.max(np.abs(truth[after, 3] - z0)) < 0.1, np.max(np.abs(truth[after, 3] - z0))
    assert flight.sitl.sim.autopilot.timed_out and flight.sitl.sim.autopilot.armed


def test_a_terminated_live_experiment_stops_every_process_it_started(tmp_path):
    """SIGTERM to a program flying live (kill PID) stops the sitl and the outer loop it started: a
    signal's default action would leave them flying and holding their ports."""
    script = ("import json, sys; from pathlib import Path; from tools.flights.live_experiment import fly_live; "
              "fly_live('ecpd', 'hover', 'lab', 0, Path(sys.argv[1]), duration=60, "
              "on_start=lambda info: print(json.dumps(info['pids']), flush=True))")
    p = subprocess.Popen([sys.executable, "-c", script, str(tmp_path)], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        pids = json.loads(p.stdout.readline())
        assert set(pids) == {"sitl"}
        outer = []
        for _ in range(400):   # until the outer loop runs: the last process it starts
            outer = [c for c in _children(p.pid) if c not in pids.values()]
            if outer:
                break
            time.sleep(0.05)
        assert outer, "the outer loop never started"
        p.send_signal(signal.SIGTERM)
        assert p.wait(timeout=60) == 128 + signal.SIGTERM
    finally:
        if p.poll() is None:
            p.kill()
    for pid in [*pids.values(), *outer]:
        assert not _alive(pid), (pid, pids, outer)


def test_a_sigterm_while_a_process_starts_waits_until_it_is_listed():
    """The signal lands inside Popen (here on purpose): the child is listed first, then the run unwinds and
    stops it; raised inside Popen, it would have been nobody's to stop."""
    script = """if True:
        import os, signal, subprocess, sys
        from tools.flights.live_experiment import Started
        real = subprocess.Popen
        def popen(*args, **kwargs):
            proc = real(*args, **kwargs)
            os.kill(os.getpid(), signal.SIGTERM)   # handled before Popen returns
            return proc
        subprocess.Popen = popen
        started = Started()
        try:
            with started.stopping_on_sigterm():
                started.start([sys.executable, "-c", "import time; time.sleep(60)"], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
                print("not stopped", flush=True)
        finally:
            print(" ".join(str(p.pid) for p in started.procs), flush=True)
            started.stop_all()
    """
    p = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert p.returncode == 128 + signal.SIGTERM, p.stderr
    (line,) = p.stdout.split("\n")[:-1]
    (child,) = [int(pid) for pid in line.split()]
    assert not _alive(child)


def _children(pid: int) -> list[int]:
    kids = []
    for task in os.listdir(f"/proc/{pid}/task"):
        with open(f"/proc/{pid}/task/{task}/children") as f:
            kids += [int(c) for c in f.read().split()]
    return kids


def _alive(pid: int) -> bool:
    """Still running (a zombie its parent has not reaped yet counts as gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_malformed_pose_payloads_are_counted_and_the_flight_goes_on(tmp_path):
    """Random bytes on the pose key at 50 Hz from take-off to landing: every one refused and counted, the
    flight as planned."""
    flight, report = _lockstep(tmp_path, "--duration", "3", "--settle", "0.5")
    pub = flight.session().declare_publisher(flight.keys.mocap_pose)
    rng = np.random.default_rng(0)
    sent = [0]

    def garbage():
        if flight.phase() in ("takeoff", "settle", "track", "hold", "land"):
            pub.put(rng.integers(0, 256, int(rng.integers(0, 120)), dtype=np.uint8).tobytes())
            sent[0] += 1
        return flight.phase() != "done"
    flight.every(0.02, garbage)
    r = flight.fly()
    assert r["returncode"] == 0, r["stderr"]
    rep = json.loads(report.read_text())
    assert sent[0] > 100 and rep["poses"]["rejected_total"] == sent[0], (sent, rep["poses"])
    assert rep["failsafe_events"] == {"planned_land": 1}


@pytest.mark.slow   # the stress tests (tests/test_live_stress.py) fly every profile; this one is their ancestor
def test_a_flight_through_the_poor_wifi_pose_path_under_cpu_load_stays_bounded(tmp_path):
    """Poses through the impairment bridge (poor_wifi), two busy workers beside: the flight completes,
    every logged value is finite, every failsafe taken is in the report."""
    report = tmp_path / "outer.json"
    record = tmp_path / "applied.jsonl"
    own = f"tcp/127.0.0.1:{free_port()}"   # the bridge listens; the outer loop hears only the impaired poses
    with sitl(tmp_path, "--warmup", "0.5") as v:
        bridge = subprocess.Popen([sys.executable, "-m", "bridge.lab.impairment_bridge", "--impairment", "poor_wifi",
                                   "--pose-in", VehicleKeys().mocap_pose, "--pose-out", "impaired/qball2_0/mocap/pose",
                                   "--record", str(record), "--zenoh-connect", v.zenoh_endpoint,
                                   "--zenoh-listen", own],
                                  cwd=ROOT, stdout=subprocess.PIPE, text=True)
        load = subprocess.Popen([sys.executable, "-m", "bridge.lab.cpu_load", "--impairment", "loaded_cpu",
                                 "--seconds", "120"], cwd=ROOT, stdout=subprocess.PIPE, text=True)
        try:
            assert bridge.stdout.readline().startswith("impairment-bridge:")
            proc, log = _outer(tmp_path, v, "--duration", "10", "--settle", "2", "--zenoh-connect", own,
                               "--pose-key", "impaired/qball2_0/mocap/pose", report=report)
            code = proc.wait(120)
        finally:
            for p in (bridge, load):
                p.send_signal(signal.SIGTERM)
                p.wait(20)
    assert code == 0, proc.stderr.read()
    _, rows = read_log(log)
    assert np.isfinite(rows).all() and len(rows) > 5000
    rep = json.loads(report.read_text())
    assert "planned_land" in rep["failsafe_events"]
    applied = [json.loads(line) for line in record.read_text().splitlines()]
    assert len(applied) > 300 and 0.02 < np.mean([e["lost"] for e in applied]) < 0.12


@pytest.mark.slow
@pytest.mark.parametrize("impairment", ["clean_lab", "pose_moderate", "pose_edge"])
def test_live_flight_through_the_impaired_pose_path_matches_batch(tmp_path, impairment):
    """Batch maps stand for live flights: three points of the pose-link map, flown live (about 50 s each;
    run by hand with -m slow)."""
    r = fly_live("grnn", "lemniscate", "lab", 0, tmp_path, impairment=impairment)
    assert r["returncode"] == 0, r["stderr"]
    batch = batch_score("grnn_stable", "lemniscate", "lab", 0, impairment, preflight_s=r["plan_zero_sim_s"])
    assert r["score"]["pos"] == pytest.approx(batch["pos"], rel=0.25)


def _interfere_in_track(tmp_path, act):
    """A hover flown by outer-loop; once it tracks, act(another client of the vehicle); then (exit code, stderr,
    report, log rows)."""
    flight, report = _lockstep(tmp_path, "--duration", "20", "--settle", "0.5")
    other = flight.client(source_system=201)
    flight.when(lambda: flight.phase() == "track", lambda: act(other))
    r = flight.fly()
    _, rows = read_log(r["log"])
    return r["returncode"], r["stderr"], json.loads(report.read_text()), rows


def test_a_mode_switch_by_someone_else_stops_the_outer_loop(tmp_path):
    """The safety pilot's switch (here a second client setting STABILIZE) mid-flight: outer-loop stops
    commanding and exits 5 with the reason; the event is in its report and its log."""
    code, err, rep, rows = _interfere_in_track(tmp_path, lambda pilot: pilot.mav.command_long_send(
        1, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0, mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0,   # STABILIZE
        0, 0, 0, 0, 0))
    assert code == 5 and "left GUIDED_NOGPS" in err, err
    assert rep["failsafe_events"].get("mode_changed") == 1
    assert PHASES[int(rows[-1, COL["phase"]])] == "track" and np.isfinite(rows).all()
    assert FAILSAFES[int(rows[-1, COL["failsafe"]])] == "mode_changed"


@pytest.mark.parametrize("change, code, failsafe", [("disarm", 6, "disarmed"), ("wpnav_speed_up", 7, "param_changed"),
                                                    ("guid_timeout", 7, "param_changed"),
                                                    pytest.param("land_speed", 7, "param_changed",
                                                                 marks=pytest.mark.slow),
                                                    pytest.param("guid_options", 7, "param_changed",
                                                                 marks=pytest.mark.slow)])
def test_a_disarm_or_a_parameter_change_by_someone_else_is_noticed(tmp_path, change, code, failsafe):
    """Another client force-disarms the vehicle, or changes a parameter the command encoding was built on:
    the outer loop notices at once. A disarm: it stops commanding, exit 6. A changed scale is never flown:
    it lands the vehicle, exit 7 (today it flew on, failsafe none)."""
    def act(other):
        if change == "disarm":
            other.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0)
        else:
            # (GUID_TIMEOUT 5 and LAND_SPEED 200 went unremarked on a5dd7e6: the failsafes' parameters are watched too)
            name, value = {"guid_options": (b"GUID_OPTIONS", 8), "wpnav_speed_up": (b"WPNAV_SPEED_UP", 100),
                           "guid_timeout": (b"GUID_TIMEOUT", 5), "land_speed": (b"LAND_SPEED", 200)}[change]
            other.mav.param_set_send(1, 1, name, value, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
    rc, err, rep, rows = _interfere_in_track(tmp_path, act)
    assert rc == code, err
    assert rep["failsafe_events"].get(failsafe) == 1 and rep["exit_code"] == code
    fs = [FAILSAFES[int(f)] for f in rows[:, COL["failsafe"]]]
    assert failsafe in fs and np.isfinite(rows).all()
    if change != "disarm":   # landed: the last rows are the landing, and the vehicle disarmed itself
        assert PHASES[int(rows[-1, COL["phase"]])] == "done"
