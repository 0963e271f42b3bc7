"""tools.flights.host_cpu: the hypervisor's stolen share of the CPU, from /proc/stat's counters."""
from __future__ import annotations

import pytest

from tools.flights.host_cpu import cpu_ticks, parse_cpu_line, stolen_share

# The layout of a real /proc/stat (Linux 6.1): the aggregate line, per-CPU lines, then other counters.
STAT = """cpu  1616375 0 146399 993194 4677 0 7696 108268 0 0
cpu0 757618 0 67821 554701 553 0 3187 54157 0 0
cpu1 858757 0 78578 438492 4124 0 4509 54110 0 0
intr 1 2 3
ctxt 99
"""


def test_the_aggregate_line_gives_steal_and_the_sum_of_the_eight_counters():
    assert parse_cpu_line(STAT) == (108268, 1616375 + 146399 + 993194 + 4677 + 7696 + 108268)


def test_the_share_is_the_stolen_part_of_the_ticks_between_two_readings():
    assert stolen_share((100, 1000), (150, 1200)) == pytest.approx(50 / 200)
    assert stolen_share(None, (150, 1200)) is None
    assert stolen_share((100, 1000), (100, 1000)) is None   # no time between: no share, not a division by zero


@pytest.mark.parametrize("text", ["", "intr 1 2\n", "cpu  1 2 3 4\n", "cpu0 1 2 3 4 5 6 7 8\n"])
def test_a_stat_without_a_full_aggregate_line_is_refused(text):
    with pytest.raises(ValueError):
        parse_cpu_line(text)


def test_an_unreadable_stat_reads_as_none(tmp_path):
    assert cpu_ticks(tmp_path / "missing") is None
    (tmp_path / "stat").write_text("garbage\n")
    assert cpu_ticks(tmp_path / "stat") is None


def test_this_machines_counters_move_forward():
    before = cpu_ticks()
    if before is None:
        pytest.skip("no /proc/stat here")
    sum(i * i for i in range(200_000))   # some CPU between the readings; the counters never go back
    after = cpu_ticks()
    assert after[1] >= before[1] and after[0] >= before[0]
    share = stolen_share(before, after)
    assert share is None or 0.0 <= share <= 1.0


def test_the_benchmark_counts_a_flight_on_time_only_when_both_loops_kept_their_schedule():
    from tools.bench.bench_live_vs_batch import ON_TIME_P99_MS, host_columns, kept_time

    def host(sitl, outer, stolen=0.01):
        return {"stolen_share": stolen, "sitl_lateness_p99_ms": sitl, "outer_lateness_p99_ms": outer}

    assert kept_time(host(0.1, 0.2))
    assert not kept_time(host(0.1, ON_TIME_P99_MS))   # the bound itself is late
    assert not kept_time(host(ON_TIME_P99_MS * 20, 0.2))
    assert not kept_time(host(None, 0.2))   # a loop that left no record kept nothing
    assert host_columns(host(0.1, 0.25, 0.123)).split() == ["12.3%", "0.25"]
    assert host_columns(host(None, None, None)).split() == ["n/a", "n/a"]


def test_a_flight_whose_records_are_missing_or_unreadable_still_reports_its_host(tmp_path):
    from tools.flights.live_experiment import host_timing

    bad = tmp_path / "outer.qblog"
    bad.write_bytes(b"not a log")
    for log in (tmp_path / "missing.qblog", bad):
        h = host_timing(0.02, None, log)
        assert h == {"stolen_share": 0.02, "sitl_lateness_p99_ms": None, "outer_lateness_p99_ms": None}
    h = host_timing(None, {"timing": {"lateness_us": {"p99": 1500.0}}}, bad)
    assert h["sitl_lateness_p99_ms"] == 1.5
