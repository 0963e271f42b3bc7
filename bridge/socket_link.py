"""A MAVLink connection over a stream socket that is already connected (one end of a socketpair).

The lockstep pipeline (tools.flights.lockstep) joins `outer-loop`'s Commander, or
any pymavlink client, to `sitl`'s endpoint with a socketpair: the bytes are
the real frames, delivered by the kernel before send() returns (a Unix
stream socket has no network stack to schedule), so a run does not depend
on when a loopback TCP segment happens to be processed. This class gives
pymavlink's mavfile API on it, as mavutil's TCP connection does on a socket
it connects itself.
"""
from __future__ import annotations

import socket

from bridge.mavlink_v2 import mavutil


class SocketConnection(mavutil.mavfile):
    def __init__(self, sock: socket.socket, name: str, source_system: int = 255, source_component: int = 0):
        sock.setblocking(False)
        self.port = sock
        super().__init__(sock.fileno(), name, source_system=source_system, source_component=source_component)

    def recv(self, n=None) -> bytes:
        try:
            return self.port.recv(n or 65536)
        except (BlockingIOError, InterruptedError):
            return b""

    def write(self, buf) -> None:
        try:
            self.port.sendall(bytes(buf))
        except OSError:
            self.portdead = True   # the other end is gone; the reader sees the close

    def close(self) -> None:
        self.port.close()
