"""Fixed-rate loops on absolute deadlines, and how late they wake.

Both processes (`sitl`, `outer-loop`) run a fixed-rate loop; this is the one
module that owns that, so they measure lateness the same way. It lives in
`bridge` because that is the one package both may import.

- The wait is on an absolute deadline (bridge.clock: clock_nanosleep on
  the host's CLOCK_MONOTONIC, or a lockstep run's simulated time): the
  deadline is k * period from the start, so a late wake-up never shifts
  later ones (sleep(period) would accumulate every delay). We never spin: under
  SCHED_FIFO a spinning process on two cores starves everything else.
- SCHED_FIFO is asked for when the process may have it (root or
  CAP_SYS_NICE / RLIMIT_RTPRIO); the policy actually obtained is reported.
- The kernel's CPU latency QoS (/dev/cpu_dma_latency) can be asked to keep
  every idle CPU able to wake within a bound (--cpu-latency-us; at 0 us idle
  CPUs poll instead of sleeping, as cyclictest and real-time tuning guides
  have them do).
  On a virtual machine this matters most: a vCPU that halts between two
  ticks waits for its hypervisor to run it again, and that wait shows as
  stolen time that no priority inside the guest wins back. That polling is
  the kernel's idle loop, not ours: any runnable task still gets the CPU.
- LatenessStats keeps a 1 us histogram (no allocation per sample), so
  percentiles over an hour-long run cost the same as over a second.
"""
from __future__ import annotations

import math
import os
import signal
import time
import struct
from dataclasses import dataclass

import numpy as np

from bridge.clock import SYSTEM


@dataclass(frozen=True)
class Scheduling:
    policy: str     # "SCHED_FIFO" or "SCHED_OTHER"
    priority: int
    reason: str     # why we did not get SCHED_FIFO ("" when we did)
    cpu_latency: "CpuLatencyHold | None" = None   # held for the process's life when asked for

    def describe(self) -> str:
        policy = (f"SCHED_FIFO priority {self.priority}" if self.policy == "SCHED_FIFO"
                  else f"SCHED_OTHER ({self.reason})")
        return policy if self.cpu_latency is None else f"{policy}; {self.cpu_latency.describe()}"


CPU_LATENCY_DEVICE = "/dev/cpu_dma_latency"
CPU_LATENCY_MAX_US = 2_000_000_000   # the kernel's default target (PM_QOS_CPU_LATENCY_DEFAULT_VALUE): no bound


class CpuLatencyHold:
    """A request to the kernel's CPU latency QoS, held while this object's file stays open (the kernel drops
    the request when it closes, at close() or when the process ends), and what came of it."""

    def __init__(self, max_us: int, device: str = CPU_LATENCY_DEVICE):
        self.requested_us, self.fd, self.reason, self.in_force_us = max_us, None, "", None
        if not 0 <= max_us <= CPU_LATENCY_MAX_US:
            raise ValueError(f"CPU latency {max_us} us: not in [0, {CPU_LATENCY_MAX_US}]")
        try:
            fd = os.open(device, os.O_RDWR)
        except OSError as e:
            self.reason = f"refused: {device}: {e.strerror or e}"
            return
        try:
            os.write(fd, struct.pack("=i", max_us))
            os.lseek(fd, 0, os.SEEK_SET)
            got = os.read(fd, 4)   # the target now in force: the least of every holder's
            self.in_force_us = struct.unpack("=i", got)[0] if len(got) == 4 else None
        except OSError as e:
            os.close(fd)
            self.reason = f"refused: {device}: {e.strerror or e}"
            return
        self.fd = fd

    @property
    def held(self) -> bool:
        return self.fd is not None

    def describe(self) -> str:
        if not self.held:
            return f"CPU latency not bounded ({self.reason})"
        return f"CPU latency held at {self.requested_us} us" + (
            f" ({self.in_force_us} us in force)" if self.in_force_us not in (None, self.requested_us) else "")

    def close(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None


def add_cpu_latency_arg(ap) -> None:
    """--cpu-latency-us for a program whose loop must wake on time (CpuLatencyHold). Not asked by default: the
    bound is system-wide while held and costs power, and where CPUs share a core (a virtual machine's vCPUs
    often do) the polling slows the other processes' work; a flight that must keep time asks for it
    (tools.flights.live_experiment does)."""
    from bridge import cli

    ap.add_argument("--cpu-latency-us", type=cli.integer(-1, CPU_LATENCY_MAX_US), default=-1,
                    help="ask the kernel (/dev/cpu_dma_latency) to keep every idle CPU's wake-up within this "
                         "while the program runs: 0 keeps idle CPUs polling, which spares a virtual machine's "
                         "loops the hypervisor's wake-up delays and costs power and the other processes' "
                         "throughput; -1 = do not ask (the default)")


# The link-impairment programs emulate a network: they only wait and forward, and must not be delayed by the
# loops' CPU use (sitl asks for 50, outer-loop for 40), or the impairment applied would not be the one asked.
NETWORK_RT_PRIORITY = 60


def add_network_priority_arg(ap) -> None:
    """--rt-priority for a program that emulates a network (ask for it before any thread starts)."""
    from bridge import cli

    ap.add_argument("--rt-priority", type=cli.integer(0, 99), default=NETWORK_RT_PRIORITY,
                    help="SCHED_FIFO priority to ask for (0 = do not): above the loops', as a network is not "
                         "slowed by their CPU use")
    add_cpu_latency_arg(ap)


def request_realtime(priority: int | None, cpu_latency_us: int = -1) -> Scheduling:
    """Ask for SCHED_FIFO at `priority` (None: do not ask) and, with cpu_latency_us >= 0, hold the CPU latency
    QoS at that bound for the rest of the process (CpuLatencyHold); report what we got."""
    hold = CpuLatencyHold(cpu_latency_us) if cpu_latency_us >= 0 else None
    if priority is None:
        return Scheduling("SCHED_OTHER", 0, "not requested", hold)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError) as e:
        return Scheduling("SCHED_OTHER", 0, f"SCHED_FIFO refused: {e.strerror or e}", hold)
    return Scheduling("SCHED_FIFO", priority, "", hold)


