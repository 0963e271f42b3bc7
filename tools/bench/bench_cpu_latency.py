"""Live flights with and without the CPU latency bound, alternating: what holding it does on this host.

    python -m tools.bench.bench_cpu_latency [--pairs 4] [--profile pose_moderate] [--scheme grnn]

A live flight (tools.flights.live_experiment.fly_live) has sitl, outer-loop and the impairment
programs hold the kernel's CPU latency QoS at 0 us (bridge.realtime.CpuLatencyHold: idle
CPUs poll instead of halting). Each pair flies the same live flight (the same scenario and
seed) once so and once with every program's --cpu-latency-us -1, one after the other, so a
host whose speed changes from minute to minute weighs on both arms alike. Per flight: the
CPU share the hypervisor stole (tools.flights.host_cpu), both loops' lateness p99, and live/batch
per axis against the flight's batch twin.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from outer_loop.laws import LAWS
from tools.bench.bench_live_vs_batch import AXES, ratios
from tools.flights.host_cpu import percent
from tools.flights.live_experiment import batch_score, fly_live

ARMS = (("held", 0), ("none", -1))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=4)
    ap.add_argument("--scheme", default="grnn", choices=sorted(LAWS))
    ap.add_argument("--trajectory", default="lemniscate")
    ap.add_argument("--scenario", default="lab")
    ap.add_argument("--profile", help="an impairment file (bridge/impairments); default: none")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    gains = LAWS[args.scheme].default_gains
    print(f"{args.scheme.upper()}:{gains} on {args.trajectory}, scenario {args.scenario}, seed {args.seed}, "
          f"impairment {args.profile or 'none'}; bound held (0 us) or none, alternating")
    print(f"{'start':9s}{'bound':6s}{'stolen':>8s}{'sitl p99':>10s}{'outer p99':>10s} ms"
          + "".join(f"{a + ' l/b':>12s}" for a in AXES))
    stolen = {arm: [] for arm, _ in ARMS}
    for _ in range(args.pairs):
        for arm, flag in ARMS:
            start = time.strftime("%H:%M:%S")
            with tempfile.TemporaryDirectory() as tmp:
                r = fly_live(args.scheme, args.trajectory, args.scenario, args.seed, Path(tmp),
                             impairment=args.profile, cpu_latency_us=flag)
            h = r["host"]
            if h["stolen_share"] is not None:
                stolen[arm].append(h["stolen_share"])
            line = (f"{start:9s}{arm:6s}{percent(h['stolen_share']):>8s}"
                    + "".join("       n/a" if v is None else f"{v:10.2f}"
                              for v in (h["sitl_lateness_p99_ms"], h["outer_lateness_p99_ms"])) + "   ")
            if r.get("score") is None:
                print(line + f"no score: {r.get('score_error') or r['returncode']}", flush=True)
                continue
            batch = batch_score(gains, args.trajectory, args.scenario, args.seed, args.profile,
                                preflight_s=r.get("plan_zero_sim_s"))
            print(line + "".join(f"{v:12.3f}" for v in ratios(r["score"], batch)), flush=True)
    for arm, values in stolen.items():
        if values:
            print(f"stolen with bound {arm}: mean {100 * np.mean(values):.1f} %, "
                  f"largest {100 * max(values):.1f} % over {len(values)} flights")
    return 0


if __name__ == "__main__":
    sys.exit(main())
