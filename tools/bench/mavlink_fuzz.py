"""Hostile MAVLink for a vehicle: malformed frames and well-formed nonsense, each with the counter it must move.

`exact_stream` yields frames whose effect on the vehicle's counters is
exactly predictable, so a test can demand that every one was counted: byte
junk (never containing a frame marker: each byte is one "bad prefix byte"), bad CRCs (MAVLink 1
and 2), bad incompatibility flags, unknown message ids, and valid frames
whose content must be refused (non-finite, out of range, bad quaternion,
unsupported type masks, commands and parameters with NaN, wrong target).
`chaos_stream` yields truncated and bit-flipped frames, whose effect is
only bounded below (a cut frame swallows bytes of the next).

Run by hand against a vehicle: `python -m tools.bench.mavlink_fuzz tcp:127.0.0.1:5760 --frames 1000000`.
"""
from __future__ import annotations

import argparse
import math
import socket
import struct
from collections import Counter
from typing import Iterator

import numpy as np
from pymavlink.dialects.v10 import ardupilotmega as mavlink1
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

M = mavlink2
_MARKERS = (0xFD, 0xFE)
UNKNOWN_MSG_ID = 0xABCDEF
_NAN = float("nan")


class _Packer:
    def __init__(self, sysid: int, compid: int):
        self.v2 = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.v1 = mavlink1.MAVLink(None, srcSystem=sysid, srcComponent=compid)

    def pack(self, msg, v1: bool = False) -> bytes:
        mav = self.v1 if v1 else self.v2
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        return bytes(buf)


def _junk(rng: np.random.Generator) -> bytes:
    b = rng.integers(0, 256, size=int(rng.integers(1, 41)), dtype=np.uint8)
    b[np.isin(b, _MARKERS)] = 0x55
    return b.tobytes()


def _attitude(target_sys: int, mask=7, q=(1.0, 0.0, 0.0, 0.0), rates=(0.0, 0.0, 0.0), thrust=0.5):
    return M.MAVLink_set_attitude_target_message(0, target_sys, 1, mask, list(q), *rates, thrust)


def _valid_nonsense(rng: np.random.Generator, target: int):
    """(counter, message): well-formed frames the vehicle must refuse."""
    k = int(rng.integers(0, 11))
    nan_q = [1.0, 0.0, 0.0, 0.0]
    nan_q[int(rng.integers(0, 4))] = _NAN
    return [
        ("rejected.attitude_target_nonfinite", _attitude(target, q=nan_q)),
        ("rejected.attitude_target_nonfinite", _attitude(target, thrust=math.inf)),
        ("rejected.attitude_target_out_of_range", _attitude(target, mask=0, rates=(0.0, 0.0, 1e6))),
        ("rejected.attitude_target_invalid", _attitude(target, q=(2.0, 0.0, 0.0, 0.0))),
        ("rejected.attitude_target_invalid", _attitude(target, mask=7 | 64)),
        ("rejected.attitude_target_invalid", _attitude(target, mask=1)),
        ("rejected.non_finite_field", M.MAVLink_command_long_message(target, 1, 400, 0, _NAN, 0, 0, 0, 0, 0, 0)),
        ("rejected.parameter_refused", M.MAVLink_param_set_message(target, 1, b"WPNAV_SPEED_UP", _NAN, 9)),
        ("rejected.parameter_refused", M.MAVLink_param_set_message(target, 1, b"GUID_TIMEOUT", 1e9, 9)),
        ("rejected.actuator_target_nonfinite",
         M.MAVLink_set_actuator_control_target_message(0, 0, target, 1, [_NAN] + [0.0] * 7)),
        ("rejected.not_for_us", _attitude(target + 1, q=(0.9659, 0.2588, 0.0, 0.0), thrust=1.0)),
    ][k]


def exact_stream(rng: np.random.Generator, n: int, target: int = 1,
                 sysid: int = 200) -> Iterator[tuple[str, int, bytes]]:
    """Hostile frames, each as (the counter it moves, by how much, its bytes)."""
    p = _Packer(sysid, 1)
    for i in range(n):
        kind = int(rng.integers(0, 6))
        if kind == 0:
            junk = _junk(rng)
            yield "links.bad_prefix_bytes", len(junk), junk
        elif kind == 1:
            buf = bytearray(p.pack(_attitude(target), v1=bool(rng.integers(0, 2))))
            buf[-1] ^= 0xFF
            yield "links.bad_crc", 1, bytes(buf)
        elif kind == 2:
            buf = bytearray(p.pack(_attitude(target)))
            buf[2] = 0x02          # an incompatibility flag nobody defines: must be refused
            yield "links.bad_frame", 1, bytes(buf)
        elif kind == 3:
            payload = rng.integers(0, 256, size=int(rng.integers(1, 60)), dtype=np.uint8).tobytes()
            hdr = struct.pack("<BBBBBBB", 0xFD, len(payload), 0, 0, i & 0xFF, sysid, 1)
            hdr += struct.pack("<I", UNKNOWN_MSG_ID)[:3]
            yield "links.unknown_msg", 1, hdr + payload + rng.integers(0, 256, 2, dtype=np.uint8).tobytes()
        else:
            counter, msg = _valid_nonsense(rng, target)
            yield counter, 1, p.pack(msg)