class LatenessStats:
    """Wake-up lateness (wake - deadline) and period jitter of a fixed-rate loop."""

    HIST_US = 20_000  # 1 us bins to 20 ms; later wakes fall in the overflow bin

    def __init__(self, period_ns: int):
        self.period_ns = period_ns
        self.hist = np.zeros(self.HIST_US + 1, dtype=np.int64)
        self.count = 0
        self.max_ns = 0
        self.misses = 0          # woke after the next deadline had already passed
        self.over_1ms = 0
        self._last_wake_ns: int | None = None
        self._jitter_sum = 0.0   # of (period - nominal)^2, ns^2
        self._jitter_max_ns = 0

    def record(self, deadline_ns: int, wake_ns: int) -> None:
        late = max(0, wake_ns - deadline_ns)
        self.count += 1
        self.hist[min(late // 1000, self.HIST_US)] += 1
        self.max_ns = max(self.max_ns, late)
        if late >= self.period_ns:
            self.misses += 1
        if late > 1_000_000:
            self.over_1ms += 1
        if self._last_wake_ns is not None:
            dev = abs((wake_ns - self._last_wake_ns) - self.period_ns)
            self._jitter_sum += float(dev) ** 2
            self._jitter_max_ns = max(self._jitter_max_ns, dev)
        self._last_wake_ns = wake_ns

    def percentile_us(self, q: float, cumulative: np.ndarray | None = None) -> float:
        """Upper edge of the 1 us bin holding the q-th percentile (q in [0, 100])."""
        if self.count == 0:
            return float("nan")
        rank = max(1, math.ceil(q / 100.0 * self.count))
        cum = np.cumsum(self.hist) if cumulative is None else cumulative
        idx = int(np.searchsorted(cum, rank, side="left"))
        return self.max_ns / 1e3 if idx >= self.HIST_US else float(idx + 1)

    def summary(self) -> dict:
        n_periods = max(self.count - 1, 1)
        cum = np.cumsum(self.hist)
        return {
            "samples": self.count,
            "lateness_us": {f"p{q:g}": self.percentile_us(q, cum) for q in (50, 90, 99, 99.9)}
            | {"max": self.max_ns / 1e3},
            "period_jitter_us": {"rms": (self._jitter_sum / n_periods) ** 0.5 / 1e3,
                                 "max": self._jitter_max_ns / 1e3},
            "misses": self.misses,
            "over_1ms": self.over_1ms,
        }

    def one_line(self) -> str:
        s = self.summary()
        lat = s["lateness_us"]
        return (f"lateness p50 {lat['p50']:.0f} p99 {lat['p99']:.0f} p99.9 {lat['p99.9']:.0f} "
                f"max {lat['max']:.0f} us; misses {s['misses']}, >1ms {s['over_1ms']} of {s['samples']}")


LOOP_JITTER_STREAM = 7   # the loop jitter's own generator, seeded [seed, this]: no other draw moves with it


class DeadlineClock:
    """Tick k is due at start + k * period; wait() sleeps to the next due tick.

    The caller runs one step per tick. When it falls behind (a wake after the
    next deadline), wait() returns at once for each missed tick, so simulated
    time stays locked to the wall clock; beyond `max_catch_up` ticks behind it
    gives up on the lost time and re-anchors (counted in `slips`).

    Loop-period jitter (an impairment file's process.loop_jitter_s): with
    `jitter_s` > 0 each wake is put off by |N(0, jitter_s)| (a scheduler can
    only be late), drawn from `rng`, so the loop's own lateness statistics
    show the jitter applied on top of the machine's.
    """

    def __init__(self, period_ns: int, max_catch_up: int = 50, start_ns: int | None = None,
                 jitter_s: float = 0.0, rng=None, clock=SYSTEM):
        self.period_ns = period_ns
        self.max_catch_up = max_catch_up
        self.clock = clock
        self.start_ns = clock.monotonic_ns() if start_ns is None else start_ns
        self.tick = 0
        self.slips = 0
        self.stats = LatenessStats(period_ns)
        if jitter_s < 0 or (jitter_s > 0 and rng is None):
            raise ValueError("loop jitter needs jitter_s >= 0 and a generator")
        self.jitter_ns = jitter_s * 1e9
        self.rng = rng

    def deadline_ns(self, tick: int) -> int:
        return self.start_ns + tick * self.period_ns

    def wait(self) -> int:
        """Sleep until the next tick is due; return its number."""
        self.tick += 1
        deadline = self.deadline_ns(self.tick)
        if self.jitter_ns > 0:
            self.clock.sleep_until_ns(deadline + int(abs(self.rng.normal(0.0, self.jitter_ns))))
        else:
            self.clock.sleep_until_ns(deadline)
        wake = self.clock.monotonic_ns()
        self.stats.record(deadline, wake)
        behind = (wake - deadline) // self.period_ns
        if behind > self.max_catch_up:
            self.slips += 1
            self.start_ns += behind * self.period_ns
        return self.tick


def aligned_start_ns(now_ns: int, anchor_ns: int, period_ns: int, offset_ns: int) -> int:
    """The first instant at or after now_ns on the grid anchor_ns + offset_ns + k period_ns (k any integer):
    a loop started there wakes offset_ns after each of another loop's ticks (anchor_ns: one of them)."""
    base = anchor_ns + offset_ns
    return base + -(-(now_ns - base) // period_ns) * period_ns


class StopFlag:
    """What a stop signal sets, safe to set inside a signal handler: a plain flag, no lock. A handler runs in the
    main thread between two bytecodes, possibly while that thread holds a lock it would then wait for forever:
    threading.Event.set takes the Event's own lock, which the main thread holds for a moment inside Event.wait
    (a mocap-bridge SIGTERMed in CI hung there for 22 minutes). Its wait() sleeps in short steps instead."""

    POLL_S = 0.05

    def __init__(self):
        self._set = False

    def set(self) -> None:
        self._set = True

    def is_set(self) -> bool:
        return self._set

    def wait(self, timeout: float | None = None) -> bool:
        """Until set or timeout [s] (None: until set); whether it is set."""
        end = None if timeout is None else time.monotonic() + timeout
        while not self._set:
            left = self.POLL_S if end is None else min(self.POLL_S, end - time.monotonic())
            if left <= 0:
                break
            time.sleep(left)
        return self._set


def stop_flag_on_signals() -> StopFlag:
    """A StopFlag that SIGINT and SIGTERM set."""
    stop = StopFlag()
    on_stop_signals(lambda _name: stop.set())
    return stop


def on_stop_signals(callback) -> None:
    """SIGINT and SIGTERM call callback(signal name): the process ends its loop its own way. The callback runs
    inside the signal handler: it must take no lock (set a flag: StopFlag, an attribute)."""
    def handler(signum, _frame):
        callback(signal.Signals(signum).name)
    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def percentiles(values, qs=(50, 90, 99, 99.9)) -> dict:
    v = np.asarray(list(values), dtype=float)
    if v.size == 0:
        return {f"p{q:g}": math.nan for q in qs}
    return {f"p{q:g}": float(np.percentile(v, q)) for q in qs} | {"max": float(v.max()), "n": int(v.size)}
