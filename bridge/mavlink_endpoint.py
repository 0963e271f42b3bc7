"""A vehicle's MAVLink links: many clients, non-blocking, every bad byte counted, and a tlog.

URLs are pymavlink-style:
    tcpin:HOST:PORT   listen; every client that connects is its own peer
                      (ArduPilot's SITL serves tcp:5760 this way)
    tcp:HOST:PORT     connect out, reconnecting every second while down
    udpin:HOST:PORT   bind; every remote address heard from is a peer
    udpout:HOST:PORT  send to a fixed address (and hear its replies)
Each peer has its own pymavlink parser (robust mode: bad bytes come back as
BAD_DATA instead of an exception), its own sequence numbers, its own message
intervals, and counters: bytes, frames, junk bytes, bad CRCs, other bad
frames, unknown message ids, refused signatures (with a signing key: every
peer's frames signed, unsigned or badly signed ones refused; bridge.mavlink_signing).
Reading and handling are bounded by a time budget the caller
gives, so a flood slows the flooder (TCP back-pressure, or the kernel
dropping its datagrams) and never the loop; a budget used up is counted.
The budget is shared fairly: TCP peers are read round-robin, one chunk each
per turn, so a client that floods gets its turn and no more while the others
are served; a UDP peer may have at most UDP_PEER_BYTES_PER_POLL parsed per
poll, its datagrams beyond that dropped. Both count `rx_throttled` on the
flooder.
pymavlink's own mavutil connections serve one client per TCP port and block
on a dead peer, which is why the sockets are ours and the parsing is theirs.

The tlog is the standard telemetry log (MAVProxy/QGC/pymavlink read it): for
each message, a big-endian u64 of microseconds since the Unix epoch, then the
frame's bytes, both directions. It is flushed every second, so a crash loses
at most the last second.
"""
from __future__ import annotations

import errno
import socket
import struct
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from bridge import mavlink_signing
from bridge.clock import SYSTEM

MAX_TCP_PEERS = 8
MAX_UDP_PEERS = 8
TX_BUFFER_LIMIT = 1 << 18     # a peer that stops reading loses messages past 256 KiB, counted
# Read (and parse, and handle) this much at a time: a few frames, ~0.2 ms at
# worst, so the time budget is checked often enough to hold.
RX_CHUNK = 256
UDP_PEER_BYTES_PER_POLL = 4096   # ~80 setpoints per loop step: far above any honest client's rate
_RECONNECT_S = 1.0


class LinkUrlError(ValueError):
    pass


@dataclass
class PeerCounters:
    rx_bytes: int = 0
    rx_frames: int = 0
    bad_prefix_bytes: int = 0  # bytes that start no frame (junk between frames)
    bad_crc: int = 0
    bad_frame: int = 0        # wrong length, bad flags, unpack errors
    unknown_msg: int = 0      # valid framing, a message id the dialect does not know
    bad_signature: int = 0    # signing on: unsigned (but for ArduPilot's exceptions), badly signed or replayed
    tx_frames: int = 0
    tx_dropped: int = 0
    rx_throttled: int = 0     # turns (TCP) or datagrams (UDP) this peer was cut off for its fair share


@dataclass
class Peer:
    name: str
    mav: mavlink.MAVLink
    sock: socket.socket | None = None
    addr: tuple | None = None          # UDP remote
    udp_sock: socket.socket | None = None
    counters: PeerCounters = field(default_factory=PeerCounters)
    streams: dict = field(default_factory=dict)   # msg id -> [interval_ns, next_due_ns] (sim time)
    outbuf: bytearray = field(default_factory=bytearray)
    closed: bool = False

    def send_bytes(self, buf: bytes) -> None:
        if len(self.outbuf) + len(buf) > TX_BUFFER_LIMIT:
            self.counters.tx_dropped += 1
            return
        self.outbuf += buf
        self.counters.tx_frames += 1

    def flush(self) -> None:
        if not self.outbuf or self.closed:
            return
        try:
            if self.udp_sock is not None:
                # One datagram per frame would be kinder to some readers, but
                # MAVLink parsers accept several frames per datagram.
                self.udp_sock.sendto(bytes(self.outbuf), self.addr)
                n = len(self.outbuf)
            else:
                n = self.sock.send(self.outbuf)
        except BlockingIOError:
            return
        except OSError:
            self.closed = True
            return
        del self.outbuf[:n]


