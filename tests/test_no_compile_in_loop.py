"""Nothing compiles inside a real-time loop: sitl and outer-loop rehearse every kernel their loops call before
their clocks start (sitl.rehearsal, outer_loop.rehearsal), and each reports the kernels its loop compiled or
loaded from numba's cache after that (bridge.kernel_watch). Real processes over TCP and Zenoh: each is a fresh
interpreter whose kernels start unloaded, so a kernel the rehearsal missed shows up however warm the cache."""
from __future__ import annotations

import io
import json

import numpy as np
import pytest
from numba import njit

from bridge.kernel_watch import KernelWatch, OverrunWarning
from tools.flights.live_experiment import fly_live


@pytest.mark.parametrize("scheme", ["grnn", "annc"])
def test_a_live_flight_compiles_nothing_inside_either_loop(tmp_path, scheme):
    r = fly_live(scheme, "lemniscate", "lab", 0, tmp_path, duration=3.0, extra_outer=(
        "--settle", "1", "--report", str(tmp_path / "outer.json")), cpu_latency_us=-1)
    outer = json.loads((tmp_path / "outer.json").read_text())
    sitl = json.loads((tmp_path / f"sitl-{scheme}-lemniscate.json").read_text())
    assert r["returncode"] == 0, r["stderr"]
    assert sitl["autopilot"]["setpoints"] + sitl["autopilot"]["direct_setpoints"] > 500   # it flew guided
    assert outer["timing"]["compiled_in_loop"] == [], outer["timing"]
    assert sitl["timing"]["compiled_in_loop"] == [], sitl["timing"]


def test_the_watch_names_a_kernel_first_called_after_its_snapshot(monkeypatch):
    import bridge.frames as host   # any project module: the watch reads the kernels defined in it

    @njit
    def late_kernel(x):
        return x + 1.0

    late_kernel.py_func.__module__ = host.__name__
    monkeypatch.setattr(host, "late_kernel", late_kernel, raising=False)
    watch = KernelWatch()
    assert watch.compiled_since() == []
    late_kernel(1.0)
    assert watch.compiled_since() == ["bridge.frames.late_kernel"]

    out = io.StringIO()
    warn = OverrunWarning("sitl", watch, stream=out)
    assert not warn.check(9_000_000, 0, lambda: "idle")
    assert warn.check(25_000_000, 1, lambda: "stepping in GUIDED_NOGPS")
    assert warn.check(30_000_000, 2, lambda: "again")           # within a second of the last line: counted only
    line = out.getvalue()
    assert line.count("WARNING") == 1 and "25.0 ms" in line and "GUIDED_NOGPS" in line
    assert "compiled in the loop: bridge.frames.late_kernel" in line
    assert warn.summary() == {"overruns": 2, "worst_ms": 30.0, "compiled_in_loop": ["bridge.frames.late_kernel"]}
    assert np.isfinite(warn.summary()["worst_ms"])
