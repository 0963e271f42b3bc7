"""Impair the pose path live, in user space: subscribe, delay / drop / duplicate, republish - and record it.

    python -m bridge.impairment_bridge --impairment poor_wifi --seed 0 \\
        --pose-in qball/qball2_0/mocap/pose --pose-out lab/qball2_0/mocap/pose \\
        --zenoh-connect tcp/127.0.0.1:7447 --record applied.jsonl

This machine's kernel has no netem, so the impairment of a link is applied
by a program in its path. This one takes the pose link's part of an
impairment file (bridge.impairment): each sample gets its draw (added
latency with jitter, loss incl. bursts, duplication, rate cap) from a seeded
generator, and is republished byte for byte - capture time and sequence
number untouched - when its time comes. Every decision and the time it was
really carried out go to --record (JSON lines), so a run reports the
impairment it got beside the one it asked for (`applied_summary`).
The outer loop then subscribes to --pose-out instead of the original key.
"""
from __future__ import annotations

import argparse
import heapq
import json
import sys
import threading
import time

import numpy as np

from bridge import pose_codec
from bridge.impairment import LinkImpairment, load_impairment
from bridge.realtime import on_stop_signals
from bridge.zenoh_session import add_zenoh_args, client_flags_from_args, open_session

_BLOCK = 4096


class PosePathImpairment:
    """Decisions for the samples of one link, in arrival order; releases due samples on a thread."""

    def __init__(self, link: LinkImpairment, seed: int, publish, record=None):
        self.link = link
        self.rng = np.random.default_rng(seed)
        self.publish = publish
        self.record = record
        self._draws = None
        self._i = _BLOCK
        self._heap: list = []
        self._cv = threading.Condition()
        self._last_release = -np.inf
        self._order = 0
        self.counts = {"received": 0, "lost": 0, "duplicated": 0, "capped": 0, "released": 0}
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _next(self):
        if self._i >= _BLOCK:
            self._draws = self.link.draw(self.rng, _BLOCK)
            self._i = 0
        d, i = self._draws, self._i
        self._i += 1
        return float(d.added_latency_s[i]), bool(d.lost[i]), bool(d.duplicated[i])

    def on_payload(self, payload: bytes) -> None:
        t_rx = time.monotonic()
        latency, lost, dup = self._next()
        self.counts["received"] += 1
        try:
            seq = pose_codec.decode(payload).seq
        except pose_codec.PoseDecodeError:
            seq = -1   # passed on as it came: impairing is not filtering
        entry = {"seq": seq, "t_rx": t_rx, "delay": latency, "lost": lost, "dup": dup}
        if lost:
            self.counts["lost"] += 1
            self._log(entry | {"released": None})
            return
        with self._cv:
            copies = 2 if dup else 1
            self.counts["duplicated"] += dup
            for c in range(copies):
                self._order += 1
                heapq.heappush(self._heap, (t_rx + latency + c * 1e-4, self._order, payload, entry if c == 0 else None))
            self._cv.notify()

    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._stop and (not self._heap or self._heap[0][0] > time.monotonic()):
                    timeout = None if not self._heap else max(0.0, self._heap[0][0] - time.monotonic())
                    self._cv.wait(timeout)
                if self._stop:
                    return
                due, _, payload, entry = heapq.heappop(self._heap)
            now = time.monotonic()
            cap = self.link.rate_cap_hz
            if cap > 0 and now - self._last_release < 1.0 / cap:
                self.counts["capped"] += 1
                if entry is not None:
                    self._log(entry | {"released": None, "capped": True})
                continue
            self._last_release = now
            self.publish(payload)
            self.counts["released"] += 1
            if entry is not None:
                self._log(entry | {"released": now, "applied": now - entry["t_rx"]})

    def _log(self, entry: dict) -> None:
        if self.record is not None:
            self.record(entry)

    def close(self) -> None:
        with self._cv:
            self._stop = True
            self._cv.notify()
        self._thread.join(2.0)


def applied_summary(entries: list[dict]) -> dict:
    """What the bridge really did: mean and std of the applied delay, the loss fraction, duplicates."""
    released = [e["applied"] for e in entries if e.get("released") is not None]
    a = np.array(released) if released else np.zeros(0)
    return {"samples": len(entries), "loss": float(np.mean([e["lost"] for e in entries])) if entries else 0.0,
            "delay_mean_s": float(a.mean()) if a.size else float("nan"),
            "delay_std_s": float(a.std()) if a.size else float("nan"),
            "requested_delay_mean_s": float(np.mean([e["delay"] for e in entries if not e["lost"]]))
            if entries else float("nan"),
            "duplicated": int(sum(e["dup"] for e in entries))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--impairment", required=True, help="a name in bridge/impairments or a file")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--pose-in", required=True)
    ap.add_argument("--pose-out", required=True)
    ap.add_argument("--record", help="JSON lines of every decision and when it was carried out")
    ap.add_argument("--duration", type=float, help="stop after this many seconds")
    add_zenoh_args(ap, default_listen=())
    args = ap.parse_args(argv)
    imp = load_impairment(args.impairment)   # a malformed file stops here, naming file and key
    session = open_session(client_flags_from_args(args))
    pub = session.declare_publisher(args.pose_out, express=True)
    out = open(args.record, "w") if args.record else None
    lock = threading.Lock()

    def record(entry):
        with lock:
            out.write(json.dumps(entry) + "\n")

    path = PosePathImpairment(imp.mocap, args.seed, pub.put, record if out else None)
    sub = session.declare_subscriber(args.pose_in, lambda s: path.on_payload(bytes(s.payload.to_bytes())))
    print(f"impairment-bridge: {args.pose_in} -> {args.pose_out} under {imp.name}", flush=True)
    stop = threading.Event()
    on_stop_signals(lambda _name: stop.set())
    stop.wait(args.duration)
    sub.undeclare()
    time.sleep(0.2)
    path.close()
    if out:
        out.close()
    print(f"impairment-bridge: {path.counts}", flush=True)
    session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
