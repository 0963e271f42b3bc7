"""Impair the MAVLink links live, in user space: a TCP proxy that delays, drops and duplicates whole frames.

    python -m bridge.mavlink_impairment_proxy --impairment poor_wifi --listen 127.0.0.1:5770 \\
        --vehicle 127.0.0.1:5760 --record mavlink_applied.jsonl

The outer loop (or any client) connects to --listen; the proxy connects to
the vehicle. Bytes are cut into MAVLink frames by pymavlink's parser (robust
mode: junk passes through as it came); client -> vehicle frames get the
impairment file's `command` link, vehicle -> client frames its `telemetry`
link, each from its own seeded generator (bridge.impairment). A frame is
forwarded byte for byte when its time comes, so sequence numbers and
contents are untouched; every decision and when it was carried out go to
--record (JSON lines), as bridge.impairment_bridge does for poses.
"""
from __future__ import annotations

import argparse
import heapq
import json
import socket
import sys
import threading
import time

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from bridge.impairment import LinkImpairment, load_impairment
from bridge.realtime import on_stop_signals

_BLOCK = 4096


class Direction:
    """One direction of the link: frames in, each decided on, forwarded on a thread when due."""

    def __init__(self, name: str, link: LinkImpairment, seed: int, out_sock: socket.socket, record):
        self.name = name
        self.link = link
        self.rng = np.random.default_rng(seed)
        self.out = out_sock
        self.record = record
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self._draws, self._i = None, _BLOCK
        self._heap: list = []
        self._order = 0
        self._cv = threading.Condition()
        self._stop = False
        self._last = -np.inf
        self.counts = {"frames": 0, "lost": 0, "duplicated": 0, "capped": 0, "forwarded": 0}
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _next(self):
        if self._i >= _BLOCK:
            self._draws, self._i = self.link.draw(self.rng, _BLOCK), 0
        d, i = self._draws, self._i
        self._i += 1
        return float(d.added_latency_s[i]), bool(d.lost[i]), bool(d.duplicated[i])

    def feed(self, data: bytes) -> None:
        for msg in self.parser.parse_buffer(data) or []:
            frame = bytes(msg.get_msgbuf())
            t_rx = time.monotonic()
            if msg.get_type() == "BAD_DATA":   # not ours to judge: pass it on untouched, undelayed
                self._push(t_rx, frame, None)
                continue
            delay, lost, dup = self._next()
            self.counts["frames"] += 1
            entry = {"dir": self.name, "type": msg.get_type(), "seq": msg.get_seq(), "t_rx": t_rx, "delay": delay,
                     "lost": lost, "dup": dup}
            if lost:
                self.counts["lost"] += 1
                self.record(entry | {"sent": None})
                continue
            self.counts["duplicated"] += dup
            self._push(t_rx + delay, frame, entry)
            if dup:
                self._push(t_rx + delay + 1e-4, frame, None)

    def _push(self, due: float, frame: bytes, entry) -> None:
        with self._cv:
            self._order += 1
            heapq.heappush(self._heap, (due, self._order, frame, entry))
            self._cv.notify()

    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._stop and (not self._heap or self._heap[0][0] > time.monotonic()):
                    self._cv.wait(None if not self._heap else max(0.0, self._heap[0][0] - time.monotonic()))
                if self._stop:
                    return
                _, _, frame, entry = heapq.heappop(self._heap)
            now = time.monotonic()
            cap = self.link.rate_cap_hz
            if entry is not None and cap > 0 and now - self._last < 1.0 / cap:
                self.counts["capped"] += 1
                self.record(entry | {"sent": None, "capped": True})
                continue
            if entry is not None:
                self._last = now
            try:
                self.out.sendall(frame)
            except OSError:
                return
            self.counts["forwarded"] += 1
            if entry is not None:
                self.record(entry | {"sent": now, "applied": now - entry["t_rx"]})

    def close(self) -> None:
        with self._cv:
            self._stop = True
            self._cv.notify()
        self._thread.join(2.0)


def _pump(src: socket.socket, direction: Direction, done: threading.Event) -> None:
    while not done.is_set():
        try:
            data = src.recv(65536)
        except OSError:
            break
        if not data:
            break
        direction.feed(data)
    done.set()


def serve_one(listener: socket.socket, vehicle: tuple[str, int], imp, seed: int, record, stop: threading.Event):
    """Proxy one client connection until either side hangs up (or stop)."""
    listener.settimeout(0.5)
    while not stop.is_set():
        try:
            client, _ = listener.accept()
            break
        except socket.timeout:
            continue
    else:
        return None
    upstream = socket.create_connection(vehicle)
    for s in (client, upstream):
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    cmd = Direction("command", imp.command, seed, upstream, record)
    tel = Direction("telemetry", imp.telemetry, seed + 1, client, record)
    done = threading.Event()
    threads = [threading.Thread(target=_pump, args=(client, cmd, done), daemon=True),
               threading.Thread(target=_pump, args=(upstream, tel, done), daemon=True)]
    for t in threads:
        t.start()
    while not done.is_set() and not stop.is_set():
        done.wait(0.2)
    for d in (cmd, tel):
        d.close()
    for s in (client, upstream):
        s.close()
    return {"command": cmd.counts, "telemetry": tel.counts}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--impairment", required=True)
    ap.add_argument("--listen", default="127.0.0.1:5770", help="HOST:PORT the client connects to")
    ap.add_argument("--vehicle", default="127.0.0.1:5760", help="HOST:PORT of the vehicle's TCP server")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--record", help="JSON lines of every frame's decision and when it was carried out")
    args = ap.parse_args(argv)
    imp = load_impairment(args.impairment)
    host, port = args.listen.rsplit(":", 1)
    vhost, vport = args.vehicle.rsplit(":", 1)
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    listener.bind((host, int(port)))
    listener.listen(1)
    out = open(args.record, "w") if args.record else None
    lock = threading.Lock()

    def record(entry):
        if out is not None:
            with lock:
                out.write(json.dumps(entry) + "\n")
    stop = threading.Event()
    on_stop_signals(lambda _n: stop.set())
    print(f"mavlink-impairment-proxy: {args.listen} -> {args.vehicle} under {imp.name}", flush=True)
    while not stop.is_set():
        counts = serve_one(listener, (vhost, int(vport)), imp, args.seed, record, stop)
        if counts:
            print(f"mavlink-impairment-proxy: client gone; {counts}", flush=True)
    listener.close()
    if out:
        out.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
