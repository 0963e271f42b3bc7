"""Record the poses on a Zenoh key, and replay them later with their original timing, shifted in time.

    python -m bridge.lab.pose_replay record --key qball/qball2_0/mocap/pose --out poses.qpr --duration 60 \\
        --zenoh-connect tcp/127.0.0.1:7447
    python -m bridge.lab.pose_replay replay --in poses.qpr --key qball/qball2_0/mocap/pose --start-in 2 \\
        --zenoh-listen tcp/127.0.0.1:7460

A recording is a flat file of records: u64 little-endian receive time
[ns, CLOCK_REALTIME] then the 88-byte pose payload (bridge.pose_codec),
written unbuffered, so a crash loses at most the record being written. A
replay publishes each payload at its receive time plus the shift (the first
record --start-in seconds from now), with its capture time moved by the same
shift: to whoever subscribes, the poses are the recorded ones, happening now.
That is what a shadow run of outer-loop needs to be checked against the run
that recorded them (the shift is printed, to line the plan up).
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import struct
import sys
import threading
import time
from pathlib import Path

from bridge import pose_codec
from bridge.zenoh_session import add_zenoh_args, client_flags_from_args, open_session

_HEAD = struct.Struct("<Q")
RECORD = _HEAD.size + pose_codec.SIZE


class Recorder:
    """Subscribes to a key and appends every sample to a file (and to `entries`)."""

    def __init__(self, session, key: str, path: str | Path | None = None):
        self.entries: list[tuple[int, bytes]] = []
        self.lock = threading.Lock()
        self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644) if path else None
        self.sub = session.declare_subscriber(key, self._on)

    def _on(self, sample) -> None:
        t = time.time_ns()
        payload = bytes(sample.payload.to_bytes())
        if len(payload) != pose_codec.SIZE:
            return
        with self.lock:
            self.entries.append((t, payload))
            if self.fd is not None:
                os.write(self.fd, _HEAD.pack(t) + payload)

    def close(self) -> list[tuple[int, bytes]]:
        self.sub.undeclare()
        if self.fd is not None:
            os.close(self.fd)
        return self.entries


def read_recording(path: str | Path) -> list[tuple[int, bytes]]:
    data = Path(path).read_bytes()
    n = len(data) // RECORD            # a torn last record is dropped
    return [(_HEAD.unpack_from(data, k * RECORD)[0], data[k * RECORD + _HEAD.size:(k + 1) * RECORD])
            for k in range(n)]


def replay(publisher, entries: list[tuple[int, bytes]], shift_s: float, stop: threading.Event | None = None) -> int:
    """Publish every recorded pose at its receive time + shift_s, capture time moved by shift_s; returns how many."""
    sent = 0
    for t_rx_ns, payload in entries:
        due = t_rx_ns / 1e9 + shift_s
        while (wait := due - time.time()) > 0:
            if stop is not None and stop.is_set():
                return sent
            time.sleep(min(wait, 0.05))
        try:
            pose = pose_codec.decode(payload)
        except pose_codec.PoseDecodeError:
            continue                    # what the original subscribers refused, a replay refuses too
        moved = dataclasses.replace(pose, capture_time_s=pose.capture_time_s + shift_s, publish_time_ns=time.time_ns())
        publisher.put(pose_codec.encode(moved))
        sent += 1
    return sent


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="what", required=True)
    rec = sub.add_parser("record")
    rec.add_argument("--key", required=True)
    rec.add_argument("--out", required=True)
    rec.add_argument("--duration", type=float, required=True)
    add_zenoh_args(rec, default_listen=())
    rep = sub.add_parser("replay")
    rep.add_argument("--in", dest="path", required=True)
    rep.add_argument("--key", required=True)
    rep.add_argument("--start-in", type=float, default=2.0, help="seconds from now to the first pose")
    add_zenoh_args(rep, default_listen=())
    args = ap.parse_args(argv)
    session = open_session(client_flags_from_args(args))
    try:
        if args.what == "record":
            r = Recorder(session, args.key, args.out)
            time.sleep(args.duration)
            print(f"pose-replay: recorded {len(r.close())} poses from {args.key} to {args.out}")
        else:
            entries = read_recording(args.path)
            if not entries:
                print(f"pose-replay: {args.path} holds no poses", file=sys.stderr)
                return 2
            shift = time.time() + args.start_in - entries[0][0] / 1e9
            print(f"pose-replay: {len(entries)} poses, shift {shift:.6f} s", flush=True)
            n = replay(session.declare_publisher(args.key), entries, shift)
            print(f"pose-replay: replayed {n}")
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
