"""The motion-capture pose message on Zenoh: a versioned, fixed-size binary payload.

Layout, version 1 (little-endian, 88 bytes):

    offset size type  field
    0      4    4s    magic b"QPOS"
    4      1    u8    version (1)
    5      1    u8    frame: 1 = W (z up) with an FLU body, 2 = NED with an FRD body
    6      2    u16   flags: bit 0 truth (not a measurement), bit 1 tracking valid
    8      4    u32   sequence number (wraps at 2^32), per publisher
    12     4    u32   source id (vehicle instance or mocap rigid-body id)
    16     8    f64   capture time [s], CLOCK_REALTIME of the source (sitl maps sim time onto it)
    24     8    u64   publish time [ns], CLOCK_REALTIME of the publisher (transport age)
    32     24   3f64  position [m] in `frame`
    56     32   4f64  orientation quaternion (w, x, y, z), body -> world, in `frame`

A decoder refuses (PoseDecodeError) anything of the wrong size, magic, version
or frame, a non-finite field, a position beyond 10 km, or a quaternion whose
norm is off by more than 1e-3; the caller counts refusals. A new field means a
new version: decoders refuse versions they do not know rather than misread them.
Each refusal carries a fixed reason word (PoseDecodeError.reason) to count it
by, so hostile input cannot grow a counter's keys.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np

MAGIC = b"QPOS"
VERSION = 1
FRAME_WORLD_FLU = 1
FRAME_NED_FRD = 2
FLAG_TRUTH = 1 << 0
FLAG_TRACKING_VALID = 1 << 1

_STRUCT = struct.Struct("<4sBBHIIdQ3d4d")
SIZE = _STRUCT.size  # 88
_MAX_POSITION_M = 1e4


class PoseDecodeError(ValueError):
    """A payload that is not a valid pose message: `reason` is a fixed word to count it by (the text says more)."""

    def __init__(self, reason: str, text: str):
        super().__init__(text)
        self.reason = reason


@dataclass(frozen=True)
class Pose:
    seq: int
    capture_time_s: float
    position: np.ndarray      # (3,) [m]
    quaternion: np.ndarray    # (4,) w, x, y, z
    frame: int = FRAME_WORLD_FLU
    flags: int = FLAG_TRACKING_VALID
    source_id: int = 0
    publish_time_ns: int = 0

    @property
    def is_truth(self) -> bool:
        return bool(self.flags & FLAG_TRUTH)


def encode(pose: Pose) -> bytes:
    p, q = pose.position, pose.quaternion
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(q)) and math.isfinite(pose.capture_time_s)):
        raise ValueError("refusing to encode a non-finite pose")
    return _STRUCT.pack(MAGIC, VERSION, pose.frame, pose.flags, pose.seq & 0xFFFFFFFF,
                        pose.source_id & 0xFFFFFFFF, pose.capture_time_s, pose.publish_time_ns,
                        float(p[0]), float(p[1]), float(p[2]),
                        float(q[0]), float(q[1]), float(q[2]), float(q[3]))


def decode(payload: bytes) -> Pose:
    if len(payload) != SIZE:
        raise PoseDecodeError("size", f"pose payload is {len(payload)} bytes, expected {SIZE}")
    (magic, version, frame, flags, seq, source, t_cap, t_pub,
     px, py, pz, qw, qx, qy, qz) = _STRUCT.unpack(payload)
    if magic != MAGIC:
        raise PoseDecodeError("magic", f"bad magic {magic!r}")
    if version != VERSION:
        raise PoseDecodeError("version", f"pose version {version} is not supported (this decoder reads {VERSION})")
    if frame not in (FRAME_WORLD_FLU, FRAME_NED_FRD):
        raise PoseDecodeError("frame", f"unknown frame {frame}")
    values = (t_cap, px, py, pz, qw, qx, qy, qz)
    if not all(math.isfinite(v) for v in values):
        raise PoseDecodeError("non_finite", "non-finite field")
    if max(abs(px), abs(py), abs(pz)) > _MAX_POSITION_M:
        raise PoseDecodeError("position_range", "position out of range")
    norm = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    if abs(norm - 1.0) > 1e-3:
        raise PoseDecodeError("quaternion_norm", f"quaternion norm {norm:.6f} is not 1")
    q = np.array([qw, qx, qy, qz]) / norm
    return Pose(seq, t_cap, np.array([px, py, pz]), q, frame, flags, source, t_pub)
