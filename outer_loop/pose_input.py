"""Mocap poses from Zenoh into the loop: decoded in the subscriber's thread, handed over without blocking.

Zenoh calls `on_sample` on its own thread. A valid pose is appended to a
short deque (appends and pops are atomic in CPython, so no lock); the loop
takes what has arrived each cycle, feeds every sample to the estimator in
capture order and keeps the newest as "latest". A full deque drops its
oldest sample (counted): a stalled loop must never make memory grow.
Malformed payloads are counted by reason and never reach the estimator.
"""
from __future__ import annotations

import time
from collections import Counter, deque

from bridge import frames, pose_codec

QUEUE = 64


class PoseInput:
    def __init__(self, source_id: int | None = None):
        self.queue: deque = deque(maxlen=QUEUE)
        self.source_id = source_id
        self.received = 0
        self.rejected: Counter = Counter()
        self.transport_ms: deque = deque(maxlen=100_000)   # publish -> decode here, per pose
        self.overflow = 0

    def on_sample(self, sample) -> None:
        now_ns = time.time_ns()
        t_mono = time.monotonic()
        try:
            pose = pose_codec.decode(bytes(sample.payload.to_bytes()))
        except pose_codec.PoseDecodeError as e:
            self.rejected[" ".join(str(e).split()[:3])] += 1
            return
        if pose.is_truth or (self.source_id is not None and pose.source_id != self.source_id):
            self.rejected["not_a_measurement_for_us"] += 1
            return
        if pose.frame != pose_codec.FRAME_WORLD_FLU:
            # NED/FRD sources are converted here, the one place the outer loop meets their frame.
            position = frames.ned_to_world(pose.position)
            quat = frames.quat_ned_to_world(pose.quaternion)
        else:
            position, quat = pose.position, pose.quaternion
        yaw = frames.euler_from_quat(quat)[2]
        if len(self.queue) == QUEUE:
            self.overflow += 1
        self.queue.append((pose.capture_time_s, (float(position[0]), float(position[1]), float(position[2]), yaw),
                           pose.seq, t_mono))
        self.received += 1
        if pose.publish_time_ns:
            self.transport_ms.append((now_ns - pose.publish_time_ns) / 1e6)

    def take(self) -> list:
        out = []
        while self.queue:
            out.append(self.queue.popleft())
        out.sort(key=lambda p: p[0])
        return out

    def counters(self) -> dict:
        return {"received": self.received, "rejected": dict(self.rejected), "overflow": self.overflow,
                "rejected_total": sum(self.rejected.values())}


