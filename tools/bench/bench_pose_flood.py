"""Benchmark, by hand: does a pose flood move the outer loop's timing? A live hover flown twice, without and
with a second publisher putting pose payloads on the pose key as fast as it can.

    python -m tools.bench.bench_pose_flood --seconds 15

The flooder runs in its own process, connected straight to the outer loop's own Zenoh endpoint (so every
sample reaches it), putting well-formed poses from another source (refused as `other_source`) from
FLOOD_AFTER_S on, once the outer loop hovers. What a flood this fast does to the flight is also printed:
the ring keeps the newest samples, so the genuine ones are mostly overwritten, the pose goes stale and the
failsafes land the vehicle; keeping a flooder off the pose key is the router's access control's job
(bridge.lab.zenoh_lab), not the loop's. Printed per
run, from the outer loop's report: loop lateness p50/p99/max and misses, pose-in -> command-out p99, the
poses it received and refused, the cycles that hit the per-cycle cap, and how many samples the flooder put.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np

from bridge import cli
from bridge import pose_codec as pc
from bridge.keys import VehicleKeys
from tools.flights.live_experiment import fly_live, free_port

FLOOD_AFTER_S = 9.0   # from the outer loop's start: connected, poses pinned, taken off, hovering


def _flood(endpoint: str, stop, count, delay_s: float) -> None:
    from bridge.zenoh_session import ZenohFlags, open_session

    time.sleep(delay_s)   # until the outer loop flies: it has pinned its source and taken off
    session = open_session(ZenohFlags(listen=(), connect=(endpoint,)))
    pub = session.declare_publisher(VehicleKeys().mocap_pose)
    n = 0
    while not stop.is_set():
        payload = pc.encode(pc.Pose(n, time.time(), np.array([0.3, 0.0, 1.0]), np.array([1.0, 0, 0, 0]),
                                    source_id=7))
        for _ in range(100):
            pub.put(payload)
        n += 100
    count.value = n
    session.close()


def run(seconds: float, flood: bool, out: Path) -> dict:
    own = f"tcp/127.0.0.1:{free_port()}"
    ctx = mp.get_context("spawn")
    stop, count = ctx.Event(), ctx.Value("q", 0)
    proc = None

    def start(_info):
        nonlocal proc
        if flood:
            proc = ctx.Process(target=_flood, args=(own, stop, count, FLOOD_AFTER_S), daemon=True)
            proc.start()
    report = out / f"outer-{'flood' if flood else 'quiet'}.json"
    t0 = time.monotonic()
    try:
        r = fly_live("ecpd", "hover", "lab", 0, out, duration=seconds, on_start=start,
                     extra_outer=("--settle", "1", "--zenoh-listen", own, "--report", str(report)))
    finally:
        stop.set()
        if proc is not None:
            proc.join(10)
    rep = json.loads(report.read_text())
    t = rep["timing"]
    return {"flood": flood, "exit_code": r["returncode"], "wall_s": round(time.monotonic() - t0, 1),
            "lateness_us": {k: round(t["lateness_us"][k]) for k in ("p50", "p99", "max")}, "misses": t["misses"],
            "samples": t["samples"], "in_out_p99_us": round(rep["in_out_us"]["p99"]),
            "poses": {k: rep["poses"][k] for k in ("received", "accepted", "rejected", "flood_cycles")},
            "failsafes": rep["failsafe_events"], "flooder_puts": count.value}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=cli.number(2.0, 600.0), default=15.0, help="hover time per run")
    ap.add_argument("--out", default="results/bench_pose_flood")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for flood in (False, True):
        print(json.dumps(run(args.seconds, flood, out)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
