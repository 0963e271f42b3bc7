"""What a live view costs the loops: live flights without a view, with a view nobody watches, and with a client.

    python -m tools.bench.bench_live_view [--duration 12] [--repeats 2]

Each configuration flies the same live flight (tools.flights.live_experiment.fly_live: sitl and outer-loop as
processes, GRNN on the lemniscate); the configurations take turns, repeat by repeat, so a noisy minute of
the host falls on all of them. Reported per flight: the outer loop's wake-up lateness p50/p99/max (its log,
every cycle), sitl's p99 (its report), what the view's feed sent and dropped, and what the client received.
"with client" is a WebSocket client on loopback subscribed to every channel, reading as fast as it can
(as Foxglove's app does).
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from outer_loop.flight_log import COL, read_log
from tools.flights.live_experiment import fly_live, free_port

CONFIGS = ("no view", "view, no client", "view + client")


class Client(threading.Thread):
    """Connects (retrying until the view is up), subscribes to every channel, counts what arrives."""

    def __init__(self, port: int):
        super().__init__(daemon=True)
        self.port, self.received, self.stop = port, 0, threading.Event()

    def run(self) -> None:
        from websockets.sync.client import connect

        while not self.stop.is_set():
            try:
                ws = connect(f"ws://127.0.0.1:{self.port}", subprotocols=["foxglove.sdk.v1"], open_timeout=2,
                             close_timeout=1)
                break
            except OSError:
                time.sleep(0.2)
        else:
            return
        with ws:
            subscribed = False
            while not self.stop.is_set():
                try:
                    msg = ws.recv(timeout=0.5)
                except TimeoutError:
                    continue
                except Exception:  # noqa: BLE001 - the view went away at the flight's end
                    return
                if isinstance(msg, str):
                    m = json.loads(msg)
                    if m["op"] == "advertise" and not subscribed:
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                            {"id": i, "channelId": c["id"]} for i, c in enumerate(m["channels"])]}))
                        subscribed = True
                else:
                    self.received += 1


def fly(config: str, duration: float, out: Path) -> dict:
    port = free_port()
    extra = () if config == "no view" else ("--foxglove", str(port))
    client = Client(port) if config == "view + client" else None
    if client is not None:
        client.start()
    try:
        r = fly_live("grnn", "lemniscate", "lab", 0, out, duration=duration, extra_outer=extra)
    finally:
        if client is not None:
            client.stop.set()
            client.join(5)
    if r["returncode"] != 0:
        raise RuntimeError(f"{config}: the flight failed ({r['returncode']}): {r['stderr'][-2000:]}")
    _, log = read_log(r["log"])
    late = log[:, COL["lateness_us"]] / 1e3
    report = json.loads((out / "outer-grnn-lemniscate.json").read_text())
    return {"config": config, "p50_ms": float(np.percentile(late, 50)), "p99_ms": float(np.percentile(late, 99)),
            "max_ms": float(late.max()), "sitl_p99_ms": r["host"]["sitl_lateness_p99_ms"],
            "view": report.get("live_view"), "client_received": None if client is None else client.received}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=12.0, help="seconds of trajectory per flight")
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-live-view-") as tmp:
        for rep in range(args.repeats):
            for k, config in enumerate(CONFIGS):
                row = fly(config, args.duration, Path(tmp) / f"{rep}-{k}")
                rows.append(row)
                view = row["view"] or {}
                print(f"{config:16} p50 {row['p50_ms']:.3f} ms  p99 {row['p99_ms']:.3f} ms  max {row['max_ms']:.2f} ms"
                      f"  sitl p99 {row['sitl_p99_ms']:.3f} ms  sent {view.get('sent', '-')}"
                      f" dropped {view.get('dropped_full', '-')}  client got {row['client_received'] or '-'}",
                      flush=True)
    print(f"\nmedian over {args.repeats} flights each ({args.duration:g} s of trajectory, 500 Hz):")
    for config in CONFIGS:
        mine = [r for r in rows if r["config"] == config]
        print(f"{config:16} outer-loop lateness p99 {statistics.median(r['p99_ms'] for r in mine):.3f} ms, "
              f"sitl p99 {statistics.median(r['sitl_p99_ms'] for r in mine):.3f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
