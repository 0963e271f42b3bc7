"""bridge: the pose codec, key expressions, and Zenoh sessions between two real peers on loopback."""
from __future__ import annotations

import argparse
import json
import struct
import threading
import time

import numpy as np
import pytest

from bridge import pose_codec as pc
from bridge.keys import VehicleKeys
from bridge.zenoh_session import ZenohFlags, add_zenoh_args, flags_from_args, open_session, zenoh_config
from tools.flights.live_experiment import free_port


def pose(seq=7, t=12.5):
    q = np.array([0.9, 0.1, -0.2, 0.3])
    return pc.Pose(seq, t, np.array([0.5, -1.25, 1.0]), q / np.linalg.norm(q), source_id=3,
                   publish_time_ns=1_700_000_000_123_456_789)


def test_round_trip_and_documented_layout():
    p = pose()
    raw = pc.encode(p)
    assert len(raw) == pc.SIZE == 88
    # offsets as documented in the module
    assert raw[0:4] == b"QPOS" and raw[4] == 1 and raw[5] == pc.FRAME_WORLD_FLU
    assert struct.unpack_from("<I", raw, 8)[0] == 7
    assert struct.unpack_from("<I", raw, 12)[0] == 3
    assert struct.unpack_from("<d", raw, 16)[0] == 12.5
    assert struct.unpack_from("<Q", raw, 24)[0] == 1_700_000_000_123_456_789
    assert struct.unpack_from("<3d", raw, 32) == (0.5, -1.25, 1.0)
    assert np.allclose(struct.unpack_from("<4d", raw, 56), p.quaternion)
    back = pc.decode(raw)
    assert back.seq == 7 and back.capture_time_s == 12.5 and back.source_id == 3
    assert np.array_equal(back.position, p.position)
    assert np.allclose(back.quaternion, p.quaternion, atol=1e-15)
    assert not back.is_truth


def _patch(raw: bytes, fmt: str, offset: int, *values) -> bytes:
    b = bytearray(raw)
    struct.pack_into(fmt, b, offset, *values)
    return bytes(b)


@pytest.mark.parametrize("mutate, reason", [
    (lambda r: r[:-1], "87 bytes"),
    (lambda r: r + b"\0", "89 bytes"),
    (lambda r: b"XPOS" + r[4:], "bad magic"),
    (lambda r: _patch(r, "<B", 4, 2), "version 2 is not supported"),
    (lambda r: _patch(r, "<B", 5, 9), "unknown frame"),
    (lambda r: _patch(r, "<d", 32, float("nan")), "non-finite"),
    (lambda r: _patch(r, "<d", 16, float("inf")), "non-finite"),
    (lambda r: _patch(r, "<d", 40, 2e4), "out of range"),
    (lambda r: _patch(r, "<4d", 56, 1.0, 0.1, 0.0, 0.0), "norm"),
])
def test_malformed_payloads_are_refused_with_a_reason(mutate, reason):
    with pytest.raises(pc.PoseDecodeError, match=reason):
        pc.decode(mutate(pc.encode(pose())))


def test_random_bytes_only_ever_raise_pose_decode_error():
    rng = np.random.default_rng(0)
    good = pc.encode(pose())
    refused = 0
    for _ in range(20_000):
        if rng.random() < 0.5:
            raw = rng.bytes(int(rng.integers(0, 200)))
        else:  # flip a few bytes of a valid message
            b = bytearray(good)
            for i in rng.integers(0, len(b), int(rng.integers(1, 4))):
                b[i] = int(rng.integers(0, 256))
            raw = bytes(b)
        try:
            p = pc.decode(raw)
            assert np.isfinite(p.position).all() and abs(np.linalg.norm(p.quaternion) - 1) < 1e-12
        except pc.PoseDecodeError:
            refused += 1
    assert refused > 10_000


def test_encoder_refuses_non_finite():
    p = pose()
    with pytest.raises(ValueError):
        pc.encode(pc.Pose(1, float("nan"), p.position, p.quaternion))


def test_keys_are_per_vehicle_and_refuse_wildcards():
    a, b = VehicleKeys("qb1"), VehicleKeys("qb2", prefix="lab7")
    assert a.mocap_pose == "qball/qb1/mocap/pose"
    assert b.truth_pose == "lab7/qb2/truth/pose"
    assert a.telemetry("attitude") == "qball/qb1/telemetry/attitude"
    for bad in ("*", "qb/**", "a b", "", "x//y", "$z"):
        with pytest.raises(ValueError):
            VehicleKeys(bad)


def test_flags_default_to_loopback_and_multicast_off():
    ap = argparse.ArgumentParser()
    add_zenoh_args(ap)
    flags = flags_from_args(ap.parse_args([]))
    assert flags.listen == ("tcp/127.0.0.1:7447",) and flags.connect == ()
    cfg = zenoh_config(flags)
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    assert json.loads(cfg.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]
    flags = flags_from_args(ap.parse_args(["--zenoh-connect", "tcp/127.0.0.1:9000", "--zenoh-listen", "tcp/127.0.0.1:9001"]))
    assert flags.connect == ("tcp/127.0.0.1:9000",) and flags.listen == ("tcp/127.0.0.1:9001",)


def test_two_peers_on_loopback_exchange_every_pose_in_order():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    keys = VehicleKeys("test_vehicle", prefix=f"t{free_port()}")
    pub_session = open_session(ZenohFlags(listen=(endpoint,)))
    sub_session = open_session(ZenohFlags(listen=(), connect=(endpoint,)))
    try:
        got, bad = [], []
        done = threading.Event()
        n = 300

        def on_sample(sample):
            try:
                got.append(pc.decode(bytes(sample.payload.to_bytes())))
            except pc.PoseDecodeError as exc:
                bad.append(str(exc))
            if len(got) + len(bad) >= n + 1:
                done.set()

        sub = sub_session.declare_subscriber(keys.mocap_pose, on_sample)
        pub = pub_session.declare_publisher(keys.mocap_pose)
        deadline = time.monotonic() + 10
        while not sub_session.info.peers_zid() and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(0.3)  # let the subscription propagate to the publisher's side
        for k in range(n):
            pub.put(pc.encode(pose(seq=k, t=k / 30.0)))
        pub.put(b"not a pose")
        assert done.wait(10), f"received {len(got)} poses and {len(bad)} bad payloads"
        assert [p.seq for p in got] == list(range(n))
        assert np.allclose([p.capture_time_s for p in got], np.arange(n) / 30.0)
        assert bad == ["pose payload is 10 bytes, expected 88"]
        sub.undeclare()
        pub.undeclare()
    finally:
        sub_session.close()
        pub_session.close()


@pytest.mark.parametrize("listen", ["tcp/0.0.0.0:7447", "tcp/[::]:7447"])   # wildcards: each must be refused
def test_a_zenoh_session_never_listens_on_every_interface(tmp_path, listen):
    from bridge.zenoh_session import ZenohFlags, ZenohSetupError, open_session

    with pytest.raises(ZenohSetupError, match="every interface"):
        open_session(ZenohFlags(listen=(listen,)))
    cfg = tmp_path / "z.json5"
    cfg.write_text('{mode: "peer", /* no endpoints: zenoh would listen everywhere */ }')
    s = open_session(ZenohFlags(config_file=str(cfg)))      # the file left it out: set to nothing, not zenoh's
    s.close()
    cfg.write_text(f'{{mode: "peer", listen: {{endpoints: ["{listen}"]}}}}')
    with pytest.raises(ZenohSetupError, match="every interface"):
        open_session(ZenohFlags(config_file=str(cfg)))
