"""Estimator on timestamped mocap samples; sensor and wind draws."""
from __future__ import annotations

import math

import numpy as np
import pytest

from outer_loop.estimator import PoseEstimator, load_estimator
from sitl.scenario import load_scenario
from sitl.sensors import draw_mocap
from sitl.wind import DrydenWind


def test_constant_velocity_is_tracked_exactly_and_latency_is_compensated():
    est = PoseEstimator(load_estimator())
    vel = np.array([0.5, -0.2, 0.1, 0.3])
    for k in range(60):  # 30 Hz, noise-free
        tc = k / 30.0
        est.update(tc, vel * tc)
    # Predict 12 ms past the last capture: exactly where the body is now.
    now = 59 / 30.0 + 0.012
    out, age = est.output(now)
    assert age == pytest.approx(0.012)
    assert out[:4] == pytest.approx(vel * now, abs=1e-6)
    assert out[4:] == pytest.approx(vel, abs=1e-5)


def test_stale_and_non_finite_samples_are_rejected_and_counted():
    est = PoseEstimator(load_estimator())
    assert est.update(1.0, np.zeros(4))
    assert not est.update(0.99, np.ones(4))       # older than the newest: never rewinds
    assert not est.update(1.0, np.ones(4))        # same time
    assert not est.update(1.1, np.array([0, math.nan, 0, 0]))
    assert est.rejected == 3
    out, _ = est.output(1.0)
    assert np.array_equal(out[:4], np.zeros(4))


def test_yaw_is_continuous_across_pi():
    est = PoseEstimator(load_estimator())
    rate = 0.5
    for k in range(40):
        tc = k / 30.0
        yaw = (math.pi - 0.3 + rate * tc + math.pi) % (2 * math.pi) - math.pi  # wraps at k ~ 18
        est.update(tc, np.array([0, 0, 0, yaw]))
    out, _ = est.output(39 / 30.0)
    assert out[3] == pytest.approx(math.pi - 0.3 + rate * 39 / 30.0, abs=1e-4)  # unwrapped
    assert out[7] == pytest.approx(rate, abs=1e-3)


def test_no_sample_means_no_estimate():
    _, age = PoseEstimator(load_estimator()).output(0.5)
    assert age == math.inf


def test_mocap_draws_follow_the_scenario():
    lab = load_scenario("lab").mocap
    d = draw_mocap(lab, np.random.default_rng(0), 100_000)
    assert d.dropped.mean() == pytest.approx(lab["dropout_probability"], abs=0.002)
    assert d.latency_s.mean() == pytest.approx(lab["latency_s"], abs=2e-5)
    assert d.noise[:, 0].std() == pytest.approx(lab["position_noise_m"], rel=0.02)
    assert d.noise[:, 5].std() == pytest.approx(lab["yaw_noise_rad"], rel=0.02)


def test_dryden_wind_statistics_and_series_equals_steps():
    wind = load_scenario("gusty").wind
    dt = 0.002
    a = DrydenWind(wind, dt, np.random.default_rng(4))
    b = DrydenWind(wind, dt, np.random.default_rng(4))
    series = a.series(500)
    steps = np.array([b.step() for _ in range(500)])
    assert np.allclose(series, steps, atol=1e-12)
    long = DrydenWind(wind, 0.05, np.random.default_rng(5)).series(200_000)
    assert long.mean(0) == pytest.approx(wind["mean_m_s"], abs=0.03)
    assert long.std(0) == pytest.approx(wind["gust_sigma_m_s"], rel=0.05)
    # correlation time L/V: autocorrelation at lag tau is 1/e
    g = long[:, 0] - long[:, 0].mean()
    lag = int(round(wind["gust_length_m"][0] / wind["airspeed_ref_m_s"] / 0.05))
    assert np.corrcoef(g[:-lag], g[lag:])[0, 1] == pytest.approx(math.exp(-1), abs=0.05)
