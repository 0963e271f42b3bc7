"""An OptiTrack NatNet server in unicast, so the mocap bridge reads `sitl` exactly as it reads Motive.

The wire format follows NaturalPoint's published NatNet SDK (PacketClient.cpp,
NatNetTypes.h), bitstream version 3.1 (Motive 2.x): every packet is a uint16
message id, a uint16 byte count of what follows, then the body, all little
endian.

- NAT_CONNECT (0) from a client -> NAT_SERVERINFO (1): application name [256],
  application version [4], NatNet version [4], and since 3.0 the high
  resolution clock frequency (uint64), the data port (uint16), a multicast
  flag and group address; the client is then sent every frame until it
  disconnects (NAT_DISCONNECT, 9) or stops sending NAT_KEEPALIVE (10) for
  CLIENT_TIMEOUT_S (unicast clients must keep alive, as with Motive).
- NAT_REQUEST_MODELDEF (4) -> NAT_MODELDEF (5): the rigid bodies' names and ids.
- NAT_FRAMEOFDATA (7), per frame: frame number; marker sets (0); unlabeled
  markers (0); rigid bodies (id, position, quaternion x y z w, mean marker
  error, params bit 0 = tracked); skeletons (0); labeled markers (0); force
  plates (0); devices (0); then timecode, timecode subframe, timestamp [s],
  the high-resolution stamps of mid-exposure, data received and transmit, and
  the frame params.
- NAT_REQUEST (2, a command string) -> NAT_RESPONSE (3) with a 4-byte result
  of 1 (not supported): this server streams and does nothing else.

Positions are in metres in the mocap system's axes (Y-up by default, as
Motive streams; Z-up on request), so the bridge's axis conversion is exercised
as with the real system. Frames go to each client's address from the command
socket: one loopback socket, no multicast.
"""
from __future__ import annotations

import socket
import struct
from dataclasses import dataclass

NAT_CONNECT, NAT_SERVERINFO, NAT_REQUEST, NAT_RESPONSE = 0, 1, 2, 3
NAT_REQUEST_MODELDEF, NAT_MODELDEF, NAT_REQUEST_FRAMEOFDATA, NAT_FRAMEOFDATA = 4, 5, 6, 7
NAT_MESSAGESTRING, NAT_DISCONNECT, NAT_KEEPALIVE, NAT_UNRECOGNIZED_REQUEST = 8, 9, 10, 100

NATNET_VERSION = (3, 1, 0, 0)
APP_NAME = b"QBall2 SITL (NatNet)"
APP_VERSION = (2, 3, 0, 0)
CLOCK_HZ = 1_000_000_000        # the stamps are the host's CLOCK_MONOTONIC in ns
DATASET_RIGID_BODY = 1
CLIENT_TIMEOUT_S = 5.0
MAX_CLIENTS = 8            # unicast clients served at once (a lab has one or two)
TRACKED = 0x01


def _packet(message_id: int, body: bytes) -> bytes:
    return struct.pack("<HH", message_id, len(body)) + body


def server_info(data_port: int) -> bytes:
    body = (APP_NAME.ljust(256, b"\0") + bytes(APP_VERSION) + bytes(NATNET_VERSION)
            + struct.pack("<QHB4B", CLOCK_HZ, data_port, 0, 0, 0, 0, 0))
    return _packet(NAT_SERVERINFO, body)


def model_def(bodies: list[tuple[str, int]]) -> bytes:
    """Rigid body descriptions (3.x: name, id, parent id, offset, no markers)."""
    body = struct.pack("<I", len(bodies))
    for name, body_id in bodies:
        body += struct.pack("<I", DATASET_RIGID_BODY) + name.encode() + b"\0"
        body += struct.pack("<iI3fI", body_id, 0xFFFFFFFF, 0.0, 0.0, 0.0, 0)
    return _packet(NAT_MODELDEF, body)


@dataclass(frozen=True)
class BodySample:
    body_id: int
    position: tuple[float, float, float]        # mocap axes [m]
    quaternion_xyzw: tuple[float, float, float, float]
    tracked: bool = True
    marker_error_m: float = 0.0


def frame_of_data(frame_number: int, bodies: list[BodySample], timestamp_s: float,
                  stamp_mid_exposure: int, stamp_data_received: int, stamp_transmit: int) -> bytes:
    body = struct.pack("<III", frame_number & 0xFFFFFFFF, 0, 0)     # frame, marker sets, unlabeled markers
    body += struct.pack("<I", len(bodies))
    for b in bodies:
        body += struct.pack("<I3f4ffH", b.body_id, *b.position, *b.quaternion_xyzw, b.marker_error_m,
                            TRACKED if b.tracked else 0)
    body += struct.pack("<IIII", 0, 0, 0, 0)                         # skeletons, labeled, plates, devices
    body += struct.pack("<IIdQQQH", 0, 0, timestamp_s, stamp_mid_exposure, stamp_data_received,
                        stamp_transmit, 0)
    return _packet(NAT_FRAMEOFDATA, body)


class NatNetServer:
    """Non-blocking: poll() answers requests, send_frame() streams to every live client."""

    def __init__(self, host: str, command_port: int, bodies: list[tuple[str, int]], clock):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, command_port))
        self.sock.setblocking(False)
        self.bodies = bodies
        self.clock = clock                       # seconds, for client time-outs
        self.clients: dict[tuple, float] = {}    # address -> last heard
        self.counts = {"connects": 0, "requests": 0, "frames_sent": 0, "bad_packets": 0, "timeouts": 0,
                       "refused_clients": 0}

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def poll(self) -> None:
        now = self.clock()
        while True:
            try:
                data, addr = self.sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self.counts["bad_packets"] += 1
                break
            if len(data) < 4:
                self.counts["bad_packets"] += 1
                continue
            message_id, size = struct.unpack_from("<HH", data)
            if size != len(data) - 4:
                self.counts["bad_packets"] += 1
                continue
            self._handle(message_id, data[4:], addr, now)
        for addr, seen in list(self.clients.items()):
            if now - seen > CLIENT_TIMEOUT_S:
                del self.clients[addr]
                self.counts["timeouts"] += 1

    def _handle(self, message_id: int, body: bytes, addr, now: float) -> None:
        if message_id == NAT_CONNECT:
            if addr not in self.clients and len(self.clients) >= MAX_CLIENTS:
                self.counts["refused_clients"] += 1   # a spoofed-address storm must not grow the table
                return
            self.clients[addr] = now
            self.counts["connects"] += 1
            self._send(server_info(self.port), addr)
        elif message_id == NAT_KEEPALIVE:
            if addr in self.clients:
                self.clients[addr] = now
        elif message_id == NAT_DISCONNECT:
            self.clients.pop(addr, None)
        elif message_id == NAT_REQUEST_MODELDEF:
            self.counts["requests"] += 1
            self._send(model_def(self.bodies), addr)
        elif message_id == NAT_REQUEST:
            self.counts["requests"] += 1
            self._send(_packet(NAT_RESPONSE, struct.pack("<i", 1)), addr)
        else:
            self.counts["requests"] += 1
            self._send(_packet(NAT_UNRECOGNIZED_REQUEST, b""), addr)

    def send_frame(self, packet: bytes) -> None:
        for addr in list(self.clients):
            self._send(packet, addr)
            self.counts["frames_sent"] += 1

    def _send(self, packet: bytes, addr) -> None:
        try:
            self.sock.sendto(packet, addr)
        except OSError:        # a client gone away: it times out like any other
            pass

    def close(self) -> None:
        self.sock.close()
