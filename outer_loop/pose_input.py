"""Mocap poses from Zenoh into the loop: bounded work per cycle, every sample checked before the estimator.

The subscriber hands samples to a ring in zenoh's own (Rust) thread: no
Python runs per arriving sample, so a flood costs the loop nothing but the
ring's overwriting of old samples. Each cycle the loop takes at most
`max_per_cycle` samples from the ring (`take`); a cycle that reaches the cap
is counted as `flood_cycles`. Every sample taken is checked in this order,
each refusal counted by reason, and only what passes reaches the estimator:

1. the codec (bridge.pose_codec: size, magic, version, frame, finite fields,
   position range, unit quaternion);
2. it is a measurement (not a truth pose) and the source says tracking is valid;
3. its source id is the pinned one: `source_id` if configured, else the first
   one seen; any other is refused and reported once per id on stderr;
3b. (after 4's stamps) the pinned source is one publisher
   (outer_loop.stream_guard): a frame number that comes twice with different
   contents, or far behind the newest, refuses the whole stream from then on
   (said once); a byte-identical duplicate is dropped;
4. its capture time, moved onto this host's clock (+ `clock_offset_s`), is
   not ahead of its arrival by more than `future_s`, nor older than `max_age_s`:
   a sample stamped in the future never reaches the estimator, so it can
   neither lock the real stream out (the estimator refuses samples older than
   its newest) nor make the pose age negative.

The offset between the source's clock and this host's is measured from the
stream as it comes (`clock_offset_measured_s`: the smallest arrival - publish
time of the pinned source, i.e. the offset plus the fastest delivery). With
`measure_clock` the loop takes it as `clock_offset_s` once START samples have
shown it (`lock_clock`), for a mocap host whose clock is not this one's; until
then nothing is admitted. Otherwise the two clocks are taken to be one (the
same host, or PTP/NTP), and the measured offset only explains a refusal.

What passes goes to the estimator as (capture time on this host's clock,
(x, y, z, psi), seq), in capture order; the estimator's own innovation gate
(outer_loop.estimator) then refuses what the vehicle cannot physically have
done, and outer_loop.inertial_check compares what the estimator took with the
vehicle's accelerometer (a disagreement refuses the source, `refuse_stream`).
Persistent refusal leaves the pose to go stale, and the failsafes take over.
"""
from __future__ import annotations

import math
import sys
import time
from collections import Counter, deque

from bridge import frames, pose_codec
from outer_loop.stream_guard import StreamGuard

RING = 64              # samples zenoh keeps for the loop (the newest; older ones are overwritten)
MAX_PER_CYCLE = 8      # 30-240 Hz mocap at a 500 Hz loop needs 1; the rest is slack for bursts
FUTURE_S = 0.02        # a capture ahead of its arrival by more than this is refused (clocks disagree)
REPORTED_SOURCES = 16  # other sources named on stderr; beyond, one line says more came (memory stays bounded)