def _new_parser(sysid: int, compid: int, signing_key: bytes | None = None,
                signing_streams: mavlink_signing.SigningStreams | None = None) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.robust_parsing = True
    if signing_key is not None:
        mavlink_signing.sign(mav, signing_key, mavlink_signing.LINK_IDS["sitl"], signing_streams)
    return mav


def parse_url(url: str) -> tuple[str, str, int]:
    try:
        kind, host, port = url.split(":")
        port_n = int(port)
    except ValueError:
        raise LinkUrlError(f"MAVLink URL {url!r}: expected KIND:HOST:PORT (tcpin, tcp, udpin, udpout)") from None
    if kind not in ("tcpin", "tcp", "udpin", "udpout", "udp"):
        raise LinkUrlError(f"MAVLink URL {url!r}: unknown kind {kind!r}")
    if not 0 < port_n < 65536:
        raise LinkUrlError(f"MAVLink URL {url!r}: port out of range")
    return ("udpin" if kind == "udp" else kind), host, port_n


class Link:
    """One URL; it holds the peers that came through it. Or (`connected`) one stream socket already
    connected to its one peer: the lockstep pipeline's socketpair end (bridge.socket_link)."""

    def __init__(self, url: str, sysid: int, compid: int, signing_key: bytes | None = None, clock=SYSTEM,
                 connected: socket.socket | None = None, signing_streams=None):
        self.url = url
        self.clock = clock
        self.sysid, self.compid = sysid, compid
        self.signing_key = signing_key
        self.signing_streams = signing_streams
        self.peers: list[Peer] = []
        self.retired = PeerCounters()   # what peers that have gone had counted
        self.refused_peers = 0
        self._sock: socket.socket | None = None
        self._next_connect = 0.0
        if connected is not None:
            self.kind, self.host, self.port = "socket", url, 0
            connected.setblocking(False)
            self._peer(url, sock=connected)
            return
        self.kind, self.host, self.port = parse_url(url)
        if self.kind == "tcpin":
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._sock.bind((self.host, self.port))
            self._sock.listen(MAX_TCP_PEERS)
            self._sock.setblocking(False)
        elif self.kind in ("udpin", "udpout"):
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            if self.kind == "udpin":
                self._sock.bind((self.host, self.port))
            self._sock.setblocking(False)
            if self.kind == "udpout":
                self._udp_peer((self.host, self.port))

    def _peer(self, name: str, **kw) -> Peer:
        p = Peer(name, _new_parser(self.sysid, self.compid, self.signing_key, self.signing_streams), **kw)
        self.peers.append(p)
        return p

    def _udp_peer(self, addr) -> Peer | None:
        for p in self.peers:
            if p.addr == addr:
                return p
        if len(self.peers) >= MAX_UDP_PEERS:
            self.refused_peers += 1
            return None
        return self._peer(f"{self.kind}:{addr[0]}:{addr[1]}", addr=addr, udp_sock=self._sock)

    def service(self) -> None:
        """Accept, connect and drop peers as needed (call once per loop step)."""
        if self.kind == "tcpin":
            while True:
                try:
                    conn, addr = self._sock.accept()
                except (BlockingIOError, InterruptedError):
                    break
                if len([p for p in self.peers if not p.closed]) >= MAX_TCP_PEERS:
                    conn.close()
                    self.refused_peers += 1
                    continue
                conn.setblocking(False)
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self._peer(f"tcpin:{addr[0]}:{addr[1]}", sock=conn)
        elif self.kind == "tcp" and not any(not p.closed for p in self.peers):
            now = self.clock.monotonic()
            if now >= self._next_connect:
                self._next_connect = now + _RECONNECT_S
                s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                s.setblocking(False)
                err = s.connect_ex((self.host, self.port))
                if err in (0, errno.EINPROGRESS):
                    s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                    self._peer(f"tcp:{self.host}:{self.port}", sock=s)
                else:
                    s.close()
        for p in [p for p in self.peers if p.closed]:
            for k, v in vars(p.counters).items():
                setattr(self.retired, k, getattr(self.retired, k) + v)
            if p.sock is not None:
                p.sock.close()
            self.peers.remove(p)

    def read(self, deadline_ns: int, handle) -> bool:
        """Parse what has arrived and handle(peer, message) each, until deadline_ns; False if cut short."""
        if self.kind in ("udpin", "udpout"):
            return self._read_udp(deadline_ns, handle)
        # Round-robin, a chunk per peer per turn, until every peer is drained or the time is up.
        pending = [p for p in self.peers if not p.closed]
        while pending:
            still = []
            for i, peer in enumerate(pending):
                if self.clock.monotonic_ns() >= deadline_ns:
                    for p in still + pending[i:]:   # each had data on its last turn: cut off with more waiting
                        p.counters.rx_throttled += 1
                    return False
                try:
                    data = peer.sock.recv(RX_CHUNK)
                except (BlockingIOError, InterruptedError):
                    continue
                except OSError:
                    peer.closed = True
                    continue
                if not data:   # the client hung up
                    peer.closed = True
                    continue
                _parse(peer, data, handle)
                still.append(peer)
            pending = still
        return True

    def _read_udp(self, deadline_ns: int, handle) -> bool:
        parsed: dict[int, int] = {}   # id(peer) -> bytes parsed this poll
        while self.clock.monotonic_ns() < deadline_ns:
            try:
                data, addr = self._sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return True
            except OSError:   # e.g. ICMP port unreachable on udpout
                return True
            peer = self._udp_peer(addr) if self.kind == "udpin" else self.peers[0]
            if peer is None:
                continue
            used = parsed.get(id(peer), 0)
            if used >= UDP_PEER_BYTES_PER_POLL:
                peer.counters.rx_throttled += 1
                continue
            parsed[id(peer)] = used + len(data)
            _parse(peer, data, handle)
        return False

    def close(self) -> None:
        for p in self.peers:
            p.flush()
            if p.sock is not None:
                p.sock.close()
        if self._sock is not None:
            self._sock.close()


