"""Real motion capture, emulated: `sitl --natnet` serves its mocap as an OptiTrack NatNet server, the `natnet`
client library reads it, and `mocap-bridge` puts the poses on Zenoh exactly as `sitl` publishes them itself.

sitl publishes its own poses on Zenoh as well (its vehicle key), the bridge on another vehicle key, so
each bridged pose is compared with the same frame (same sequence number) straight from sitl."""
from __future__ import annotations

import json
import math
import re
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from bridge import frames
from bridge import pose_codec as pc
from bridge.keys import VehicleKeys
from bridge.lab.mocap_stream import LOST, OK, STALE, BodyFrame, MocapConverter, StreamWatch
from bridge.zenoh_session import ZenohFlags, open_session
from tests.sitl_harness import ROOT, free_port, sitl

START = (1.0, -2.0, 0.0, 0.5)      # x, y, z, yaw in W: a pose the test knows


class Collector:
    """Every sample on some keys, with the time it arrived."""

    def __init__(self, endpoints: tuple[str, ...], keys: list[str]):
        self.got: dict[str, list] = {k: [] for k in keys}
        self.lock = threading.Lock()
        self.session = open_session(ZenohFlags(listen=(), connect=endpoints))
        self.subs = [self.session.declare_subscriber(k, lambda s, k=k: self._on(k, s)) for k in keys]

    def _on(self, key, sample):
        with self.lock:
            self.got[key].append((time.time_ns(), bytes(sample.payload.to_bytes())))

    def close(self):
        for s in self.subs:
            s.undeclare()
        self.session.close()


