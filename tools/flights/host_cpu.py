"""How much of the CPU the host's hypervisor took while something ran (Linux's /proc/stat "steal").

A real-time flight on a virtual machine is only as punctual as the hypervisor lets its vCPUs
run: time "stolen" is time a runnable vCPU waited for a physical one, and no scheduling
priority inside the guest (SCHED_FIFO included) wins it back. A live flight's result carries
the share (tools.flights.live_experiment), so a comparison with its batch twin says what the host was
doing meanwhile.

    before = cpu_ticks(); ...; share = stolen_share(before, cpu_ticks())
"""
from __future__ import annotations

from pathlib import Path

PROC_STAT = Path("/proc/stat")
# The aggregate "cpu" line's first eight counters, in USER_HZ ticks: user nice system idle iowait irq
# softirq steal (guest time is already counted in user, so the later two columns are left out).
FIELDS = 8
STEAL = 7


def parse_cpu_line(text: str) -> tuple[int, int]:
    """(stolen ticks, all ticks) from /proc/stat's text; ValueError when its "cpu" line is missing or short
    (a kernel before 2.6.11 has no steal column)."""
    for line in text.splitlines():
        parts = line.split()
        if parts and parts[0] == "cpu":
            if len(parts) < FIELDS + 1:
                raise ValueError(f"/proc/stat's cpu line has {len(parts) - 1} counters, expected >= {FIELDS}")
            ticks = [int(v) for v in parts[1:FIELDS + 1]]
            return ticks[STEAL], sum(ticks)
    raise ValueError("/proc/stat has no aggregate cpu line")


def cpu_ticks(path: Path = PROC_STAT) -> tuple[int, int] | None:
    """The counters now, or None where there are none to read (not Linux, or an unreadable /proc)."""
    try:
        return parse_cpu_line(path.read_text())
    except (OSError, ValueError):
        return None


def percent(share: float | None, sep: str = "") -> str:
    """A share as a percentage to a tenth ("n/a" for None), for the tables that print it."""
    return "n/a" if share is None else f"{100 * share:.1f}{sep}%"


def stolen_share(before: tuple[int, int] | None, after: tuple[int, int] | None) -> float | None:
    """The fraction of CPU time stolen between two readings (None without both, or with no time between)."""
    if before is None or after is None or after[1] <= before[1]:
        return None
    return (after[0] - before[0]) / (after[1] - before[1])
