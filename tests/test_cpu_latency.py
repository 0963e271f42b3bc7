"""bridge.realtime.CpuLatencyHold: the kernel's CPU latency QoS request the real-time programs hold."""
from __future__ import annotations

import os
import struct

import pytest

from bridge.realtime import CPU_LATENCY_DEVICE, CpuLatencyHold, request_realtime
from outer_loop.main import build_parser as outer_parser
from sitl.main import build_parser as sitl_parser


def test_the_bound_is_written_as_the_kernels_s32_and_the_target_in_force_read_back(tmp_path):
    device = tmp_path / "cpu_dma_latency"   # a plain file takes the write and gives it back, as the device does
    device.write_bytes(b"")
    hold = CpuLatencyHold(25, str(device))
    assert hold.held and hold.in_force_us == 25
    assert struct.unpack("=i", device.read_bytes()) == (25,)
    assert hold.describe() == "CPU latency held at 25 us"
    hold.close()
    assert not hold.held
    hold.close()   # twice is harmless


def test_a_missing_or_forbidden_device_is_reported_and_nothing_is_held(tmp_path):
    hold = CpuLatencyHold(0, str(tmp_path / "absent"))
    assert not hold.held and "refused" in hold.reason and "absent" in hold.describe()


@pytest.mark.parametrize("bad", [-1, 2_000_000_001])
def test_a_bound_outside_the_kernels_range_is_refused(bad):
    with pytest.raises(ValueError):
        CpuLatencyHold(bad)


def test_request_realtime_holds_the_bound_only_when_asked(tmp_path):
    assert request_realtime(None).cpu_latency is None
    assert "CPU latency" not in request_realtime(None).describe()
    sched = request_realtime(None, 0)
    assert sched.cpu_latency is not None and "CPU latency" in sched.describe()
    sched.cpu_latency.close()


def test_on_this_kernel_the_target_in_force_is_the_bound_while_it_is_held():
    if not os.access(CPU_LATENCY_DEVICE, os.R_OK | os.W_OK):
        pytest.skip(f"{CPU_LATENCY_DEVICE} is not open to this user")
    hold = CpuLatencyHold(0)
    try:
        assert hold.held and hold.in_force_us == 0   # the least of every holder's: 0 is the floor
        with open(CPU_LATENCY_DEVICE, "rb") as f:
            assert struct.unpack("=i", f.read(4)) == (0,)
    finally:
        hold.close()


@pytest.mark.parametrize("parser", [sitl_parser, outer_parser])
def test_both_loops_ask_for_a_bound_only_when_told(parser):
    assert parser().parse_args([]).cpu_latency_us == -1
    assert parser().parse_args(["--cpu-latency-us", "0"]).cpu_latency_us == 0
    with pytest.raises(SystemExit):
        parser().parse_args(["--cpu-latency-us", "-2"])