def chaos_stream(rng: np.random.Generator, n: int, target: int = 1, sysid: int = 201) -> Iterator[bytes]:
    """n truncated or bit-flipped frames (each must cost the vehicle at least one counted error)."""
    p = _Packer(sysid, 1)
    for _ in range(n):
        buf = bytearray(p.pack(_attitude(target, q=(0.7071, 0.7071, 0.0, 0.0), thrust=1.0)))
        if rng.integers(0, 2):
            cut = buf[:int(rng.integers(1, len(buf) - 1))]
            # junk long enough to complete the longest frame it claims, so the next frame starts clean
            yield bytes(cut) + b"\x55" * 300
        else:
            # 1-3 distinct bits after the header (payload or CRC): X.25's CRC catches every such error.
            bits = rng.choice(np.arange(80, 8 * len(buf)), size=int(rng.integers(1, 4)), replace=False)
            for b in bits:
                buf[b // 8] ^= 1 << (b % 8)
            yield bytes(buf)


# Every message the vehicle handles (sitl.mavlink_server), and a GCS heartbeat it ignores.
HANDLED = ("COMMAND_LONG", "COMMAND_INT", "SET_MODE", "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET",
           "TIMESYNC", "MISSION_REQUEST_LIST", "MISSION_COUNT", "MISSION_CLEAR_ALL", "REQUEST_DATA_STREAM",
           "SET_ATTITUDE_TARGET", "SET_ACTUATOR_CONTROL_TARGET", "VISION_POSITION_ESTIMATE", "ATT_POS_MOCAP",
           "HEARTBEAT")
_INT_RANGE = {"uint8_t": (0, 2**8 - 1), "int8_t": (-2**7, 2**7 - 1), "uint16_t": (0, 2**16 - 1),
              "int16_t": (-2**15, 2**15 - 1), "uint32_t": (0, 2**32 - 1), "int32_t": (-2**31, 2**31 - 1),
              "uint64_t": (0, 2**64 - 1), "int64_t": (-2**63, 2**63 - 1)}
_FLOAT_SPECIALS = (math.nan, math.inf, -math.inf, 0.0, -0.0, 1e38, -1e38, 3.4e38, 1e-45, 1.0, -1.0, 0.5, 21196.0,
                   400.0, 511.0, 510.0, 512.0, 176.0, 20.0, 4.0, 9.0, 1e6, 1e12, 70000.0, -1.0, 65535.0, 65536.0)
_COMMANDS = (400, 176, 21, 22, 511, 510, 512, 520, 0, 65535)


def _field(rng: np.random.Generator, ftype: str, name: str):
    if ftype == "char":
        return bytes(rng.integers(0, 256, size=int(rng.integers(0, 17)), dtype=np.uint8))
    if ftype in ("float", "double"):
        if rng.random() < 0.5:
            return float(_FLOAT_SPECIALS[int(rng.integers(0, len(_FLOAT_SPECIALS)))])
        return float(rng.normal(0.0, 10.0 ** int(rng.integers(-3, 9))))
    lo, hi = _INT_RANGE[ftype]
    if name == "command" and rng.random() < 0.7:
        return _COMMANDS[int(rng.integers(0, len(_COMMANDS)))]
    if name.startswith("target_system") and rng.random() < 0.8:
        return int(rng.integers(0, 3))            # mostly at the vehicle (1) or broadcast (0)
    if rng.random() < 0.3:
        return int((lo, hi, 0, 1)[int(rng.integers(0, 4))])
    return int(rng.integers(lo, hi, endpoint=True, dtype=np.uint64 if lo == 0 and hi > 2**63 else np.int64))


def random_message(rng: np.random.Generator, kinds=HANDLED):
    """A well-formed message of one of kinds, every field drawn from its type's whole range (floats mostly from
    the values that break code: NaN, infinities, float32's extremes, the magic numbers)."""
    kind = kinds[int(rng.integers(0, len(kinds)))]
    cls = getattr(M, f"MAVLink_{kind.lower()}_message")
    args = []
    for name, ftype, length in zip(cls.fieldnames, cls.fieldtypes, [cls.array_lengths[cls.ordered_fieldnames.index(n)]
                                                                   for n in cls.fieldnames], strict=True):
        if length and ftype != "char":
            args.append([_field(rng, ftype, name) for _ in range(length)])
        else:
            args.append(_field(rng, ftype, name))
    return cls(*args)


def random_fields_stream(rng: np.random.Generator, n: int, sysid: int = 203) -> Iterator[bytes]:
    """n frames of random_message, MAVLink 2 (each correctly framed: the vehicle must handle what it says)."""
    p = _Packer(sysid, 1)
    for _ in range(n):
        yield p.pack(random_message(rng))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("url", help="tcp:HOST:PORT of the vehicle")
    ap.add_argument("--frames", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--target", type=int, default=1, help="the vehicle's system id")
    args = ap.parse_args(argv)
    _, host, port = args.url.split(":")
    expected: Counter = Counter()
    with socket.create_connection((host, int(port))) as s:
        for counter, n, frame in exact_stream(np.random.default_rng(args.seed), args.frames, args.target):
            expected[counter] += n
            s.sendall(frame)
    for k, v in sorted(expected.items()):
        print(f"{k:45s} {v}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
