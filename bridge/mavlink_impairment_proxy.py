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
import json
import socket
import sys
import threading

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from bridge.impaired_relay import ImpairedRelay
from bridge.impairment import LinkImpairment, load_impairment
from bridge.realtime import on_stop_signals



class Direction:
    """One direction of the link: bytes in, cut into frames, each frame through an ImpairedRelay."""

    def __init__(self, name: str, link: LinkImpairment, seed: int, out_sock: socket.socket, record):
        self.name = name
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.relay = ImpairedRelay(link, seed, out_sock.sendall, record)

    @property
    def counts(self) -> dict:
        return self.relay.counts

    def feed(self, data: bytes) -> None:
        for msg in self.parser.parse_buffer(data) or []:
            frame = bytes(msg.get_msgbuf())
            if msg.get_type() == "BAD_DATA":   # not ours to judge: passed on untouched, undelayed
                self.relay.pass_through(frame)
            else:
                self.relay.submit(frame, {"dir": self.name, "type": msg.get_type(), "seq": msg.get_seq()})

    def close(self) -> None:
        self.relay.close()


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
