"""Estimator on timestamped mocap samples; sensor and wind draws."""
from __future__ import annotations

import math

import numpy as np
import pytest

from outer_loop.estimator import PoseEstimator, load_estimator
from sitl.scenario import load_scenario
from sitl.sensors import (IMU_NOISE_COLS, MOCAP_BLOCK, MOCAP_NOISE_COLS, draw_imu, draw_mocap, draw_mocap_frames,
                          imu_noise_scale)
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
    assert np.array_equal(series, steps)
    long = DrydenWind(wind, 0.05, np.random.default_rng(5)).series(200_000)
    assert long.mean(0) == pytest.approx(wind["mean_m_s"], abs=0.03)
    assert long.std(0) == pytest.approx(wind["gust_sigma_m_s"], rel=0.05)
    # correlation time L/V: autocorrelation at lag tau is 1/e
    g = long[:, 0] - long[:, 0].mean()
    lag = int(round(wind["gust_length_m"][0] / wind["airspeed_ref_m_s"] / 0.05))
    assert np.corrcoef(g[:-lag], g[lag:])[0, 1] == pytest.approx(math.exp(-1), abs=0.05)


def test_compiled_draws_are_numpys_numbers():
    """The IMU and gust draws are compiled (numba's Generator.standard_normal on the generator's own state):
    they must be numpy's numbers, in numpy's order, or the same seed would fly other disturbances than the
    numpy draws sitl made before (and a numba upgrade could change every study result unnoticed)."""
    scenario = load_scenario("gusty")
    rng = np.random.default_rng(11)
    rng.standard_normal(5)   # a generator numpy has drawn from: the kernel continues its stream
    imu = draw_imu(scenario.imu, rng, 300)
    after = rng.standard_normal()
    ref = np.random.default_rng(11)
    ref.standard_normal(5)
    assert imu.shape == (300, IMU_NOISE_COLS)
    assert np.array_equal(imu, ref.standard_normal((300, IMU_NOISE_COLS)) * imu_noise_scale(scenario.imu))
    assert after == ref.standard_normal()

    dt = 0.002
    wind = DrydenWind(scenario.wind, dt, np.random.default_rng(12))
    series = wind.series(400)
    ref = np.random.default_rng(12)
    tau = np.asarray(scenario.wind["gust_length_m"]) / scenario.wind["airspeed_ref_m_s"]
    a = np.exp(-dt / tau)
    b = np.asarray(scenario.wind["gust_sigma_m_s"]) * np.sqrt(1.0 - a ** 2)
    gust = np.asarray(scenario.wind["gust_sigma_m_s"]) * ref.standard_normal(3)
    expected = []
    for n in ref.standard_normal((400, 3)):
        gust = b * n + a * gust
        expected.append(gust + np.asarray(scenario.wind["mean_m_s"]))
    assert np.array_equal(series, np.array(expected))
    assert np.array_equal(wind.gust, gust)


def test_compiled_mocap_draws_are_numpys_numbers():
    """draw_mocap_frames draws MOCAP_BLOCK frames at a time, each block as numpy would: latencies, dropouts,
    noise rows (the order the live emulator and earlier results rest on)."""
    mocap = dict(load_scenario("lab").mocap, latency_jitter_s=0.01, dropout_probability=0.2)
    d = draw_mocap_frames(mocap, np.random.default_rng(21), MOCAP_BLOCK + 1)
    assert len(d.latency_s) == 2 * MOCAP_BLOCK
    ref = np.random.default_rng(21)
    scale = np.array([mocap["position_noise_m"]] * 3 + [mocap["tilt_noise_rad"]] * 2 + [mocap["yaw_noise_rad"]])
    for b in range(2):
        part = slice(b * MOCAP_BLOCK, (b + 1) * MOCAP_BLOCK)
        lat = np.maximum(mocap["latency_s"] + mocap["latency_jitter_s"] * ref.standard_normal(MOCAP_BLOCK), 0.0)
        assert np.array_equal(d.latency_s[part], lat)
        assert np.array_equal(d.dropped[part], ref.random(MOCAP_BLOCK) < mocap["dropout_probability"])
        assert np.array_equal(d.noise[part], ref.standard_normal((MOCAP_BLOCK, MOCAP_NOISE_COLS)) * scale)
    assert d.dropped.any() and (d.latency_s >= 0).all() and (d.latency_s == 0).any()   # some were clamped