def _bridge(natnet_port: int, own_endpoint: str, axes: str, report, *extra):
    """The bridge, listening on its own endpoint (Zenoh peers do not route for each other: whoever wants
    its poses connects there, as the outer loop would)."""
    return subprocess.Popen([sys.executable, "-m", "bridge.lab.mocap_bridge", "--natnet", f"127.0.0.1:{natnet_port}",
                             "--rigid-body", "qball2", "--axes", axes, "--vehicle-id", "bridged",
                             "--zenoh-listen", own_endpoint, "--report", str(report), *extra],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _raw_natnet_frames(port: int, n: int = 5):
    """A few frames read with the library directly: what is on the wire, in the mocap system's axes."""
    import natnet

    got = []
    client = natnet.NatNetClient(server_ip_address="127.0.0.1", local_ip_address="127.0.0.1",
                                 command_port=port, use_multicast=False)
    client.on_data_frame_received_event.handlers.append(lambda f: got.append(f))
    with client:
        t_end = time.monotonic() + 5
        while len(got) < n and time.monotonic() < t_end:
            client.update_sync()
            time.sleep(0.01)
    return got


@pytest.mark.parametrize("axes", ["y-up", "z-up"])
def test_bridged_poses_match_sitls_own_frame_for_frame(tmp_path, axes):
    natnet_port = free_port()
    report = tmp_path / "bridge.json"
    start = ",".join(str(v) for v in START)
    with sitl(tmp_path, "--natnet", f"127.0.0.1:{natnet_port}", "--natnet-axes", axes, "--start", start,
              scenario="lab") as v:
        raw = _raw_natnet_frames(natnet_port)
        own = f"tcp/127.0.0.1:{free_port()}"
        bridge = _bridge(natnet_port, own, axes, report)
        try:
            assert bridge.stdout.readline().startswith("mocap-bridge: "), bridge.stderr.read()
            col = Collector((v.zenoh_endpoint, own), [VehicleKeys().mocap_pose, VehicleKeys("bridged").mocap_pose,
                                                      VehicleKeys("bridged").mocap_status])
            time.sleep(4.0)
        finally:
            bridge.send_signal(signal.SIGTERM)
            # communicate, not wait: it drains both pipes while the bridge shuts down (once, on a busy CI run,
            # the bridge outlived wait(20) with neither pipe read; a writer blocked on a full pipe is one way)
            _, err = bridge.communicate(timeout=30)
        col.close()
    assert bridge.returncode == 0, err

    # On the wire, the mocap system's convention: y-up streams the height as y, and W's y as -z.
    assert len(raw) >= 3
    rb = raw[-1].rigid_bodies[0]
    height_axis = 1 if axes == "y-up" else 2
    assert rb.pos[0] == pytest.approx(START[0], abs=0.01)
    assert rb.pos[height_axis] == pytest.approx(0.0, abs=0.05)
    assert (-rb.pos[2] if axes == "y-up" else rb.pos[1]) == pytest.approx(START[1], abs=0.01)

    direct = {p.seq: p for p in (pc.decode(b) for _, b in col.got[VehicleKeys().mocap_pose])}
    bridged = [(t, pc.decode(b)) for t, b in col.got[VehicleKeys("bridged").mocap_pose]]
    assert len(bridged) > 60                                   # ~30 Hz for several seconds
    seqs = [p.seq for _, p in bridged]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    common = [p for _, p in bridged if p.seq in direct]
    # Poses go dropped rather than queued when a link backs up (congestion control DROP): under a busy suite
    # the subscriber's copy of sitl's own stream once missed 15 of 134; the frames both sides have are the test
    assert len(common) >= 0.75 * len(bridged)
    for p in common:
        d = direct[p.seq]
        assert np.allclose(p.position, d.position, atol=1e-5)               # float32 on the wire
        assert abs(abs(float(np.dot(p.quaternion, d.quaternion))) - 1.0) < 1e-6
        assert p.frame == pc.FRAME_WORLD_FLU and p.flags & pc.FLAG_TRACKING_VALID and not p.is_truth
    # Capture time: the stream's stamps remove sitl's emulated 12 ms latency; what remains is the hop
    # from sitl's transmit stamp to the bridge's receipt (loopback and the library's thread), not removed,
    # as with a real server.
    residual = np.array([p.capture_time_s - direct[p.seq].capture_time_s for p in common])
    # Never before the true capture; how long the hop takes is the machine's load (tools.bench.bench_live measures
    # it): a median under 6 ms, asserted here once, was 27 ms beside bridge.lab.cpu_load.
    assert residual.min() >= 0.0
    psi = frames.euler_from_quat(common[-1].quaternion)[2]
    assert psi == pytest.approx(START[3], abs=0.02)
    rep = json.loads(report.read_text())
    assert rep["counts"]["converted"] >= len(bridged) and rep["clock_hz"] == pytest.approx(1e9, rel=1e-6)
    assert rep["bridge_latency_us"]["p99"] > 0
    states = [json.loads(b)["state"] for _, b in col.got[VehicleKeys("bridged").mocap_status]]
    assert OK in states


def _wait_for(predicate, timeout_s: float, what: str) -> None:
    t_end = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < t_end, f"waited {timeout_s:g} s for {what}"
        time.sleep(0.02)


def test_a_stopped_stream_stops_publication_and_the_status_says_so(tmp_path):
    """Judged by order, not by the clock: a busy machine delays everything (once the whole stream reached the
    subscriber 1.1 s after the server died, its backlog drained in one burst), but nothing it does may put a
    pose after the bridge has said the stream is lost."""
    natnet_port = free_port()
    report = tmp_path / "bridge.json"
    pose_key, status_key = VehicleKeys("bridged").mocap_pose, VehicleKeys("bridged").mocap_status
    with sitl(tmp_path, "--natnet", f"127.0.0.1:{natnet_port}", "--no-zenoh-poses") as v:
        own = f"tcp/127.0.0.1:{free_port()}"
        bridge = _bridge(natnet_port, own, "y-up", report, "--stale-s", "0.1", "--lost-s", "0.5")
        try:
            assert bridge.stdout.readline().startswith("mocap-bridge: ")
            col2 = Collector((own,), [pose_key, status_key])

            def states() -> list[str]:
                with col2.lock:
                    return [json.loads(b)["state"] for _, b in col2.got[status_key]]

            _wait_for(lambda: len(col2.got[pose_key]) > 20, 30, "the bridged stream")
            v.proc.send_signal(signal.SIGKILL)      # the mocap server dies mid-stream
            v.proc.wait(10)
            n_before = len(states())
            _wait_for(lambda: LOST in states()[n_before:], 30, "the bridge to say the stream is lost")
            time.sleep(1.0)                         # room for a bridge that went on publishing to show it
        finally:
            bridge.send_signal(signal.SIGTERM)
            out, err = bridge.communicate(timeout=20)
            col2.close()
    assert bridge.returncode == 0, err
    poses = [t for t, _ in col2.got[pose_key]]
    status = [(t, json.loads(b)["state"]) for t, b in col2.got[status_key]]
    # The last time the status went to lost: from then on it stays lost, and no pose arrives after it. (Poses
    # go at real-time priority, the status at the default one, so a pose published before a status is never
    # delivered after it.) A stall of the stream before its end may be reported lost too, and rightly.
    i_lost = max(i for i, (_, st) in enumerate(status) if st == LOST and (i == 0 or status[i - 1][1] != LOST))
    assert all(st == LOST for _, st in status[i_lost:])
    assert len(poses) > 20 and max(poses) < status[i_lost][0]
    # lost no earlier than --lost-s after the last frame, by the bridge's own clock, and stale before it
    ages = [float(m) for m in re.findall(r"stream lost \(last frame ([0-9.]+) s ago\)", out)]
    assert ages and ages[-1] >= 0.5, out
    assert "stream stale" in out
    assert json.loads(report.read_text())["state"] == LOST


def test_converter_stamps_orders_and_refuses():
    c = MocapConverter("z-up")
    hz = 10e6                                  # a Motive-like 10 MHz stamp clock
    def frame(k, tracked=True, pos=(1.0, 2.0, 3.0), lat_ticks=120_000):
        mid = int(1e9 + k * hz / 30)
        return BodyFrame(k, k / 30, mid, mid + lat_ticks, 7, pos, (0.0, 0.0, 0.0, 1.0), tracked)
    assert c.pose_of(frame(0), 100.0) is None and c.counts["clock_unknown"] == 1   # one frame: no rate yet
    p = c.pose_of(frame(1), 100.0)
    assert c.measured_hz == pytest.approx(hz) and p.seq == 1
    assert p.capture_time_s == pytest.approx(100.0 - 0.012)                       # 120 000 ticks at 10 MHz
    assert np.allclose(p.position, (1.0, 2.0, 3.0))
    assert c.pose_of(frame(1), 100.1) is None and c.counts["stale_order"] == 1     # never rewinds
    assert c.pose_of(frame(2, tracked=False), 100.1) is None and c.counts["untracked"] == 1
    assert c.pose_of(frame(3, pos=(math.nan, 0.0, 0.0)), 100.1) is None and c.counts["non_finite"] == 1
    assert c.pose_of(None, 100.1) is None and c.counts["body_missing"] == 1
    with pytest.raises(ValueError, match="mocap axes"):
        MocapConverter("x-up")
    w = StreamWatch(0.1, 0.5)
    assert w.state(0.0) == "waiting"
    w.frame(1.0)
    assert [w.state(t) for t in (1.05, 1.2, 1.6)] == [OK, STALE, LOST]


def test_a_stop_signal_sets_a_flag_that_takes_no_lock():
    """SIGTERM handled while the main thread waits on the flag, many times in a row: each ends the wait at once.
    threading.Event.set in the handler could wait forever for the lock the interrupted Event.wait holds (a
    mocap-bridge hung so after SIGTERM in CI); the flag takes none."""
    import os

    from bridge.realtime import StopFlag, stop_flag_on_signals

    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        for _ in range(50):
            stop = stop_flag_on_signals()
            killer = threading.Timer(0.002, os.kill, (os.getpid(), signal.SIGTERM))
            killer.start()
            t0 = time.monotonic()
            assert stop.wait(5.0) and time.monotonic() - t0 < 1.0
            killer.join()
        flag = StopFlag()
        assert not flag.wait(0.01) and not flag.is_set()
        flag.set()
        assert flag.wait(None)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
