"""How late the live `sitl` loop wakes: 60 s runs with and without SCHED_FIFO and the CPU latency bound.

Each run starts `sitl` as its own process (loopback ports picked free), connects
a pymavlink client that arms it in GUIDED_NOGPS, streams hover setpoints at
100 Hz and takes ATTITUDE and LOCAL_POSITION_NED at 50 Hz (the load a real
outer loop and ground station put on it), and at the end reads the report sitl
writes on exit: lateness percentiles, period jitter, misses, loop slips, and the
share of CPU the host's hypervisor stole meanwhile (tools.flights.host_cpu).

Policies: `bounded` is how a live flight runs sitl (SCHED_FIFO and the kernel's CPU latency
QoS held at 0 us, so idle CPUs poll: bridge.realtime.CpuLatencyHold; tools.flights.live_experiment),
`fifo` sitl's own default (SCHED_FIFO alone), `other` neither.

    .venv/bin/python -m tools.bench.bench_sitl_timing              # 60 s each: bounded, fifo, other
    .venv/bin/python -m tools.bench.bench_sitl_timing --seconds 10 --policies other
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from bridge.mavlink_v2 import mavutil
from tools.flights.host_cpu import cpu_ticks, percent, stolen_share
from tools.flights.live_experiment import free_port

ROOT = Path(__file__).resolve().parents[2]
POLICIES = {"bounded": ("--rt-priority", "50", "--cpu-latency-us", "0"),
            "fifo": ("--rt-priority", "50", "--cpu-latency-us", "-1"),
            "other": ("--rt-priority", "0", "--cpu-latency-us", "-1")}


def _load(url: str, stop: threading.Event) -> None:
    m = mavutil.mavlink_connection(url, source_system=255)
    m.wait_heartbeat(timeout=10)
    for msg_id in (mavutil.mavlink.MAVLINK_MSG_ID_ATTITUDE, mavutil.mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED):
        m.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 20000, 0, 0, 0, 0, 0)
    m.set_mode("GUIDED_NOGPS")
    t_arm = time.monotonic() + 10
    while not m.motors_armed() and time.monotonic() < t_arm and not stop.is_set():
        m.arducopter_arm()
        m.wait_heartbeat(timeout=1.5)
    thrust = 0.6
    t0 = time.monotonic()
    try:
        while not stop.is_set():
            if time.monotonic() - t0 > 2.0:
                thrust = 0.5
            m.mav.set_attitude_target_send(0, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, thrust)
            while m.recv_match(blocking=False) is not None:
                pass
            time.sleep(0.01)
    except OSError:
        pass   # sitl ended its run and closed the link: the load ends with it
    m.close()


def run(seconds: float, policy: str) -> dict:
    port, zport = free_port(), free_port()
    with tempfile.TemporaryDirectory() as tmp:
        rep = Path(tmp) / "report.json"
        cmd = [sys.executable, "-m", "sitl.main", "--scenario", "lab", "--duration", str(seconds),
               "--mavlink", f"tcpin:127.0.0.1:{port}", "--zenoh-listen", f"tcp/127.0.0.1:{zport}",
               *POLICIES[policy], "--report", str(rep)]
        ticks = cpu_ticks()
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        stop = threading.Event()
        try:
            first = proc.stdout.readline()
            if not first.startswith("sitl:"):
                raise RuntimeError(f"sitl did not start: {first}{proc.stdout.read()}")
            client = threading.Thread(target=_load, args=(f"tcp:127.0.0.1:{port}", stop), daemon=True)
            client.start()
            out = proc.communicate(timeout=seconds * 3 + 60)[0]
        finally:
            stop.set()
            if proc.poll() is None:
                proc.terminate()
                proc.wait(10)
        stolen = stolen_share(ticks, cpu_ticks())
        report = json.loads(rep.read_text())
    return {"scheduling": report["scheduling"], "timing": report["timing"], "stolen_share": stolen,
            "stdout": first + out,
            "setpoints": report["autopilot"]["setpoints"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--policies", default="bounded,fifo,other", help=f"comma list of {', '.join(POLICIES)}")
    ap.add_argument("--json", metavar="FILE", help="also write the figures as JSON (each policy: its runs)")
    args = ap.parse_args(argv)
    results = {}
    policies = args.policies.split(",")
    if unknown := set(policies) - set(POLICIES):
        ap.error(f"unknown policies {sorted(unknown)}: choose from {', '.join(POLICIES)}")
    print(f"{'scheduling':58s} {'p50':>6s} {'p90':>6s} {'p99':>6s} {'p99.9':>7s} {'max':>8s} us "
          f"{'misses':>7s} {'>1ms':>5s} {'samples':>8s} {'stolen':>7s}")
    for policy in policies:
        r = run(args.seconds, policy)
        results.setdefault(policy, []).append(r)   # a policy named twice is run twice
        t, lat = r["timing"], r["timing"]["lateness_us"]
        print(f"{r['scheduling']:58s} {lat['p50']:6.0f} {lat['p90']:6.0f} {lat['p99']:6.0f} {lat['p99.9']:7.0f} "
              f"{lat['max']:8.0f}    {t['misses']:7d} {t['over_1ms']:5d} {t['samples']:8d} {percent(r['stolen_share']):>7s}",
              flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
