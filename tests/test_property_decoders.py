"""Property-based tests (hypothesis) of every decoder that takes outside input (issue 12): whatever arrives,
nothing raises but the decoder's own refusal, nothing non-finite gets through, nothing locks a stream out."""
from __future__ import annotations

import math
import os
import socket
import struct
import tempfile
import tomllib
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bridge import pose_codec as pc
from bridge.config import ConfigError
from bridge.impairment import load_impairment
from bridge.lab.mocap_stream import BodyFrame, MocapConverter
from bridge.natnet_server import NatNetServer
from bridge.lab.telemetry_bridge import DEFAULT_COMMANDS, DEFAULT_MESSAGES, command_verdict
from outer_loop.laws import Law
from outer_loop.pose_input import PoseInput
from sitl.inprocess import InProcessSitl
from sitl.scenario import load_scenario
from sitl.vehicle_profile import load_profile
from tools.bench.mavlink_fuzz import HANDLED, M

# PROPERTY_EXAMPLES=3000 for a thorough search by hand; the suite's default keeps each test to seconds.
EXAMPLES = int(os.environ.get("PROPERTY_EXAMPLES", "150"))
SETTINGS = settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
INT_RANGE = {"uint8_t": (0, 255), "int8_t": (-128, 127), "uint16_t": (0, 65535), "int16_t": (-32768, 32767),
             "uint32_t": (0, 2**32 - 1), "int32_t": (-2**31, 2**31 - 1), "uint64_t": (0, 2**64 - 1),
             "int64_t": (-2**63, 2**63 - 1)}


def _field(ftype: str):
    if ftype == "char":
        return st.binary(max_size=16)
    if ftype in ("float", "double"):
        return st.floats(width=32 if ftype == "float" else 64)
    return st.integers(*INT_RANGE[ftype])


@st.composite
def mavlink_messages(draw, kinds=HANDLED):
    cls = getattr(M, f"MAVLink_{draw(st.sampled_from(kinds)).lower()}_message")
    args = []
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        length = cls.array_lengths[cls.ordered_fieldnames.index(name)]
        if name == "target_system":
            args.append(draw(st.sampled_from([0, 1, 1, 1, 2])))
        elif name == "command":
            args.append(draw(st.sampled_from([400, 176, 21, 22, 510, 511, 512, 520, 0]) | st.integers(0, 65535)))
        elif length and ftype != "char":
            args.append(draw(st.lists(_field(ftype), min_size=length, max_size=length)))
        else:
            args.append(draw(_field(ftype)))
    return cls(*args)


VEHICLE = InProcessSitl("lab", warmup_s=0.0)


@SETTINGS
@given(st.lists(mavlink_messages(), min_size=1, max_size=20))
def test_sitl_handles_any_well_formed_message_without_an_error_and_stays_finite(msgs):
    for m in msgs:
        VEHICLE.send(m)
    VEHICLE.step(0.01)
    assert not any(r.startswith("handler_error") for r in VEHICLE.server.rejected), VEHICLE.server.rejected
    assert np.all(np.isfinite(VEHICLE.sim.vehicle.x)) and np.all(np.isfinite(VEHICLE.sim.cmd))


@SETTINGS
@given(mavlink_messages(kinds=HANDLED + ("SET_MODE", "PARAM_SET")))
def test_the_telemetry_bridge_lets_through_only_its_allow_list(msg):
    verdict = command_verdict(msg, 1)
    if verdict is None:
        assert msg.get_type() in DEFAULT_MESSAGES
        if msg.get_type() in ("COMMAND_LONG", "COMMAND_INT"):
            assert msg.command in DEFAULT_COMMANDS


REASONS = {"size", "magic", "version", "frame", "non_finite", "position_range", "quaternion_norm"}


def _valid_layout():
    f64 = st.floats(width=64)
    return st.builds(lambda *v: struct.pack("<4sBBHIIdQ3d4d", pc.MAGIC, pc.VERSION, *v),
                     st.integers(0, 255), st.integers(0, 65535), st.integers(0, 2**32 - 1), st.integers(0, 2**32 - 1),
                     f64, st.integers(0, 2**64 - 1), f64, f64, f64, f64, f64, f64, f64)


@SETTINGS
@given(st.binary(max_size=120) | _valid_layout())
def test_the_pose_codec_refuses_with_a_fixed_reason_or_decodes_a_sane_pose(payload):
    try:
        pose = pc.decode(payload)
    except pc.PoseDecodeError as e:
        assert e.reason in REASONS
        return
    assert math.isfinite(pose.capture_time_s) and np.all(np.isfinite(pose.position))
    assert np.max(np.abs(pose.position)) <= 1e4 and abs(np.linalg.norm(pose.quaternion) - 1.0) < 1e-9
    again = pc.decode(pc.encode(pose))
    assert again.seq == pose.seq and np.allclose(again.position, pose.position)


