"""A flooding MAVLink client gets its fair share of the read budget and no more (bridge.mavlink_endpoint)."""
from __future__ import annotations

import socket
import threading
import time
from collections import Counter

from pymavlink.dialects.v20 import ardupilotmega as M

from bridge.mavlink_endpoint import UDP_PEER_BYTES_PER_POLL, Endpoint
from tests.sitl_harness import free_port


def _setpoints(sysid: int, n: int) -> bytes:
    mav = M.MAVLink(None, srcSystem=sysid, srcComponent=1)
    out = bytearray()
    for i in range(n):
        out += M.MAVLink_set_attitude_target_message(i, 1, 1, 7, [1.0, 0, 0, 0], 0, 0, 0, 0.5).pack(mav)
        mav.seq = (mav.seq + 1) % 256
    return bytes(out)


def _poll_until(ep: Endpoint, done, polls: int, budget_ns: int = 1_000_000) -> Counter:
    handled = Counter()
    for _ in range(polls):
        ep.poll(budget_ns, lambda peer, m: handled.update([m.get_srcSystem()]))
        if done(handled):
            break
    return handled


def test_a_tcp_flooder_that_connected_first_does_not_starve_the_other_client():
    port = free_port()
    ep = Endpoint([f"tcpin:127.0.0.1:{port}"], 1, 1)
    flooder = socket.create_connection(("127.0.0.1", port))
    honest = socket.create_connection(("127.0.0.1", port))
    flood = _setpoints(202, 40_000)     # ~2 MB: far more than a poll can parse
    pump = threading.Thread(target=lambda: flooder.sendall(flood), daemon=True)
    try:
        ep.poll(0, lambda *a: None)     # accept both, the flooder first
        flooder_name = "tcpin:%s:%d" % flooder.getsockname()
        assert ep.peers()[0].name == flooder_name
        pump.start()
        time.sleep(0.2)                 # the flood fills the socket buffers
        honest.sendall(_setpoints(7, 10))
        time.sleep(0.05)
        handled = _poll_until(ep, lambda h: False, polls=20)
        assert handled[7] == 10, handled          # today: 0 (the flooder took every poll's budget)
        assert handled[202] < 40_000              # the flood is still being worked through
        flooder_peer = next(p for p in ep.peers() if p.name == flooder_name)
        assert flooder_peer.counters.rx_throttled > 0
    finally:
        flooder.close()
        honest.close()
        ep.close()
        pump.join(5)


def test_a_udp_flooder_is_cut_off_at_its_share_per_poll_and_counted():
    port = free_port()
    ep = Endpoint([f"udpin:127.0.0.1:{port}"], 1, 1)
    flooder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    honest = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        frame = _setpoints(202, 1)
        for _ in range(2 * UDP_PEER_BYTES_PER_POLL // len(frame)):
            flooder.sendto(frame, ("127.0.0.1", port))
        honest.sendto(_setpoints(7, 1), ("127.0.0.1", port))
        time.sleep(0.05)
        handled = Counter()
        ep.poll(1_000_000_000, lambda peer, m: handled.update([m.get_srcSystem()]))
        assert handled[7] == 1
        assert handled[202] * len(frame) <= UDP_PEER_BYTES_PER_POLL + len(frame)
        assert ep.counters()["rx_throttled"] > 0
    finally:
        flooder.close()
        honest.close()
        ep.close()
