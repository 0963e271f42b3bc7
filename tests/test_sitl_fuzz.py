"""3.5 x 10^4 hostile frames at a hovering `sitl` over TCP: nothing crashes, nothing non-finite is flown, every
bad frame is counted exactly. (10^6, in process: `python -m tools.fuzz_bench`.)"""
from __future__ import annotations

import json
import socket
import threading
import time
from collections import Counter

import numpy as np

from bridge.keys import VehicleKeys
from bridge.zenoh_session import ZenohFlags, open_session
from tests.sitl_harness import arm_with_retries, report, set_interval, set_mode, sitl
from tools.mavlink_fuzz import chaos_stream, exact_stream

N_EXACT = 25_000
N_CHAOS = 5_000
N_FLOOD = 5_000


class StatusWatch:
    """The vehicle's status key, from a second Zenoh peer."""

    def __init__(self, endpoint: str):
        self.latest = None
        self.session = open_session(ZenohFlags(listen=(), connect=(endpoint,)))
        self.sub = self.session.declare_subscriber(VehicleKeys().sitl_status, self._on)

    def _on(self, sample):
        self.latest = json.loads(sample.payload.to_bytes())

    def settled(self, peer: str, rx_bytes: int, timeout: float = 120.0) -> dict:
        """The status once the vehicle has parsed all rx_bytes sent by peer."""
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            time.sleep(0.2)
            s = self.latest
            if s is not None and s["links"]["peers"].get(peer, {}).get("rx_bytes", -1) >= rx_bytes:
                time.sleep(1.1)   # the next status, so what was parsed has been acted on
                return self.latest
        raise AssertionError(f"the vehicle never caught up with {peer}'s {rx_bytes} bytes: {self.latest}")

    def close(self):
        self.sub.undeclare()
        self.session.close()


def counted(status: dict) -> Counter:
    c = Counter({f"links.{k}": v for k, v in status["links"].items() if isinstance(v, int)})
    c.update({f"rejected.{k}": v for k, v in status["mavlink"]["rejected"].items()})
    return c


def test_hostile_frames_are_counted_and_the_hover_holds(tmp_path):
    with sitl(tmp_path, "--warmup", "0.5", "--report", str(tmp_path / "r.json")) as v:
        m = v.connect()
        set_interval(m, "LOCAL_POSITION_NED", 20)
        set_interval(m, "ATTITUDE", 20)
        set_mode(m, "GUIDED_NOGPS")
        arm_with_retries(m)
        stop = threading.Event()
        thrust = [0.6]

        def hover():  # the pilot's own stream: climb, then hold (q identity: level, nose north)
            while not stop.is_set():
                m.mav.set_attitude_target_send(0, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, thrust[0])
                time.sleep(0.02)
        pilot = threading.Thread(target=hover, daemon=True)
        pilot.start()
        time.sleep(2.0)
        thrust[0] = 0.5
        time.sleep(3.0)
        watch = StatusWatch(v.zenoh_endpoint)
        try:
            time.sleep(1.5)
            before = watch.latest
            z0 = before["position_w"][2]
            assert z0 > 0.5

            rng = np.random.default_rng(7)
            expected = Counter()
            sent = 0
            with socket.create_connection(("127.0.0.1", v.mavlink_port)) as s:
                peer = "tcpin:%s:%d" % s.getsockname()
                n_bytes = 0
                chunk = bytearray()
                for counter, n, frame in exact_stream(rng, N_EXACT):
                    expected[counter] += n
                    chunk += frame
                    sent += 1
                    if len(chunk) > 65536:
                        s.sendall(chunk)
                        n_bytes += len(chunk)
                        chunk.clear()
                s.sendall(chunk)
                n_bytes += len(chunk)
                mid = watch.settled(peer, n_bytes)
                got = counted(mid) - counted(before)
                for k, n in expected.items():
                    assert got[k] == n, (k, got[k], n)

                # Truncated and bit-flipped frames: each costs at least one counted error.
                chaos = b"".join(chaos_stream(rng, N_CHAOS))
                s.sendall(chaos)
                n_bytes += len(chaos)
                sent += N_CHAOS
                # A flood of valid setpoints, as fast as the socket takes them.
                from pymavlink.dialects.v20 import ardupilotmega as mav2
                p = mav2.MAVLink(None, srcSystem=202, srcComponent=1)
                flood = bytearray()
                for _ in range(N_FLOOD):
                    flood += mav2.MAVLink_set_attitude_target_message(0, 1, 1, 7, [1.0, 0, 0, 0], 0, 0, 0, 0.5).pack(p)
                s.sendall(flood)
                n_bytes += len(flood)
                sent += N_FLOOD
                after = watch.settled(peer, n_bytes)
            bad = ("links.bad_prefix_bytes", "links.bad_crc", "links.bad_frame", "links.unknown_msg")
            chaos_errors = sum((counted(after) - counted(mid))[k] for k in bad)
            assert chaos_errors >= N_CHAOS
            assert after["autopilot"]["setpoints"] - mid["autopilot"]["setpoints"] >= N_FLOOD
            assert sent == N_EXACT + N_CHAOS + N_FLOOD

            # Hover held all along; nothing non-finite reached the wire.
            assert after["mode"] == "GUIDED_NOGPS" and after["armed"]
            assert all(np.isfinite(after["position_w"]))
            assert abs(after["position_w"][2] - z0) < 0.1
            assert after["mocap"]["encode_errors"] == 0
        finally:
            watch.close()
            stop.set()
            pilot.join()
        assert v.stop() == 0
    # The loop's timing under this load is a benchmark's figure (`python -m tools.mavlink_fuzz`,
    # `python -m tools.bench_sitl_timing`), not a test's: it depends on what else the machine runs.
    rep = report(tmp_path / "r.json")
    assert rep["timing"]["samples"] > 0
