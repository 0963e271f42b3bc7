"""The mechanism both live impairment programs share: decide per sample, hold it, send it when due, record.

Each submitted payload gets its draw from the link's seeded stream
(bridge.impairment.LinkDrawStream), by the sample number the caller gives
(the pose bridge: the pose's sequence number, which is the mocap frame the
batch emulation numbers its draws by) or else by arrival: lost, or held for
its added latency and then sent - twice when duplicated - when due. The
latency counts from when the sample entered the link: the time its sender
sent it when the caller knows it (the pose bridge: the pose's publish stamp),
as a network emulator on the sender's interface would, or else its arrival
here, which adds the hop to the relay on top. Due samples are sent by one
sender thread that sleeps until the earliest due time (the live programs),
or by whoever calls `release_due` (threaded=False: tools.flights.lockstep, each
step of its simulated clock). The rate cap applies at sending. Every
decision and the time it was really carried out go to `record` (a callable
taking a dict), so a run can report what it applied next to what it asked
for. Payloads are never altered.
"""
from __future__ import annotations

import threading

import numpy as np

from bridge.clock import SYSTEM
from bridge.delay_line import DelayLine
from bridge.impairment import LinkDrawStream, LinkImpairment

DUPLICATE_GAP_S = 1e-4


class ImpairedRelay:
    def __init__(self, link: LinkImpairment, seed: int, stream: str, send, record=None, clock=SYSTEM,
                 threaded: bool = True):
        self.link = link
        self.clock = clock
        self.draws = LinkDrawStream(link, seed, stream)
        self._next = 0   # the sample number of a payload submitted without one
        self.send = send
        self.record = record or (lambda entry: None)
        self._held = DelayLine()   # (payload, entry) until due; equal due times in the order submitted
        self._cv = threading.Condition()
        self._stop = False
        self._last_sent = -np.inf
        self.counts = {"received": 0, "lost": 0, "duplicated": 0, "capped": 0, "sent": 0, "arrival_timed": 0}
        self._thread = threading.Thread(target=self._run, daemon=True) if threaded else None
        if self._thread is not None:
            self._thread.start()

    def submit(self, payload: bytes, meta: dict, sample: int | None = None, sent_ago_s: float | None = None) -> None:
        """A sample to impair, numbered `sample` (>= 0) or else the one after the last, that its sender sent
        `sent_ago_s` before now (its latency counts from then; None: from now, its arrival); meta (e.g. its
        sequence number) goes into its record."""
        t_rx = self.clock.monotonic()
        i = self._next if sample is None else sample
        self._next = i + 1
        delay, lost, dup = self.draws.at(i)
        self.counts["received"] += 1
        self.counts["arrival_timed"] += sent_ago_s is None
        t_in = t_rx if sent_ago_s is None else t_rx - sent_ago_s   # when it entered the link
        entry = meta | {"t_rx": t_rx, "t_in": t_in, "delay": delay, "lost": lost, "dup": dup}
        if lost:
            self.counts["lost"] += 1
            self.record(entry | {"sent": None})
            return
        self.counts["duplicated"] += dup
        self._push(t_in + delay, payload, entry)
        if dup:
            self._push(t_in + delay + DUPLICATE_GAP_S, payload, None)

    def pass_through(self, payload: bytes) -> None:
        """Send at once, undecided (bytes that are not a sample: junk between frames)."""
        self._push(self.clock.monotonic(), payload, None)

    def _push(self, due: float, payload: bytes, entry) -> None:
        with self._cv:
            self._held.push(due, (payload, entry))
            self._cv.notify()

    def release_due(self) -> bool:
        """Send everything due by now (threaded=False); False once the other side is gone."""
        while True:
            with self._cv:
                item = self._held.pop(self.clock.monotonic())
            if item is None:
                return True
            if not self._release(*item):
                return False

    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._stop and (item := self._held.pop(self.clock.monotonic())) is None:
                    wait = self._held.next_due() - self.clock.monotonic()
                    self._cv.wait(None if wait == float("inf") else max(0.0, wait))
                if self._stop:
                    return
            if not self._release(*item):
                return   # the other side is gone; the program notices and ends

    def _release(self, payload: bytes, entry) -> bool:
        now = self.clock.monotonic()
        cap = self.link.rate_cap_hz
        if entry is not None and cap > 0 and now - self._last_sent < 1.0 / cap:
            self.counts["capped"] += 1
            self.record(entry | {"sent": None, "capped": True})
            return True
        if entry is not None:
            self._last_sent = now
        try:
            self.send(payload)
        except OSError:
            return False
        self.counts["sent"] += 1
        if entry is not None:
            self.record(entry | {"sent": now, "applied": now - entry["t_in"]})
        return True

    def close(self) -> None:
        with self._cv:
            self._stop = True
            self._cv.notify()
        if self._thread is not None:
            self._thread.join(2.0)


def applied_summary(entries: list[dict]) -> dict:
    """What a relay really did: mean and std of the applied delay, the loss fraction, duplicates."""
    a = np.array([e["applied"] for e in entries if e.get("sent") is not None])
    return {"samples": len(entries), "loss": float(np.mean([e["lost"] for e in entries])) if entries else 0.0,
            "delay_mean_s": float(a.mean()) if a.size else float("nan"),
            "delay_std_s": float(a.std()) if a.size else float("nan"),
            "requested_delay_mean_s": float(np.mean([e["delay"] for e in entries if not e["lost"]]))
            if entries else float("nan"),
            "duplicated": int(sum(e["dup"] for e in entries))}
