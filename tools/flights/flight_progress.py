"""A live flight's phase on one updating line while it flies, read from the outer loop's log as it grows.

The outer loop writes one record a cycle (outer_loop.flight_log); a thread here reads only the newest
record, five times a second, and shows its phase: connecting (no log yet: sitl starting, the outer loop
reading the vehicle's parameters), arming, take-off with the height, settle, tracking with the seconds
done of the trajectory, hold, landing, landed. On a terminal it is one tqdm line; anywhere else (a
pipe, CI) one line per change of phase, so a log of the run still says where it got to.
"""
from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

from outer_loop.flight_log import COL, PHASES, LogTail

SHOWN = {"wait": "arming", "takeoff": "take-off", "settle": "settle", "track": "tracking", "hold": "hold",
         "land": "landing", "done": "landed"}


def describe(row, duration_s: float) -> tuple[str, float]:
    """(what the flight is doing, seconds of trajectory done) for a log record (None: no record yet)."""
    if row is None:
        return "connecting", 0.0
    i = int(row[COL["phase"]])
    phase = PHASES[i] if 0 <= i < len(PHASES) else "?"
    done = min(max(float(row[COL["t_traj"]]), 0.0), duration_s) if phase == "track" else (
        duration_s if phase in ("hold", "land", "done") else 0.0)
    text = SHOWN.get(phase, phase)
    if phase == "takeoff":
        text += f" (z {row[COL['z_hat']]:.2f} m)"
    return text, done


class FlightProgress:
    """Shows the flight's progress from start() to stop() (a context manager)."""

    def __init__(self, log_path: str | Path, duration_s: float, stream=None, period_s: float = 0.2):
        self.tail = LogTail(log_path)
        self.duration_s = duration_s
        self.stream = stream if stream is not None else sys.stderr
        self.period_s = period_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="flight-progress", daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()

    def _run(self) -> None:
        tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        bar = None
        if tty:
            from tqdm import tqdm
            bar = tqdm(total=self.duration_s, file=self.stream, dynamic_ncols=True, leave=True,
                       bar_format="{desc:<22} {bar} {n:5.1f}/{total:.0f} s of trajectory  [{elapsed}]")
        t0, shown = time.monotonic(), None
        while True:
            stopping = self._stop.is_set()
            text, done = describe(self.tail.last(), self.duration_s)
            phase = text.split(" (")[0]
            if phase != shown:
                shown = phase
                if bar is None:
                    print(f"live-experiment: [{time.monotonic() - t0:6.1f} s] {phase}", file=self.stream,
                          flush=True)
            if bar is not None:
                bar.set_description_str(text, refresh=False)
                bar.n = done
                bar.refresh()
            if stopping:
                break
            self._stop.wait(self.period_s)
        if bar is not None:
            bar.close()
