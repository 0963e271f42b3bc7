"""sitl's MAVLink side in one process, no sockets (for tests and the fuzz benchmark): the simulation,
the real server, a capturing link.

Frames go in as bytes through a real pymavlink parser (as the link layer
parses them) and every reply is packed as the link would pack it, so a reply
that cannot be encoded fails here as it would on the wire. Time advances only
when the test steps the simulation.
"""
from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mav2  # noqa: E402

from bridge.mavlink_endpoint import Peer, _new_parser, _parse  # noqa: E402
from sitl.simulation import Simulation  # noqa: E402
from bridge.frames import LAB_ORIGIN  # noqa: E402
from sitl.mavlink_server import MavlinkServer  # noqa: E402
from sitl.scenario import load_scenario  # noqa: E402
from sitl.telemetry import Origin, Telemetry  # noqa: E402
from sitl.vehicle_profile import load_profile  # noqa: E402

SYSID = 1


class CaptureEndpoint:
    """The three calls the server makes on its endpoint; sent frames are packed, then decoded back."""

    def __init__(self):
        self.peer = Peer("test", _new_parser(SYSID, 1))
        self.sent: list = []
        self._reader = mav2.MAVLink(None)
        self._reader.robust_parsing = True

    def peers(self):
        return [self.peer]

    def send(self, peer, msg) -> None:
        buf = msg.pack(peer.mav)
        peer.mav.seq = (peer.mav.seq + 1) % 256
        self.sent.extend(self._reader.parse_buffer(bytes(buf)) or [])

    def broadcast(self, msg) -> None:
        self.send(self.peer, msg)

    def take(self, kind: str | None = None) -> list:
        out = [m for m in self.sent if kind is None or m.get_type() == kind]
        self.sent.clear()
        return out


class InProcessSitl:
    """profile and scenario: names (or files) as sitl takes them, or loaded ones."""

    def __init__(self, scenario="nominal", warmup_s: float = 0.0, seed: int = 0, profile="qball2"):
        profile = load_profile(profile) if isinstance(profile, str) else profile
        scenario = load_scenario(scenario) if isinstance(scenario, str) else scenario
        self.sim = Simulation(profile, scenario, seed, SYSID, warmup_s=warmup_s)
        self.ep = CaptureEndpoint()
        self.server = MavlinkServer(self.sim, self.ep, Telemetry(self.sim, Origin(*LAB_ORIGIN), uid=1), SYSID)
        self.client = mav2.MAVLink(None, srcSystem=255, srcComponent=190)

    def feed(self, data: bytes) -> None:
        """Bytes from the client, parsed and handled as the link layer does."""
        _parse(self.ep.peer, data, self.server.handle)

    def send(self, msg) -> list:
        """One message from the client; returns what the vehicle answered."""
        buf = msg.pack(self.client)
        self.client.seq = (self.client.seq + 1) % 256
        self.feed(bytes(buf))
        return self.ep.take()

    def command(self, cmd: int, *params: float) -> list:
        p = list(params) + [0.0] * (7 - len(params))
        return self.send(mav2.MAVLink_command_long_message(SYSID, 1, cmd, 0, *p))

    def step(self, seconds: float) -> None:
        for _ in range(int(round(seconds / self.sim.dt))):
            self.sim.step()
            self.server.send_streams()