def _parse(peer: Peer, data: bytes, handle) -> None:
    c = peer.counters
    c.rx_bytes += len(data)
    msgs = peer.mav.parse_buffer(data)
    if not msgs:
        return
    for m in msgs:
        kind = m.get_type()
        if kind == "BAD_DATA":
            reason = m.reason
            if reason == "Invalid signature":
                c.bad_signature += 1
            elif reason == "Bad prefix":
                # bytes, not runs: a run split across reads would count twice
                c.bad_prefix_bytes += len(m.data)
            elif "CRC" in reason:
                c.bad_crc += 1
            else:
                c.bad_frame += 1
        elif kind.startswith("UNKNOWN_"):
            c.unknown_msg += 1
        else:
            c.rx_frames += 1
            handle(peer, m)


class Tlog:
    """The standard .tlog: u64 big-endian microseconds since the epoch, then the frame.

    Opening it raises (a refusal at start); once running, a write or flush that fails (a full disk) drops
    the log, as ArduPilot stops logging and flies on: `failed` says why, `dropped` counts the frames not
    written, and the vehicle's links go on."""

    def __init__(self, path: str, clock=SYSTEM):
        self._f = open(path, "ab")
        self.path = path
        self.clock = clock
        self._next_flush = clock.monotonic() + 1.0
        self.failed: str | None = None
        self.dropped = 0

    def _fail(self, e: OSError) -> None:
        self.failed = f"{self.path}: {e.strerror or e}"
        try:
            self._f.close()
        except OSError:
            pass   # the buffer it could not flush is lost with the log

    def write(self, frame: bytes) -> None:
        if self.failed is not None:
            self.dropped += 1
            return
        try:
            self._f.write(struct.pack(">Q", self.clock.time_ns() // 1000) + frame)
        except OSError as e:
            self.dropped += 1
            self._fail(e)

    def maybe_flush(self) -> None:
        if self.failed is None and self.clock.monotonic() >= self._next_flush:
            self._next_flush = self.clock.monotonic() + 1.0
            try:
                self._f.flush()
            except OSError as e:
                self._fail(e)

    def close(self) -> None:
        if self.failed is None:
            try:
                self._f.flush()
                self._f.close()
            except OSError as e:
                self._fail(e)


class Endpoint:
    """All links of a vehicle: read with a time budget, send to one peer or all."""

    def __init__(self, urls: list[str], sysid: int, compid: int, tlog_path: str | None = None,
                 signing_key: bytes | None = None, clock=SYSTEM, signing_streams=None):
        """signing_streams: the vehicle's replay table, shared by every peer (bridge.mavlink_signing); None
        with a key: one of its own, in memory."""
        self.sysid, self.compid, self.signing_key, self.clock = sysid, compid, signing_key, clock
        if signing_key is not None and signing_streams is None:
            signing_streams = mavlink_signing.SigningStreams()
        self.signing_streams = signing_streams
        self.links = [Link(u, sysid, compid, signing_key, clock, signing_streams=signing_streams) for u in urls]
        self.tlog = Tlog(tlog_path, clock) if tlog_path else None
        self.budget_exhausted = 0
        self._rr = 0

    def attach(self, sock: socket.socket, name: str) -> None:
        """A link over a stream socket already connected to its peer (a socketpair end)."""
        self.links.append(Link(name, self.sysid, self.compid, self.signing_key, self.clock, connected=sock,
                               signing_streams=self.signing_streams))

    def peers(self) -> list[Peer]:
        return [p for link in self.links for p in link.peers if not p.closed]

    def poll(self, budget_ns: int, handle) -> None:
        """Read every link for at most budget_ns, calling handle(peer, message) for each message."""
        deadline = self.clock.monotonic_ns() + budget_ns
        if self.tlog is not None:
            inner = handle

            def handle(peer, m):
                self.tlog.write(bytes(m.get_msgbuf()))
                inner(peer, m)
        n = len(self.links)
        self._rr = (self._rr + 1) % max(n, 1)  # a flooding link must not always go first
        complete = True
        for i in range(n):
            link = self.links[(self._rr + i) % n]
            link.service()
            complete &= link.read(deadline, handle)
        if not complete:
            self.budget_exhausted += 1

    def send(self, peer: Peer, msg) -> None:
        buf = msg.pack(peer.mav)
        peer.mav.seq = (peer.mav.seq + 1) % 256
        peer.send_bytes(buf)
        if self.tlog is not None:
            self.tlog.write(buf)

    def broadcast(self, msg) -> None:
        for p in self.peers():
            self.send(p, msg)

    def flush(self) -> None:
        for p in self.peers():
            p.flush()
        if self.tlog is not None:
            self.tlog.maybe_flush()

    def counters(self) -> dict:
        total = PeerCounters()
        for link in self.links:
            for c in [link.retired] + [p.counters for p in link.peers]:
                for k, v in vars(c).items():
                    setattr(total, k, getattr(total, k) + v)
        return vars(total) | {"rx_budget_exhausted": self.budget_exhausted,
                              "refused_peers": sum(link.refused_peers for link in self.links),
                              "peers": {p.name: vars(p.counters).copy() for p in self.peers()},
                              "tlog": None if self.tlog is None else {"failed": self.tlog.failed,
                                                                      "dropped": self.tlog.dropped}}

    def close(self) -> None:
        for link in self.links:
            link.close()
        if self.tlog is not None:
            self.tlog.close()
