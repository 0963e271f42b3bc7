"""The live MAVLink impairment: over 10^4 telemetry frames, what the proxy applied matches the request."""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import numpy as np

from bridge.impairment import load_impairment
from tests.sitl_harness import ROOT, free_port, mavutil, set_interval, sitl

STREAMS = ("ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "VFR_HUD", "GLOBAL_POSITION_INT")


def test_telemetry_frames_get_the_requested_latency_jitter_and_loss(tmp_path):
    text = open(load_impairment("clean_lab").path).read()
    tel = text.split("[telemetry]")[1].split("[process]")[0]
    imp_file = tmp_path / "tel.toml"
    imp_file.write_text(text.replace(tel, tel.replace("latency_s = 0.0", "latency_s = 0.02")
                                     .replace("jitter_s = 0.0", "jitter_s = 0.005").replace("loss = 0.0", "loss = 0.05")))
    record = tmp_path / "applied.jsonl"
    port = free_port()
    with sitl(tmp_path) as v:
        proxy = subprocess.Popen([sys.executable, "-m", "bridge.mavlink_impairment_proxy", "--impairment", str(imp_file),
                                  "--listen", f"127.0.0.1:{port}", "--vehicle", f"127.0.0.1:{v.mavlink_port}",
                                  "--seed", "5", "--record", str(record)], cwd=ROOT, stdout=subprocess.PIPE, text=True)
        try:
            assert proxy.stdout.readline().startswith("mavlink-impairment-proxy:")
            m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255)
            assert m.wait_heartbeat(timeout=10) is not None
            for name in STREAMS:
                set_interval(m, name, 500)
            n, t_end = 0, time.monotonic() + 30
            while n < 11_000 and time.monotonic() < t_end:
                if m.recv_match(blocking=True, timeout=1) is not None:
                    n += 1
            m.close()
            time.sleep(0.5)
        finally:
            proxy.send_signal(signal.SIGTERM)
            proxy.wait(20)
    entries = [json.loads(line) for line in record.read_text().splitlines()]
    tele = [e for e in entries if e["dir"] == "telemetry"]
    applied = np.array([e["applied"] for e in tele if e.get("sent") is not None])
    assert len(tele) >= 10_000
    assert abs(applied.mean() - 0.02) < 0.001
    assert abs(applied.std() - 0.005) < 0.1 * 0.005
    assert abs(np.mean([e["lost"] for e in tele]) - 0.05) < 0.01
    cmd = [e for e in entries if e["dir"] == "command"]
    assert cmd and not any(e["lost"] for e in cmd)            # the command link was left clean
