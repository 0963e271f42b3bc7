"""Stress tests, flown live under every named impairment profile (bridge/impairments), the whole file applied
(pose link, MAVLink links, loop jitter, CPU load: tools.flights.live_experiment.fly_live): the vehicle stays near
its reference or a failsafe takes over cleanly, no non-finite command reaches the vehicle, nothing
crashes, and every failsafe the outer loop took is both in its report and in its per-cycle log.

About 20 s per profile: CI flies poor_wifi (the pose bridge, the MAVLink proxy both ways, telemetry gaps);
the others run by hand: pytest -m slow tests/test_live_stress.py."""
from __future__ import annotations

import json

import numpy as np
import pytest

from bridge.impairment import IMPAIRMENTS_DIR
from outer_loop.flight_log import COL, FAILSAFES, read_log
from outer_loop.references import by_name
from tools.flights.live_experiment import fly_live

CI_PROFILE = "poor_wifi"
PROFILES = [pytest.param(p, marks=() if p == CI_PROFILE else pytest.mark.slow)
            for p in sorted(p.stem for p in IMPAIRMENTS_DIR.glob("*.toml"))]
TRACK_S = 8.0    # of trajectory: a smoke test of the whole impaired chain, not a score
BOUND_M = 0.5    # the lab's cage is about 3 m across; an excursion this large from the reference is a failure


@pytest.mark.parametrize("profile", PROFILES)
def test_live_flight_under_a_named_profile_stays_bounded_or_fails_safe(tmp_path, profile):
    report = tmp_path / "outer.json"
    r = fly_live("grnn", "lemniscate", "lab", 0, tmp_path, duration=TRACK_S, impairment=profile,
                 extra_outer=("--settle", "1", "--report", str(report)))
    # Ended by its own LAND, or (a lossy telemetry link on a busy machine can lose three heartbeats in a row)
    # by the vehicle-lost failsafe: it stops commanding and the vehicle's own GUID_TIMEOUT levels it. Not a crash.
    lost = r["returncode"] == 3 and "vehicle lost: no vehicle HEARTBEAT" in r["stderr"]
    assert r["returncode"] == 0 or lost, r["stderr"]
    rep = json.loads(report.read_text())
    meta, log = read_log(r["log"])
    assert np.isfinite(log).all()
    assert lost or len(log) > 3500     # a vehicle-lost ending stops the log early
    logged = {FAILSAFES[int(f)] for f in log[:, COL["failsafe"]]} - {"none"}
    reported = set(rep["failsafe_events"])
    assert logged == reported, (logged, reported)
    assert "invalid_command" not in reported
    sitl = json.loads((tmp_path / "sitl-grnn-lemniscate.json").read_text())
    refused = {k: v for k, v in sitl["mavlink"]["rejected"].items() if "nonfinite" in k or "non_finite" in k}
    assert not any(refused.values()), refused
    host = r["host"]   # what the host did meanwhile, from the two programs' own records
    assert host["sitl_lateness_p99_ms"] == sitl["timing"]["lateness_us"]["p99"] / 1e3
    assert host["outer_lateness_p99_ms"] == pytest.approx(np.percentile(log[:, COL["lateness_us"]], 99) / 1e3)
    assert host["stolen_share"] is None or 0.0 <= host["stolen_share"] <= 1.0
    assert "CPU latency" in sitl["scheduling"]   # fly_live asks for the bound: held, or why not
    if lost:
        return   # the vehicle's own GUID_TIMEOUT flew the rest: nothing of the outer loop's left to score
    # Truth against the reference while tracking, unless a failsafe was flying the vehicle.
    truth = r["truth"]
    tt = np.interp(truth[:, 0], log[:, COL["realtime"]], log[:, COL["t_traj"]])
    ref = by_name("lemniscate")
    track = (tt > 2.0) & (tt < TRACK_S)
    err = np.array([np.linalg.norm(truth[i, 1:4] - ref.sample(t)[0:3]) for i, t in zip(np.nonzero(track)[0], tt[track], strict=True)])
    assert err.size > 500
    assert err.max() < BOUND_M or reported, f"{profile}: {err.max():.2f} m off with no failsafe"
