"""3.5 x 10^4 hostile frames at a hovering `sitl`, through its link layer (in lockstep: tools.flights.lockstep, the
bytes over a socketpair to sitl's own endpoint): nothing crashes, nothing non-finite is flown, every bad frame
is counted exactly. (10^6, in process: `python -m tools.bench.fuzz_bench`.)"""
from __future__ import annotations

from collections import Counter

import numpy as np

from tools.flights.lockstep import LockstepSitl
from tools.bench.mavlink_fuzz import chaos_stream, exact_stream

N_EXACT = 25_000
N_CHAOS = 5_000
N_FLOOD = 5_000


def counted(status: dict) -> Counter:
    c = Counter({f"links.{k}": v for k, v in status["links"].items() if isinstance(v, int)})
    c.update({f"rejected.{k}": v for k, v in status["mavlink"]["rejected"].items()})
    return c


def test_hostile_frames_are_counted_and_the_hover_holds():
    v = LockstepSitl(("--warmup", "0.5", "--scenario", "nominal"))
    m = v.client()
    v.arm_guided(m, {"LOCAL_POSITION_NED": 20.0, "ATTITUDE": 20.0})
    thrust = [0.6]

    def hover():  # the pilot's own stream: climb, then hold (q identity: level, nose north)
        m.mav.set_attitude_target_send(0, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, thrust[0])
        v.received(m)     # the pilot's link kept drained
        return True
    v.every(0.02, hover)
    v.advance(2.0)
    thrust[0] = 0.5
    v.advance(4.5)
    before = v.sitl.status()
    z0 = before["position_w"][2]
    assert z0 > 0.5
    rng = np.random.default_rng(7)
    expected = Counter()
    fuzzer = v.client(source_system=203)
    frames = bytearray()
    for counter, n, frame in exact_stream(rng, N_EXACT):
        expected[counter] += n
        frames += frame
    v.feed(fuzzer, bytes(frames))
    v.advance(0.01)
    mid = v.sitl.status()
    got = counted(mid) - counted(before)
    for k, n in expected.items():
        assert got[k] == n, (k, got[k], n)
    # Truncated and bit-flipped frames: each costs at least one counted error.
    v.feed(fuzzer, b"".join(chaos_stream(rng, N_CHAOS)))
    # A flood of valid setpoints, as fast as the link takes them.
    from pymavlink.dialects.v20 import ardupilotmega as mav2
    p = mav2.MAVLink(None, srcSystem=202, srcComponent=1)
    flood = bytearray()
    for _ in range(N_FLOOD):
        flood += mav2.MAVLink_set_attitude_target_message(0, 1, 1, 7, [1.0, 0, 0, 0], 0, 0, 0, 0.5).pack(p)
    v.feed(fuzzer, bytes(flood))
    v.advance(1.0)
    after = v.sitl.status()
    bad = ("links.bad_prefix_bytes", "links.bad_crc", "links.bad_frame", "links.unknown_msg")
    chaos_errors = sum((counted(after) - counted(mid))[k] for k in bad)
    assert chaos_errors >= N_CHAOS
    assert after["autopilot"]["setpoints"] - mid["autopilot"]["setpoints"] >= N_FLOOD
    # Hover held all along; nothing non-finite reached the wire.
    assert after["mode"] == "GUIDED_NOGPS" and after["armed"]
    assert all(np.isfinite(after["position_w"]))
    assert abs(after["position_w"][2] - z0) < 0.1
    assert after["mocap"]["encode_errors"] == 0
    # The loop's timing under this load is a benchmark's figure (`python -m tools.bench.mavlink_fuzz`,
    # `python -m tools.bench.bench_sitl_timing`), not a test's: it depends on what else the machine runs.
