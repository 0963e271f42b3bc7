"""Impair the MAVLink links live, in user space: a TCP or UDP proxy that delays, drops and duplicates whole frames.

    python -m bridge.lab.mavlink_impairment_proxy --impairment poor_wifi --listen 127.0.0.1:5770 \\
        --mavlink 127.0.0.1:5760 --record mavlink_applied.jsonl
    python -m bridge.lab.mavlink_impairment_proxy --transport udp --impairment poor_wifi \\
        --listen 127.0.0.1:14560 --mavlink 127.0.0.1:14550

TCP: the outer loop (or any client) connects to --listen; the proxy connects
to the vehicle (its tcpin server). UDP: the client sends to --listen (the
proxy answers to wherever the client's datagrams last came from, as a udpin
endpoint does) and the proxy sends to --mavlink from its own port (the
vehicle's udpin endpoint answers there). Both as ArduPilot's SITL and
MAVProxy name them. Bytes are cut into MAVLink frames by pymavlink's parser (robust
mode: junk passes through as it came); client -> vehicle frames get the
impairment file's `command` link, vehicle -> client frames its `telemetry`
link, each from its own seeded stream (bridge.impairment.LinkDrawStream,
numbered by arrival). A frame is
forwarded byte for byte when its time comes, so sequence numbers and
contents are untouched; every decision and when it was carried out go to
--record (JSON lines), as bridge.lab.impairment_bridge does for poses.
"""
from __future__ import annotations

import argparse
import json
import socket
import sys
import threading

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from bridge import cli
from bridge.lab.impaired_relay import ImpairedRelay
from bridge.impairment import LinkImpairment, load_impairment
from bridge.realtime import add_network_priority_arg, request_realtime, stop_flag_on_signals



class Direction:
    """One direction of the link: bytes in, cut into frames, each frame through an ImpairedRelay."""

    def __init__(self, name: str, link: LinkImpairment, seed: int, send, record):
        self.name = name
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.relay = ImpairedRelay(link, seed, name, send, record)   # name: the link's stream
        self.errors = 0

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
        try:
            direction.feed(data)
        except Exception as exc:   # never let one bad chunk end the link silently: say so and go on
            direction.errors += 1
            print(f"mavlink-impairment-proxy: {direction.name}: {type(exc).__name__}: {exc}", file=sys.stderr,
                  flush=True)
    done.set()


def _close(cmd: Direction, tel: Direction, sockets) -> dict:
    """Flush both directions' relays, close the sockets; what each direction did."""
    for d in (cmd, tel):
        d.close()
    for s in sockets:
        s.close()
    return {"command": cmd.counts, "telemetry": tel.counts}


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
    cmd = Direction("command", imp.command, seed, upstream.sendall, record)
    tel = Direction("telemetry", imp.telemetry, seed, client.sendall, record)
    done = threading.Event()
    threads = [threading.Thread(target=_pump, args=(client, cmd, done), daemon=True),
               threading.Thread(target=_pump, args=(upstream, tel, done), daemon=True)]
    for t in threads:
        t.start()
    while not done.is_set() and not stop.is_set():
        done.wait(0.2)
    return _close(cmd, tel, (client, upstream))


def serve_udp(listen: tuple[str, int], vehicle: tuple[str, int], imp, seed: int, record, stop: threading.Event):
    """Proxy datagrams between the client (whoever last sent to `listen`) and the vehicle until stop."""
    csock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    csock.bind(listen)
    vsock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vsock.bind((listen[0], 0))
    client: list = [None]          # the client's address, learned from its datagrams

    def to_client(frame: bytes) -> None:
        if client[0] is not None:
            csock.sendto(frame, client[0])

    def to_vehicle(frame: bytes) -> None:
        vsock.sendto(frame, vehicle)

    cmd = Direction("command", imp.command, seed, to_vehicle, record)
    tel = Direction("telemetry", imp.telemetry, seed, to_client, record)

    def pump(sock: socket.socket, direction: Direction, learn: bool) -> None:
        sock.settimeout(0.2)
        while not stop.is_set():
            try:
                data, addr = sock.recvfrom(65536)
            except socket.timeout:
                continue
            except OSError:
                break
            if learn:
                client[0] = addr
            direction.feed(data)

    threads = [threading.Thread(target=pump, args=(csock, cmd, True), daemon=True),
               threading.Thread(target=pump, args=(vsock, tel, False), daemon=True)]
    for t in threads:
        t.start()
    while not stop.is_set():
        stop.wait(0.2)
    for t in threads:
        t.join(1.0)
    return _close(cmd, tel, (csock, vsock))


def _listen(host: str, port: int) -> socket.socket:
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    listener.bind((host, port))
    listener.listen(1)
    return listener


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--impairment", required=True)
    ap.add_argument("--transport", choices=("tcp", "udp"), default="tcp")
    ap.add_argument("--listen", default="127.0.0.1:5770", type=cli.host_port,
                    help="HOST:PORT the client connects (or sends) to")
    ap.add_argument("--mavlink", default="127.0.0.1:5760", type=cli.host_port,
                    help="HOST:PORT of the vehicle's tcpin (or udpin) endpoint")
    ap.add_argument("--seed", type=cli.integer(0, 2**63 - 1), default=0)
    ap.add_argument("--record", type=cli.out_file, help="JSON lines of every frame's decision and when it was carried out")
    add_network_priority_arg(ap)
    args = ap.parse_args(argv)
    request_realtime(args.rt_priority or None, args.cpu_latency_us)   # before any thread starts: they inherit it
    imp = cli.start("mavlink-impairment-proxy", lambda: load_impairment(args.impairment))   # before any socket
    (host, port), (vhost, vport) = args.listen, args.mavlink
    out = open(args.record, "w") if args.record else None
    lock = threading.Lock()

    def record(entry):
        if out is not None:
            with lock:
                out.write(json.dumps(entry) + "\n")
    stop = stop_flag_on_signals()
    if args.transport == "udp":
        print(f"mavlink-impairment-proxy: udp {host}:{port} -> {vhost}:{vport} under {imp.name}", flush=True)
        counts = serve_udp((host, int(port)), (vhost, int(vport)), imp, args.seed, record, stop)
        print(f"mavlink-impairment-proxy: stopped; {counts}", flush=True)
        if out:
            out.close()
        return 0
    listener = cli.start("mavlink-impairment-proxy", lambda: _listen(host, port))
    print(f"mavlink-impairment-proxy: {host}:{port} -> {vhost}:{vport} under {imp.name}", flush=True)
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
