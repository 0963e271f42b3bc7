"""The lockstep live flights the live-vs-batch tests share (tools.flights.lockstep): fly one, and check that it landed,
disarmed and scored within 5 % of the batch flight of the same plan, seed and scenario on every axis."""
from __future__ import annotations

import json

import pytest

from outer_loop.flight_log import COL, PHASES, read_log
from outer_loop.laws import LAWS
from tools.flights import lockstep
from tools.flights.live_experiment import batch_score

LIVE_S = 20.0   # of trajectory: scored over 10-20 s, live and batch alike (the README's flight does the full 35 s)
SETTLE_S = 2.0
AXES = ("x", "y", "z", "psi_deg")


def fly(out, scheme, trajectory="lemniscate", extra_outer=()):
    return lockstep.fly(scheme, trajectory, "lab", 0, out, duration=LIVE_S,
                        extra_outer=("--settle", str(SETTLE_S), "--report", str(out / f"{scheme}-{trajectory}.json"),
                                     *extra_outer))


def lands_disarms_and_matches_the_batch_run(r, scheme, out, trajectory="lemniscate"):
    assert r["returncode"] == 0, r["stderr"]
    assert "landed and disarmed" in r["stdout"]
    meta, log = read_log(r["log"])
    assert meta["scheme"] == scheme
    phases = {PHASES[int(p)] for p in log[:, COL["phase"]]}
    assert {"takeoff", "settle", "track", "hold", "land"} <= phases
    assert log[:, COL["t_traj"]].max() >= LIVE_S
    rep = json.loads((out / f"{scheme}-{trajectory}.json").read_text())
    assert rep["exit_code"] == 0 and rep["failsafe_events"] == {"planned_land": 1}
    # The batch loop flies the same plan on the same seeded draws (tools.flights.batch_flight): every axis within 5 %.
    batch = batch_score(LAWS[scheme].default_gains, trajectory, "lab", 0, duration=LIVE_S, settle_s=SETTLE_S)
    for axis in AXES:
        assert r["score"][axis] == pytest.approx(batch[axis], rel=0.05), (axis, r["score"], batch)
