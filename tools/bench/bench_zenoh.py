"""The floor under the pose path: Zenoh publish -> Python callback latency on loopback, two processes.

    .venv/bin/python -m tools.bench.bench_zenoh          # 600 puts at 100 Hz, express, real-time priority

Nothing else runs: what this reports is what zenoh-python itself costs on this
machine, the part of tools.bench.bench_live's "mocap publish -> decode" no code of
ours can remove.
"""
from __future__ import annotations

import argparse
import socket
import subprocess
import sys
import time

import numpy as np
import zenoh

from bridge.zenoh_session import ZenohFlags, open_session

KEY = "bench/zenoh/latency"


def publisher(endpoint: str, n: int, hz: float) -> None:
    s = open_session(ZenohFlags(listen=(endpoint,)))
    p = s.declare_publisher(KEY, express=True, priority=zenoh.Priority.REAL_TIME)
    time.sleep(2.0)   # let the subscriber connect
    for _ in range(n):
        p.put(str(time.time_ns()).encode())
        time.sleep(1.0 / hz)
    time.sleep(0.5)
    s.close()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=600)
    ap.add_argument("--hz", type=float, default=100.0)
    ap.add_argument("--role", choices=("sub", "pub"), default="sub", help=argparse.SUPPRESS)
    ap.add_argument("--endpoint", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.role == "pub":
        publisher(args.endpoint, args.count, args.hz)
        return 0
    with socket.socket() as so:
        so.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{so.getsockname()[1]}"
    pub = subprocess.Popen([sys.executable, "-m", "tools.bench.bench_zenoh", "--role", "pub", "--endpoint", endpoint,
                            "--count", str(args.count), "--hz", str(args.hz)])
    delays = []
    time.sleep(0.5)
    s = open_session(ZenohFlags(listen=(), connect=(endpoint,)))
    try:
        sub = s.declare_subscriber(KEY, lambda smp: delays.append(time.time_ns() - int(bytes(smp.payload.to_bytes()))))
        pub.wait(args.count / args.hz + 30)
        sub.undeclare()
    finally:
        s.close()
        if pub.poll() is None:
            pub.kill()
            pub.wait()
    d = np.array(delays) / 1e3
    print(f"zenoh publish -> Python callback, {len(d)} samples: p50 {np.percentile(d, 50):.0f} "
          f"p99 {np.percentile(d, 99):.0f} max {d.max():.0f} us")
    return 0


if __name__ == "__main__":
    sys.exit(main())
