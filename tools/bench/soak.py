"""A soak run, by hand: `sitl` and `outer-loop` flying the lemniscate live for a long time under a mild
impairment, watched from outside: memory, loop lateness and misses over time, and how the flight ended.

    python -m tools.bench.soak --minutes 30 --impairment pose_moderate --out results/soak

Every --every-s seconds it samples each process's resident memory (/proc/PID/status VmRSS, found by PID:
sitl and the relays from fly_live, the outer loop as this process's child running outer_loop.main) and the
loops' cumulative timing from their status keys on Zenoh, and writes a JSON line; at the end it prints
the growth of each process's memory (last sample - the first one after a minute, when the caches have
warmed), the lateness percentiles and misses of both loops per interval, and the flight's exit code and
failsafes.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from pathlib import Path

from bridge import cli
from bridge.keys import VehicleKeys
from bridge.zenoh_session import ZenohFlags, open_session
from tools.flights.live_experiment import fly_live, free_port


def rss_kib(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def child_running(module: str) -> int | None:
    """The PID of this process's child whose command line runs `module` (None if there is none)."""
    me = os.getpid()
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            if ppid == me and module in (d / "cmdline").read_bytes().replace(b"\0", b" ").decode():
                return int(d.name)
        except (OSError, ValueError, IndexError):
            continue
    return None


class Watch:
    def __init__(self, out: Path, every_s: float):
        self.out, self.every_s = out, every_s
        self.samples: list[dict] = []
        self.status: dict[str, dict] = {}
        self.stop = threading.Event()
        self.session = None
        self.outer_endpoint = f"tcp/127.0.0.1:{free_port()}"

    def start(self, info: dict) -> None:
        keys = VehicleKeys()
        # Zenoh peers do not route for each other: connect to sitl and to the outer loop's own endpoint.
        self.session = open_session(ZenohFlags(listen=(), connect=(info["endpoint"], self.outer_endpoint)))
        for name, key in (("sitl", keys.sitl_status), ("outer-loop", keys.outer_loop_status)):
            self.session.declare_subscriber(key, lambda s, n=name: self.status.__setitem__(
                n, json.loads(bytes(s.payload.to_bytes()))))
        threading.Thread(target=self._run, args=(dict(info["pids"]),), daemon=True).start()

    def _run(self, pids: dict) -> None:
        t0 = time.monotonic()
        with open(self.out / "soak.jsonl", "w") as f:
            while not self.stop.wait(self.every_s):
                if "outer-loop" not in pids and (pid := child_running("outer_loop.main")):
                    pids["outer-loop"] = pid
                row = {"t_s": time.monotonic() - t0, "rss_kib": {n: rss_kib(p) for n, p in pids.items()},
                       "timing": {n: s.get("timing") for n, s in self.status.items()},
                       "phase": self.status.get("outer-loop", {}).get("phase")}
                self.samples.append(row)
                f.write(json.dumps(row) + "\n")
                f.flush()

    def close(self) -> None:
        self.stop.set()
        if self.session is not None:
            self.session.close()


def summarize(samples: list[dict], warm_s: float = 60.0) -> dict:
    """Memory growth per process after warm_s, and each loop's misses and worst p99 lateness over time."""
    warm = [s for s in samples if s["t_s"] >= warm_s] or samples
    growth = {}
    for name in warm[-1]["rss_kib"]:
        first = next((s["rss_kib"][name] for s in warm if s["rss_kib"].get(name)), None)
        last = next((s["rss_kib"][name] for s in reversed(warm) if s["rss_kib"].get(name)), None)
        if first and last:
            growth[name] = {"start_kib": first, "end_kib": last, "growth_kib": last - first}
    loops = {}
    for name in ("sitl", "outer-loop"):
        t = [s["timing"][name] for s in samples if s["timing"].get(name)]
        if t:
            loops[name] = {"samples": t[-1]["samples"], "misses": t[-1]["misses"], "over_1ms": t[-1]["over_1ms"],
                           "p99_us_final": t[-1]["lateness_us"]["p99"], "max_us": t[-1]["lateness_us"]["max"],
                           "p99_us_over_time": [round(x["lateness_us"]["p99"]) for x in t[::max(1, len(t) // 12)]]}
    return {"memory": growth, "loops": loops}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=cli.number(1.0, 24 * 60.0), default=30.0, help="trajectory time")
    ap.add_argument("--impairment", default="pose_moderate")
    ap.add_argument("--scheme", default="grnn")
    ap.add_argument("--every-s", type=cli.number(1.0, 600.0), default=10.0)
    ap.add_argument("--out", default="results/soak")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    watch = Watch(out, args.every_s)
    try:
        r = fly_live(args.scheme, "lemniscate", "lab", 0, out, duration=args.minutes * 60.0,
                     extra_outer=("--report", str(out / "outer.json"), "--zenoh-listen", watch.outer_endpoint),
                     impairment=args.impairment,
                     on_start=watch.start)
    finally:
        watch.close()
    outer = json.loads((out / "outer.json").read_text()) if (out / "outer.json").exists() else {}
    result = summarize(watch.samples) | {"exit_code": r["returncode"], "failsafes": outer.get("failsafe_events"),
                                         "poses": outer.get("poses"), "score": r.get("score")}
    (out / "soak.json").write_text(json.dumps(result, indent=2, default=str))
    print(json.dumps(result, indent=2, default=str))
    return 0 if r["returncode"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
