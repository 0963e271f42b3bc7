"""The live MAVLink impairment: over 4000 frames per link (telemetry over TCP, commands over UDP), what the
proxy applied matches the request (its draws are seeded: the same frames get the same decisions)."""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import numpy as np

from bridge.impairment import load_impairment
from tests.sitl_harness import ROOT, free_port, mavutil, set_interval, sitl

FRAMES = 4000
STREAMS = ("ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "VFR_HUD", "GLOBAL_POSITION_INT")


def impaired_link_file(tmp_path, link: str, following: str):
    """clean_lab with 20 ms +- 5 ms (normal) and 5 % loss on one link."""
    text = open(load_impairment("clean_lab").path).read()
    head, rest = text.split(f"[{link}]")
    section, tail = rest.split(f"[{following}]")
    # only this link's section: the other links' sections read the same, and must stay clean
    section = section.replace("latency_s = 0.0", "latency_s = 0.02").replace("jitter_s = 0.0", "jitter_s = 0.005") \
        .replace("loss = 0.0", "loss = 0.05")
    path = tmp_path / f"{link}.toml"
    path.write_text(f"{head}[{link}]{section}[{following}]{tail}")
    return path


def assert_applied_matches_request(entries):
    """What the proxy decided matches the request, and it carried each decision out, never early. How late
    a busy machine carries them out is a benchmark's figure (tools.bench.bench_live), not a test's."""
    carried = [e for e in entries if e.get("sent") is not None]
    drawn = np.array([e["delay"] for e in carried])
    assert len(entries) >= FRAMES
    assert abs(drawn.mean() - 0.02) < 0.001
    assert abs(drawn.std() - 0.005) < 0.1 * 0.005
    assert abs(np.mean([e["lost"] for e in entries]) - 0.05) < 0.01
    assert all(e["applied"] >= e["delay"] - 1e-4 for e in carried)


def test_telemetry_frames_get_the_requested_latency_jitter_and_loss(tmp_path):
    imp_file = impaired_link_file(tmp_path, "telemetry", "process")
    record = tmp_path / "applied.jsonl"
    port = free_port()
    with sitl(tmp_path) as v:
        proxy = subprocess.Popen([sys.executable, "-m", "bridge.lab.mavlink_impairment_proxy", "--impairment", str(imp_file),
                                  "--listen", f"127.0.0.1:{port}", "--mavlink", f"127.0.0.1:{v.mavlink_port}",
                                  "--seed", "5", "--record", str(record)], cwd=ROOT, stdout=subprocess.PIPE, text=True)
        try:
            assert proxy.stdout.readline().startswith("mavlink-impairment-proxy:")
            m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255)
            assert m.wait_heartbeat(timeout=60) is not None   # a generous deadline: a busy machine starts slowly
            for name in STREAMS:   # on a lossy link a ground station asks again when the ACK is lost
                for attempt in range(5):
                    try:
                        set_interval(m, name, 500)
                        break
                    except AssertionError:
                        if attempt == 4:
                            raise
            n, t_end = 0, time.monotonic() + 30
            while n < FRAMES + 500 and time.monotonic() < t_end:
                if m.recv_match(blocking=True, timeout=1) is not None:
                    n += 1
            m.close()
            time.sleep(0.5)
        finally:
            proxy.send_signal(signal.SIGTERM)
            proxy.wait(20)
    entries = [json.loads(line) for line in record.read_text().splitlines()]
    assert_applied_matches_request([e for e in entries if e["dir"] == "telemetry"])
    cmd = [e for e in entries if e["dir"] == "command"]
    assert cmd and not any(e["lost"] for e in cmd)            # the command link was left clean


def test_command_frames_over_udp_get_the_requested_latency_jitter_and_loss(tmp_path):
    """A client streams 1 kHz attitude setpoints to the vehicle's udpin endpoint through the proxy; the
    proxy's record of those frames matches the request, the vehicle answers through it, and the
    telemetry link (left clean) loses nothing."""
    imp_file = impaired_link_file(tmp_path, "command", "telemetry")
    record = tmp_path / "applied.jsonl"
    udp_vehicle, udp_proxy = free_port(), free_port()
    with sitl(tmp_path, "--mavlink", f"udpin:127.0.0.1:{udp_vehicle}") as v:
        proxy = subprocess.Popen([sys.executable, "-m", "bridge.lab.mavlink_impairment_proxy", "--transport", "udp",
                                  "--impairment", str(imp_file), "--listen", f"127.0.0.1:{udp_proxy}",
                                  "--mavlink", f"127.0.0.1:{udp_vehicle}", "--seed", "7", "--record", str(record)],
                                 cwd=ROOT, stdout=subprocess.PIPE, text=True)
        try:
            assert proxy.stdout.readline().startswith("mavlink-impairment-proxy: udp")
            m = mavutil.mavlink_connection(f"udpout:127.0.0.1:{udp_proxy}", source_system=255)
            # As a ground station does: heartbeats at 1 Hz until the vehicle answers (the impaired command
            # link loses 5 % of them, and the vehicle's udpin learns where to answer from what arrives). A
            # generous deadline: 10 s was once too short with the suite beside bridge.lab.cpu_load.
            t_end = time.monotonic() + 60.0
            while True:
                m.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                if m.wait_heartbeat(timeout=1) is not None:
                    break
                if time.monotonic() > t_end:
                    raise AssertionError("no HEARTBEAT from the vehicle through the proxy in 60 s")
            t0 = time.monotonic()
            for k in range(FRAMES + 500):
                while time.monotonic() < t0 + k * 1e-3:
                    time.sleep(2e-4)
                m.mav.set_attitude_target_send(k, 1, 1, 0b00000111, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 0.5)
                while m.recv_msg() is not None:               # keep the client's socket drained
                    pass
            time.sleep(0.5)
            m.close()
        finally:
            proxy.send_signal(signal.SIGTERM)
            proxy.wait(20)
        assert v.proc.poll() is None                          # the vehicle took it all and is still running
    entries = [json.loads(line) for line in record.read_text().splitlines()]
    setpoints = [e for e in entries if e["dir"] == "command" and e["type"] == "SET_ATTITUDE_TARGET"]
    assert_applied_matches_request(setpoints)
    tele = [e for e in entries if e["dir"] == "telemetry"]
    assert tele and not any(e["lost"] for e in tele)