class PoseInput:
    def __init__(self, source_id: int | None = None, max_age_s: float = 1.0, future_s: float = FUTURE_S,
                 clock_offset_s: float = 0.0, max_per_cycle: int = MAX_PER_CYCLE, report=None,
                 measure_clock: bool = False):
        self.source_id = source_id           # None: pin the first source seen
        self.max_age_s = max_age_s
        self.future_s = future_s
        self.clock_offset_s = clock_offset_s
        self.clock_locked = not measure_clock
        self.clock_offset_measured_s = math.inf   # min(arrival - publish) of the pinned source so far
        self.clock_samples = 0
        self.max_per_cycle = max_per_cycle
        self.report = report or (lambda text: print(f"outer-loop: {text}", file=sys.stderr, flush=True))
        self.received = 0
        self.accepted = 0
        self.rejected: Counter = Counter()
        self.flood_cycles = 0
        self.transport_ms: deque = deque(maxlen=100_000)   # publish -> taken here, per accepted pose
        self._other_sources: set[int] = set()
        self.guard = StreamGuard()             # one publisher per source (outer_loop.stream_guard)
        self._stream_reported = False

    def take(self, receive, now_rt: float | None = None, limit: int | None = None) -> list:
        """At most `limit` (default max_per_cycle) samples from receive() (None when empty), checked, in
        capture order."""
        now_rt = time.time() if now_rt is None else now_rt
        out = []
        for _ in range(self.max_per_cycle if limit is None else limit):
            sample = receive()
            if sample is None:
                break
            got = self.admit(bytes(sample.payload.to_bytes()), now_rt)
            if got is not None:
                out.append(got)
        else:
            self.flood_cycles += 1
        out.sort(key=lambda p: p[0])
        return out

    def admit(self, payload: bytes, t_rx: float):
        """One payload received at t_rx (this host's CLOCK_REALTIME [s]): (capture, pose4, seq) or None."""
        self.received += 1
        try:
            pose = pose_codec.decode(payload)
        except pose_codec.PoseDecodeError as e:
            return self._refuse(e.reason)
        if pose.is_truth:
            return self._refuse("truth_pose")
        if not pose.flags & pose_codec.FLAG_TRACKING_VALID:
            return self._refuse("tracking_invalid")
        if self.source_id is None:
            self.source_id = pose.source_id
            self.report(f"poses pinned to source id {pose.source_id}")
        if pose.source_id != self.source_id:
            if pose.source_id not in self._other_sources and len(self._other_sources) < REPORTED_SOURCES:
                self._other_sources.add(pose.source_id)
                self.report(f"REFUSING poses from source id {pose.source_id} (pinned to {self.source_id}): "
                            "a second publisher on the pose key"
                            + ("; further sources are refused without a word" if len(self._other_sources)
                               == REPORTED_SOURCES else ""))
            return self._refuse("other_source")
        if pose.publish_time_ns:
            source_latency = pose.publish_time_ns / 1e9 - pose.capture_time_s
            if not 0.0 <= source_latency <= self.max_age_s:
                return self._refuse("bad_stamps")   # published before its capture, or long after
            self.clock_offset_measured_s = min(self.clock_offset_measured_s, t_rx - pose.publish_time_ns / 1e9)
            self.clock_samples += 1
        if not self.clock_locked:
            return self._refuse("clock_unmeasured")
        capture = pose.capture_time_s + self.clock_offset_s
        if capture > t_rx + self.future_s:
            return self._refuse("capture_in_future")
        if t_rx - capture > self.max_age_s:
            return self._refuse("too_old")
        # One publisher per source (after the stamps: a frame refused for them never enters the guard's memory)
        why = self.guard.check(pose.seq, pose.capture_time_s,
                               (*(float(v) for v in pose.position), *(float(v) for v in pose.quaternion)))
        if why is not None:
            if why == "stream_refused":
                self._say_stream_refused()
            return self._refuse(why)
        capture = min(capture, t_rx)   # within the tolerance: never younger than its arrival
        if pose.frame != pose_codec.FRAME_WORLD_FLU:
            # NED/FRD sources are converted here, the one place the outer loop meets their frame.
            position = frames.ned_to_world(pose.position)
            quat = frames.quat_ned_to_world(pose.quaternion)
        else:
            position, quat = pose.position, pose.quaternion
        yaw = frames.euler_from_quat(quat)[2]
        self.accepted += 1
        if pose.publish_time_ns:
            self.transport_ms.append(t_rx * 1e3 - pose.publish_time_ns / 1e6)
        return capture, (float(position[0]), float(position[1]), float(position[2]), yaw), pose.seq

    def refuse_stream(self, why: str) -> None:
        """Refuse the pinned source from now on for a reason found elsewhere (outer_loop.inertial_check)."""
        self.guard.refuse(why)
        self._say_stream_refused()

    def _say_stream_refused(self) -> None:
        """Once: that the stream is refused, and the guard's first reason."""
        if not self._stream_reported:
            self._stream_reported = True
            self.report(f"REFUSING the pose stream of source id {self.source_id} from now on: "
                        f"{self.guard.refused_why}")

    def lock_clock(self) -> float:
        """Take the offset measured so far as the clock offset (measure_clock); returns it."""
        if not math.isfinite(self.clock_offset_measured_s):
            raise ValueError("no pose with a publish time: the clock offset cannot be measured from the stream")
        self.clock_offset_s = self.clock_offset_measured_s
        self.clock_locked = True
        return self.clock_offset_s

    def _refuse(self, reason: str) -> None:
        self.rejected[reason] += 1
        return None

    def counters(self) -> dict:
        return {"received": self.received, "accepted": self.accepted, "rejected": dict(self.rejected),
                "rejected_total": sum(self.rejected.values()), "flood_cycles": self.flood_cycles,
                "source_id": self.source_id, "clock_offset_s": self.clock_offset_s,
                "stream_refused": self.guard.refused_why,
                "clock_offset_measured_s": (self.clock_offset_measured_s
                                            if math.isfinite(self.clock_offset_measured_s) else None)}