@SETTINGS
@given(st.binary(max_size=120) | _valid_layout(), st.floats(-1e12, 1e12))
def test_pose_input_never_raises_and_admits_only_what_it_can_age(payload, t_rx):
    pi = PoseInput(report=lambda text: None)
    got = pi.admit(payload, t_rx)
    assert pi.received == 1 and pi.accepted + sum(pi.rejected.values()) == 1
    assert set(pi.rejected) <= REASONS | {"truth_pose", "tracking_invalid", "other_source", "capture_in_future",
                                          "too_old", "bad_stamps"}
    if got is not None:
        capture, pose, _ = got
        assert t_rx - pi.max_age_s <= capture <= t_rx and all(math.isfinite(v) for v in pose)


finite = st.floats(-1e6, 1e6)
frames_st = st.builds(BodyFrame, st.integers(-2**31, 2**31), st.floats(), st.integers(-2**63, 2**63),
                      st.integers(-2**63, 2**63), st.integers(0, 10), st.tuples(st.floats(), st.floats(), st.floats()),
                      st.tuples(st.floats(), st.floats(), st.floats(), st.floats()), st.booleans())


def _genuine(k: int) -> BodyFrame:
    # 120 Hz, stamps on a 1 MHz clock, 5 ms server latency, at rest 1 m up (y-up axes)
    t = 10.0 + k / 120.0
    return BodyFrame(1000 + k, t, int(t * 1e6), int(t * 1e6) + 5000, 1, (0.1, 1.0, 0.2), (0.0, 0.0, 0.0, 1.0), True)


@SETTINGS
@given(st.lists(frames_st, max_size=5), st.integers(5, 30))
def test_no_hostile_frame_locks_the_mocap_stream_out_and_every_pose_out_encodes(hostile, at):
    c = MocapConverter("y-up", clock_hz=1e6)
    genuine = [_genuine(k) for k in range(60)]
    stream = genuine[:at] + hostile + genuine[at:]
    out = [c.pose_of(f, 100.0 + i * 0.01) for i, f in enumerate(stream)]
    for p in out:
        if p is not None:
            assert pc.decode(pc.encode(p)).seq == p.seq
    after = out[at + len(hostile):]
    assert sum(p is not None for p in after[5:]) >= len(after) - 5 - len(hostile)


@settings(max_examples=max(20, EXAMPLES // 2), deadline=None)
@given(st.binary(max_size=600))
def test_the_natnet_server_answers_or_counts_any_datagram(datagram):
    server = NatNetServer("127.0.0.1", 0, [("qball2", 1)], clock=lambda: 0.0)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(datagram, ("127.0.0.1", server.port))
        before = dict(server.counts)
        for _ in range(50):
            server.poll()
            if server.counts != before:
                break
    server.close()
    assert sum(server.counts.values()) >= 1 or len(datagram) == 0


ROOT = Path(__file__).resolve().parents[1]
FILES = {"scenario": (ROOT / "sitl/scenarios/lab.toml", load_scenario),
         "profile": (ROOT / "bridge/vehicles/qball2.toml", load_profile),
         "impairment": (ROOT / "bridge/impairments/poor_wifi.toml", load_impairment),
         "gains": (ROOT / "outer_loop/gains/grnn_stable.toml", lambda p: Law(p, np.random.default_rng(0)))}


def _leaves(table, prefix=()):
    for k, v in table.items():
        if isinstance(v, dict):
            yield from _leaves(v, prefix + (k,))
        else:
            yield prefix + (k,)


def _toml(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf") if math.isinf(value) else repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return str(value)


def _dump(table, prefix="") -> str:
    plain = "".join(f"{k} = {_toml(v)}\n" for k, v in table.items() if not isinstance(v, dict))
    nested = "".join(_dump(v, f"{prefix}{k}.") for k, v in table.items() if isinstance(v, dict))
    head = f"[{prefix[:-1]}]\n" if prefix and plain else ""
    return head + plain + nested


values = st.one_of(st.floats(), st.integers(-2**70, 2**70), st.text(max_size=8), st.booleans(),
                   st.lists(st.floats() | st.integers(-10, 10), max_size=5))


@settings(max_examples=max(20, EXAMPLES // 2), deadline=None)
@given(st.sampled_from(sorted(FILES)), st.data())
def test_a_config_file_with_any_value_anywhere_loads_or_is_a_config_error(which, data):
    path, load = FILES[which]
    table = tomllib.loads(path.read_text())
    key = data.draw(st.sampled_from(list(_leaves(table))))
    node = table
    for k in key[:-1]:
        node = node[k]
    node[key[-1]] = data.draw(values)
    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / path.name
        f.write_text(_dump(table))
        try:
            load(f)
        except ConfigError:
            pass
