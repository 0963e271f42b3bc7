"""Latencies of a live flight: pose-in to command-out inside outer-loop, mocap publish to decode, loop lateness.

    .venv/bin/python -m tools.bench.bench_live                     # 60 s of lemniscate, GRNN, SCHED_FIFO if permitted
    .venv/bin/python -m tools.bench.bench_live --seconds 20 --scheme ecpd

Flies `sitl` + `outer-loop` as processes (tools.flights.live_experiment) and reads the
reports both write on exit. Targets (issue 5): in->out p99 <= 150 us,
publish->decode p99 <= 500 us, outer-loop lateness p99 <= 100 us.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from tools.flights.live_experiment import fly_live


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scheme", default="grnn")
    ap.add_argument("--seconds", type=float, default=60.0, help="trajectory time (take-off and landing come on top)")
    ap.add_argument("--trajectory", default="lemniscate")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        rep = out / "outer.json"
        r = fly_live(args.scheme, args.trajectory, "lab", 0, out, duration=args.seconds,
                     extra_outer=("--report", str(rep)))
        if r["returncode"] != 0:
            print(r["stderr"], file=sys.stderr)
            return 1
        o = json.loads(rep.read_text())
        s = json.loads((out / f"sitl-{args.scheme}-{args.trajectory}.json").read_text())
    io, tr, lat = o["in_out_us"], o["publish_to_decode_ms"], o["timing"]["lateness_us"]
    slat = s["timing"]["lateness_us"]
    print(f"live {args.scheme} {args.trajectory}, {args.seconds:g} s of trajectory; outer-loop {o['scheduling']}")
    print(f"  pose-in -> command-out (outer-loop)  p50 {io['p50']:7.1f}  p99 {io['p99']:7.1f}  max {io['max']:8.1f} us"
          f"  ({io['n']} cycles)")
    print(f"  mocap publish -> decode              p50 {tr['p50'] * 1e3:7.1f}  p99 {tr['p99'] * 1e3:7.1f}  "
          f"max {tr['max'] * 1e3:8.1f} us  ({tr['n']} poses)")
    print(f"  outer-loop lateness                  p50 {lat['p50']:7.1f}  p99 {lat['p99']:7.1f}  max {lat['max']:8.1f} us"
          f"  misses {o['timing']['misses']}")
    print(f"  sitl lateness ({s['scheduling']})  p50 {slat['p50']:7.1f}  p99 {slat['p99']:7.1f}  "
          f"max {slat['max']:8.1f} us  misses {s['timing']['misses']}")
    print(json.dumps({"outer": {"in_out_us": io, "publish_to_decode_ms": tr, "lateness_us": lat},
                      "sitl": {"lateness_us": slat}}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
