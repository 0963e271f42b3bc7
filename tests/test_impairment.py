"""Impairment files: validated before anything starts; the draws match what they ask for; batch applies them."""
from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

from bridge.config import ConfigError
from bridge.impairment import LINK_BLOCK, LinkDrawStream, LinkImpairment, load_impairment, rate_capped
from outer_loop.references import by_name
from sitl.scenario import load_scenario
from sitl.vehicle_profile import load_profile
from tools.flights.batch_flight import FlightSetup, fly
from tools.flights.metrics import tracking_rms

N = 20_000


@pytest.mark.parametrize("name", ["clean_lab", "poor_wifi", "mocap_outage", "loaded_cpu"])
def test_shipped_profiles_load(name):
    imp = load_impairment(name)
    assert imp.name == name and imp.description


@pytest.mark.parametrize("dist", ["normal", "uniform", "exponential"])
def test_drawn_latency_and_loss_match_the_request(dist):
    link = LinkImpairment(latency_s=0.040, jitter_s=0.008, jitter_distribution=dist, loss=0.05)
    d = link.draw(np.random.default_rng(1), N)
    assert abs(d.added_latency_s.mean() - 0.040) < 0.001
    assert d.added_latency_s.std() == pytest.approx(0.008, rel=0.10)
    assert abs(d.lost.mean() - 0.05) < 0.01


def test_gilbert_elliott_bursts_give_the_stationary_loss_in_runs():
    link = LinkImpairment(burst_enter=0.01, burst_exit=0.1, burst_loss=1.0)
    d = link.draw(np.random.default_rng(2), 200_000)
    assert abs(d.lost.mean() - link.mean_loss()) < 0.01
    runs = np.diff(np.flatnonzero(np.diff(np.r_[0, d.lost.astype(int), 0])))[::2]
    assert runs.mean() == pytest.approx(1 / 0.1, rel=0.15)        # mean burst length 1 / p_exit


def test_a_sample_draws_the_same_decision_however_it_is_reached():
    """Sample i's decision depends on (seed, link, i) only: the batch's first(n), a relay that starts late
    and one that reads backwards see the same numbers; another seed or link is another stream."""
    link = LinkImpairment(latency_s=0.03, jitter_s=0.005, loss=0.2, burst_enter=0.01, burst_exit=0.3, duplicate=0.1)
    n = 2 * LINK_BLOCK + 100
    batch = LinkDrawStream(link, 7, "mocap").first(n)
    assert len(batch.lost) == n and 0.15 < batch.lost.mean() < 0.35
    late = LinkDrawStream(link, 7, "mocap")
    for i in (n - 1, LINK_BLOCK + 3, LINK_BLOCK - 1, 5, 0):   # across blocks, in any order
        assert late.at(i) == (batch.added_latency_s[i], batch.lost[i], batch.duplicated[i])
    for other in (LinkDrawStream(link, 8, "mocap"), LinkDrawStream(link, 7, "command")):
        assert not np.array_equal(other.first(n).added_latency_s, batch.added_latency_s)
    with pytest.raises(ValueError, match="no link"):
        LinkDrawStream(link, 7, "video")
    with pytest.raises(ValueError, match="seed"):
        LinkDrawStream(link, -1, "mocap")
    with pytest.raises(ValueError, match="negative"):
        late.at(-1)


def test_the_relay_gives_frame_k_the_batch_decision_for_frame_k():
    """The live pose bridge numbers samples by the pose's sequence number, so a bridge that first hears
    frame 5000 still applies the batch emulation's draws to each frame; unnumbered payloads go on from the
    last number."""
    from bridge.lab.impaired_relay import ImpairedRelay

    link = LinkImpairment(latency_s=0.001, loss=0.3)
    entries = []
    relay = ImpairedRelay(link, 3, "mocap", lambda payload: None, entries.append)
    try:
        for k in range(5000, 5200):
            relay.submit(b"pose", {"seq": k}, k)
        relay.submit(b"junk", {"seq": -1})   # numbered 5200
        deadline = time.monotonic() + 10.0   # every kept sample is recorded once it is sent
        while len(entries) < 201 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        relay.close()
    batch = LinkDrawStream(link, 3, "mocap").first(5201)
    by_seq = {e["seq"]: e for e in entries if e["seq"] >= 0}
    assert sorted(by_seq) == list(range(5000, 5200))
    assert [by_seq[k]["lost"] for k in range(5000, 5200)] == list(batch.lost[5000:5200])
    assert [by_seq[k]["delay"] for k in range(5000, 5200)] == list(batch.added_latency_s[5000:5200])
    junk = next(e for e in entries if e["seq"] == -1)
    assert junk["delay"] == batch.added_latency_s[5200] and junk["lost"] == batch.lost[5200]


