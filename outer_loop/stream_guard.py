"""One pose source, one publisher: evidence that someone else publishes under the pinned source id.

Anyone who can publish on the pose key can copy the genuine stream's source id
and sequence numbers; sample by sample such a pose passes every check a
genuine one does (the codec, the source pin, the stamps, the innovation gate
when its offset grows slowly). As a stream it cannot hide: a sequence number is
a frame's name, and one publisher never sends the same frame twice with
different contents. So the guard remembers the last WINDOW frames of the pinned
source and refuses the source for good (every later pose with it) on:

- a conflict: a frame number seen before, with another capture time or pose (a
  copy of the next frame with an offset, a recorded frame re-stamped; a lossy
  link's duplicate is byte for byte the same and is only dropped);
- a frame number far behind the newest (more than WINDOW frames): a replay of
  old frames, or a publisher counting ahead of the genuine one.

Refusing the stream leaves the pose to go stale: the outer loop levels, then
lands on the lost pose (outer_loop.cycle). What only the router's access
control can stop is a stranger who silences the genuine publisher first
(docs/HARDWARE.md). Pure: the caller gives every field.
"""
from __future__ import annotations

from collections import deque

WINDOW = 256   # frames remembered: 8.5 s at 30 Hz, 0.7 s at 360 Hz


class StreamGuard:
    def __init__(self, window: int = WINDOW):
        self.window = window
        self._seen: dict[int, tuple] = {}
        self._order: deque[int] = deque()
        self.newest: int | None = None
        self.refused_why: str | None = None   # set once: the stream is refused from then on
        self.duplicates = 0

    def check(self, seq: int, capture_s: float, pose: tuple) -> str | None:
        """None to admit the frame; else the refusal's reason word (duplicate, stream_refused)."""
        if self.refused_why is not None:
            return "stream_refused"
        fields = (capture_s, *pose)
        before = self._seen.get(seq)
        if before is not None:
            if before == fields:
                self.duplicates += 1
                return "duplicate"
            return self._refuse(f"frame {seq} came twice with different contents (capture {before[0]:.6f} s vs "
                                f"{capture_s:.6f} s): a second publisher under this source id")
        if self.newest is not None and seq < self.newest - self.window:
            return self._refuse(f"frame {seq} is {self.newest - seq} frames behind the newest ({self.newest}): "
                                "old frames replayed, or a publisher counting ahead of this one")
        self._seen[seq] = fields
        self._order.append(seq)
        if len(self._order) > self.window:
            self._seen.pop(self._order.popleft(), None)
        self.newest = seq if self.newest is None else max(self.newest, seq)
        return None

    def refuse(self, why: str) -> bool:
        """Refuse the stream for a reason found outside the guard; False if it was refused already."""
        if self.refused_why is not None:
            return False
        self.refused_why = why
        return True

    def _refuse(self, why: str) -> str:
        self.refuse(why)
        return "stream_refused"
