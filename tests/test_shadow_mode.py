"""`outer-loop --shadow`: the whole pipeline on the real poses, every command it would send logged, none sent.

A normal flight is flown and its poses recorded (bridge.lab.pose_replay); the recording is then replayed, shifted
to now, into a shadow run lined up with it (--plan-start-realtime) against a fresh, disarmed sitl whose
MAVLink traffic is recorded (--tlog). On the wire only HEARTBEAT and parameter reads leave the shadow run
(flown in lockstep); its logged commands are the normal run's (the replay comparison flies twice in real
time, ~45 s: run by hand with pytest -m slow)."""
from __future__ import annotations

import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from bridge.identities import SYSTEM_IDS
from bridge.keys import VehicleKeys
from bridge.zenoh_session import ZenohFlags, open_session
from outer_loop.flight_log import COL, PHASES, read_log
from tests.sitl_harness import ROOT, free_port, mavutil, sitl
from tools.flights.lockstep import LockstepFlight
from bridge.lab.pose_replay import Recorder, replay

ALLOWED = {"HEARTBEAT", "PARAM_REQUEST_READ"}
OUTER = (SYSTEM_IDS["outer-loop"], mavutil.mavlink.MAV_COMP_ID_ONBOARD_COMPUTER)


def _outer(v, log, *extra, endpoint=None, duration="8"):
    return subprocess.run([sys.executable, "-m", "outer_loop.main", "--scheme", "grnn", "--trajectory", "lemniscate",
                           "--duration", duration, "--settle", "1", "--mavlink", v.url,
                           "--zenoh-connect", endpoint or v.zenoh_endpoint, "--log", str(log), *extra],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)


def _sent_by_outer_loop(tlog) -> set[str]:
    os.environ.setdefault("MAVLINK20", "1")
    m = mavutil.mavlink_connection(str(tlog))
    kinds = set()
    while (msg := m.recv_match()) is not None:
        if (msg.get_srcSystem(), msg.get_srcComponent()) == OUTER:
            kinds.add(msg.get_type())
    return kinds


def test_on_the_wire_a_shadow_run_sends_only_heartbeats_and_parameter_reads(tmp_path):
    """In lockstep (tools.flights.lockstep: the same frames over a socketpair, sitl's --tlog recording them)."""
    tlog, log = tmp_path / "shadow.tlog", tmp_path / "shadow.qblog"
    flight = LockstepFlight(("--warmup", "0.5", "--tlog", str(tlog)),
                            ("--scheme", "grnn", "--trajectory", "lemniscate", "--duration", "2", "--settle", "1",
                             "--log", str(log), "--shadow", "--takeoff-timeout-s", "3"))
    shadow = flight.fly()
    ap = flight.sitl.sim.autopilot
    armed, mode = ap.armed, ap.mode_name
    flight.stop_sitl()
    assert shadow["returncode"] == 0, shadow["stderr"]
    assert not armed and mode == "STABILIZE"
    sent = _sent_by_outer_loop(tlog)
    assert "HEARTBEAT" in sent and sent <= ALLOWED, sent
    meta, rows = read_log(log)
    # the vehicle stays on the floor: the take-off asks for its plain climb, computed and logged, never sent,
    # and lands when the take-off times out
    assert meta["shadow"] is True and {PHASES.index("takeoff"), PHASES.index("land")} <= set(
        rows[:, COL["phase"]].astype(int))
    assert np.any(rows[:, COL["kind"]] == -3) and np.isfinite(rows).all()


@pytest.mark.slow
def test_shadow_run_sends_no_command_and_logs_the_normal_runs_commands(tmp_path):
    normal_log, shadow_log = tmp_path / "normal.qblog", tmp_path / "shadow.qblog"
    with sitl(tmp_path, "--warmup", "0.5", scenario="lab") as v:
        session = open_session(ZenohFlags(listen=(), connect=(v.zenoh_endpoint,)))
        rec = Recorder(session, VehicleKeys().mocap_pose)
        normal = _outer(v, normal_log)
        entries = rec.close()
        session.close()
    assert normal.returncode == 0, normal.stderr

    _, nrows = read_log(normal_log)
    plan_start = float(np.median(nrows[:, COL["realtime"]] - nrows[:, COL["t_plan"]]))
    # the recorded run's plan started from its reference at t = 0 (where its first poses put the vehicle)
    start_pose = ",".join(f"{nrows[0, COL[c]]:.9f}" for c in ("x_d", "y_d", "z_d", "psi_d"))
    tlog = tmp_path / "shadow.tlog"
    own = f"tcp/127.0.0.1:{free_port()}"
    with sitl(tmp_path, "--warmup", "0.5", "--no-zenoh-poses", "--tlog", str(tlog)) as v:
        pub_session = open_session(ZenohFlags(listen=(own,), connect=()))
        publisher = pub_session.declare_publisher(VehicleKeys().mocap_pose)
        shift = time.time() + 1.5 - entries[0][0] / 1e9
        stop = threading.Event()
        player = threading.Thread(target=replay, args=(publisher, entries, shift, stop), daemon=True)
        player.start()
        shadow = _outer(v, shadow_log, "--shadow", "--plan-start-realtime", f"{plan_start + shift:.6f}",
                        "--plan-start-pose", start_pose, endpoint=own)
        stop.set()
        player.join(5)
        pub_session.close()
        hb = v.connect(source_system=250).recv_match(type="HEARTBEAT", blocking=True, timeout=3)
    assert shadow.returncode == 0, shadow.stderr
    assert "SHADOW" in shadow.stdout
    assert not hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED      # never armed

    sent = _sent_by_outer_loop(tlog)
    assert "HEARTBEAT" in sent and sent <= ALLOWED, sent

    meta, srows = read_log(shadow_log)
    assert meta["shadow"] is True
    track = PHASES.index("track")
    n_track = nrows[nrows[:, COL["phase"]] == track]
    s_track = srows[srows[:, COL["phase"]] == track]
    assert len(s_track) > 0.9 * len(n_track) > 3000
    # each shadow cycle against the normal cycle nearest in plan time
    k = np.clip(np.searchsorted(n_track[:, COL["t_plan"]], s_track[:, COL["t_plan"]]), 0, len(n_track) - 1)
    cmd = [COL[c] for c in ("c0", "c1", "c2", "c3")]
    diff = np.abs(s_track[:, cmd] - n_track[k][:, cmd])
    scale = np.abs(n_track[:, cmd]).max(axis=0)
    assert (s_track[:, COL["kind"]] == n_track[k][:, COL["kind"]]).mean() > 0.99
    # The same law on the same poses. A replayed pose arrives a little later than the original (one more
    # hop), so in some cycles the shadow run has not yet got the pose the normal run had: there the
    # commands differ by one pose's worth. Wherever both cycles had the same newest pose, they agree.
    same = s_track[:, COL["pose_seq"]] == n_track[k][:, COL["pose_seq"]]
    assert same.mean() > 0.8
    assert np.all(diff[same].max(axis=0) < 0.02 * scale), (diff[same].max(axis=0), scale)