def test_an_unthreaded_relay_sends_each_sample_when_its_clock_reaches_it():
    """threaded=False (tools.flights.lockstep): nothing goes out until release_due is called at or after a sample's due
    time on the relay's clock; lost samples never, duplicates twice, each recorded at its real delay."""
    from bridge.clock import LockstepClock
    from bridge.lab.impaired_relay import ImpairedRelay

    link = LinkImpairment(latency_s=0.03, jitter_s=0.005, loss=0.2, duplicate=0.1)
    clock, sent, entries = LockstepClock(), [], []
    relay = ImpairedRelay(link, 5, "mocap", sent.append, entries.append, clock=clock, threaded=False)
    t0 = clock.monotonic()
    for k in range(100):
        relay.submit(bytes([k]), {"seq": k}, k)
    draws = LinkDrawStream(link, 5, "mocap").first(100)
    step_s = 0.0005
    for n in range(1, 200):      # 0.1 s on the relay's clock, in steps
        clock.now_ns += int(step_s * 1e9)
        due_by_now = {k for k in range(100) if not draws.lost[k] and draws.added_latency_s[k] <= n * step_s + 1e-12}
        assert relay.release_due()
        assert {p[0] for p in sent} == due_by_now
    kept = [k for k in range(100) if not draws.lost[k]]
    assert sorted(p[0] for p in sent) == sorted(kept + [k for k in kept if draws.duplicated[k]])
    applied = {e["seq"]: e["applied"] for e in entries if e["sent"] is not None}
    for k in kept:   # sent at the first step at or after its due time
        assert draws.added_latency_s[k] <= applied[k] < draws.added_latency_s[k] + step_s + 1e-9
    assert clock.monotonic() - t0 == pytest.approx(199 * step_s)


def test_rate_cap_keeps_at_most_the_cap():
    t = np.arange(0, 10, 1 / 120)
    keep = rate_capped(t, 30.0)
    assert keep.sum() == pytest.approx(300, abs=1)
    assert np.diff(t[keep]).min() >= 1 / 30 - 1e-9


def test_a_malformed_file_names_the_file_and_the_key(tmp_path):
    text = (load_impairment("poor_wifi").path and open(load_impairment("poor_wifi").path).read())
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("loss = 0.03", "loss = 1.7", 1))
    with pytest.raises(ConfigError, match=r"bad.toml: mocap.loss"):
        load_impairment(str(bad))
    p = subprocess.run([sys.executable, "-m", "tools.study.sweep", "--base", str(bad), "--x", "mocap.latency_s=0,0.1"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode != 0 and "bad.toml: mocap.loss" in p.stderr


def test_batch_flies_the_impairment_and_more_latency_costs_tracking():
    prof, lab = load_profile("qball2"), load_scenario("lab")
    clean = load_impairment("clean_lab")
    base = fly(FlightSetup(prof, lab, "ecpd_paper", by_name("lemniscate"), seed=0))
    same = fly(FlightSetup(prof, lab, "ecpd_paper", by_name("lemniscate"), seed=0, impairment=clean))
    assert np.array_equal(base.log, same.log)        # a clean file changes nothing
    slow = fly(FlightSetup(prof, lab, "ecpd_paper", by_name("lemniscate"), seed=0,
                           impairment=clean.with_mocap(latency_s=0.06)))
    lossy = fly(FlightSetup(prof, lab, "ecpd_paper", by_name("lemniscate"), seed=0,
                            impairment=clean.with_mocap(loss=0.3)))
    # the estimator predicts across latency, so 60 ms costs x tracking ~17 %, not more
    assert tracking_rms(slow)["x"] > 1.1 * tracking_rms(base)["x"]
    assert lossy.counters["frames_delivered"] < 0.75 * base.counters["frames_delivered"]



def test_batch_command_link_delay_and_loss_reach_the_vehicle():
    prof, lab = load_profile("qball2"), load_scenario("lab")
    clean = load_impairment("clean_lab")
    base = fly(FlightSetup(prof, lab, "ecpd_paper", by_name("lemniscate"), seed=0))
    from dataclasses import replace
    late = replace(clean, command=replace(clean.command, latency_s=0.08, loss=0.2))
    r = fly(FlightSetup(prof, lab, "ecpd_paper", by_name("lemniscate"), seed=0, impairment=late))
    assert 0.15 < r.counters["commands_lost"] / r.counters["control_steps"] < 0.25
    assert tracking_rms(r)["x"] > 1.1 * tracking_rms(base)["x"]
    assert base.counters["commands_lost"] == 0


def test_batch_flies_the_live_pose_failsafes():
    """Cycles whose newest pose is older than the stale limit get the level setpoint (counted); a pose older
    than LOST_POSE_S ends the flight as LAND would. For a direct law too, whose failsafe goes through
    the vehicle's own attitude loop (as live)."""
    from dataclasses import replace

    from outer_loop.cycle import LOST_POSE_S, STALE_POSE_S

    prof, lab = load_profile("qball2"), load_scenario("lab")
    clean = load_impairment("clean_lab")
    for gains in ("grnn_stable", "annc_paper"):
        calm = fly(FlightSetup(prof, lab, gains, by_name("lemniscate"), seed=0))
        assert calm.counters["stale_pose_cycles"] == 0 and not calm.failsafe_taken
        # A 10 ms stale limit: with 12 ms latency at 30 Hz nearly every cycle's pose is too old.
        short = fly(FlightSetup(prof, lab, gains, by_name("lemniscate"), seed=0, impairment=clean,
                                stale_pose_s=0.01))
        frac = short.counters["stale_pose_cycles"] / short.counters["control_steps"]
        assert 0.5 < frac < 1.0 and short.failsafe_taken and not short.pose_lost
        lost = fly(FlightSetup(prof, lab, gains, by_name("lemniscate"), seed=0,
                               impairment=replace(clean, mocap=replace(clean.mocap, latency_s=LOST_POSE_S))))
        assert lost.pose_lost and lost.steps < calm.steps and tracking_rms(lost)["x"] == float("inf")
    assert STALE_POSE_S < LOST_POSE_S
