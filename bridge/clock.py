"""The clocks the flight programs read: the host's, or one simulated time shared in a single thread.

`sitl` and `outer-loop` read time only through a clock object, so the same
code runs two ways:
- `SYSTEM`: CLOCK_MONOTONIC for deadlines, ages and time-outs, CLOCK_REALTIME
  for the stamps that cross hosts (pose capture times, the plan's zero), and
  clock_nanosleep on absolute deadlines.
- `LockstepClock`: a simulated time for both programs in one process
  (tools.flights.lockstep). The outer loop is the one thread; each of its sleeps
  first runs every fixed-rate loop registered with the clock (sitl's step)
  whose deadline falls before the wake, in deadline order, with the clock
  set to that deadline. Nothing waits on the host, so a flight runs as fast
  as the CPU allows and the same on every run, however busy the machine.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import heapq
import time

CLOCK_MONOTONIC = 1
TIMER_ABSTIME = 1
_EINTR = 4


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


_libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
_clock_nanosleep = _libc.clock_nanosleep
_clock_nanosleep.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Timespec), ctypes.POINTER(_Timespec)]
_clock_nanosleep.restype = ctypes.c_int


def monotonic_ns() -> int:
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC)


def sleep_until_ns(deadline_ns: int) -> None:
    """Sleep until CLOCK_MONOTONIC reaches deadline_ns (returns at once if it has)."""
    ts = _Timespec(deadline_ns // 1_000_000_000, deadline_ns % 1_000_000_000)
    while True:
        # ctypes releases the GIL for the call, so other threads run meanwhile.
        rc = _clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, ctypes.byref(ts), None)
        if rc != _EINTR:  # absolute sleeps resume exactly after a signal
            return


class SystemClock:
    """The host's clocks."""

    def monotonic_ns(self) -> int:
        return monotonic_ns()

    def monotonic(self) -> float:
        return monotonic_ns() / 1e9

    def time_ns(self) -> int:
        return time.time_ns()

    def time(self) -> float:
        return time.time()

    def sleep_until_ns(self, deadline_ns: int) -> None:
        sleep_until_ns(deadline_ns)

    def sleep(self, seconds: float) -> None:
        sleep_until_ns(monotonic_ns() + int(seconds * 1e9))


SYSTEM = SystemClock()

# A lockstep run starts at an arbitrary but fixed instant: far from zero (nothing may treat 0 as "never"),
# and CLOCK_REALTIME at a plausible date, so the stamps' range checks see what they would see live.
LOCKSTEP_START_NS = 1_000 * 10**9
LOCKSTEP_REALTIME_OFFSET_NS = 1_800_000_000 * 10**9


class LockstepClock:
    """Simulated time for programs run in one thread (see the module's docstring).

    `add_loop(deadlines, body)` registers a fixed-rate loop: `deadlines` is its
    bridge.realtime.DeadlineClock (built on this clock), `body()` one step of
    it, returning False when the loop has ended. A loop's own wait never
    moves time: its deadline is where the clock already stands.
    """

    def __init__(self, start_ns: int = LOCKSTEP_START_NS, realtime_offset_ns: int = LOCKSTEP_REALTIME_OFFSET_NS):
        self.now_ns = start_ns
        self.realtime_offset_ns = realtime_offset_ns
        self._loops: list = []     # heap of (next deadline, registration order, DeadlineClock, body)
        self._order = 0
        self._in_loop = False

    def monotonic_ns(self) -> int:
        return self.now_ns

    def monotonic(self) -> float:
        return self.now_ns / 1e9

    def time_ns(self) -> int:
        return self.now_ns + self.realtime_offset_ns

    def time(self) -> float:
        return self.time_ns() / 1e9

    def add_loop(self, deadlines, body) -> None:
        self._order += 1
        heapq.heappush(self._loops, (deadlines.deadline_ns(deadlines.tick + 1), self._order, deadlines, body))

    def sleep_until_ns(self, deadline_ns: int) -> None:
        if self._in_loop:       # a registered loop waiting for the deadline it is being run at
            return
        while self._loops and self._loops[0][0] <= deadline_ns:
            due, order, deadlines, body = heapq.heappop(self._loops)
            self.now_ns = max(self.now_ns, due)
            self._in_loop = True
            try:
                deadlines.wait()
                going = body()
            finally:
                self._in_loop = False
            if going is not False:
                heapq.heappush(self._loops, (deadlines.deadline_ns(deadlines.tick + 1), order, deadlines, body))
        self.now_ns = max(self.now_ns, deadline_ns)

    def sleep(self, seconds: float) -> None:
        self.sleep_until_ns(self.now_ns + int(seconds * 1e9))

    def remove_loop(self, body) -> None:
        """Stop running a loop (a program that has ended, or was killed)."""
        self._loops = [entry for entry in self._loops if entry[3] is not body]
        heapq.heapify(self._loops)
