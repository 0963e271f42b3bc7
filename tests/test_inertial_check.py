"""The poses against the vehicle's own accelerometer (outer_loop.inertial_check, bridge.imu, sitl.accelerometer).

Pure parts on synthetic streams; the spoof that replaces the genuine stream is flown in lockstep in
tests/test_pose_spoofing.py."""
from __future__ import annotations

import math

import numpy as np
import pytest

from bridge import imu
from outer_loop.inertial_check import SCALES, InertialCheck
from sitl.accelerometer import Accelerometer

G = 9.81
SHORT, LONG = SCALES[0], SCALES[-1]


def _fly(check, seconds, offset=lambda t: np.zeros(3), bias=(0.0, 0.0, 0.0), noise=0.0, seed=0, start=0.0,
         imu_hz=50.0, pose_hz=30.0):
    """A vehicle flying a smooth horizontal figure and a slow vertical wave at 1 m: accelerometer readings at
    imu_hz (level attitude tilted as the acceleration asks, bias and noise added), poses at pose_hz moved by
    offset(t). Returns the time the check first failed (None if it did not)."""
    rng = np.random.default_rng(seed)
    w = 0.8

    def p(t):
        return np.array([0.5 * math.sin(w * t), 0.4 * math.sin(2 * w * t), 1.0 + 0.1 * math.sin(0.5 * t)])

    def a(t):
        return np.array([-0.5 * w * w * math.sin(w * t), -1.6 * w * w * math.sin(2 * w * t),
                         -0.025 * math.sin(0.5 * t)])

    t_imu, t_pose, t_end = start, start, start + seconds
    while t_imu < t_end or t_pose < t_end:
        if t_imu <= t_pose:
            acc = a(t_imu)
            eta = (math.atan2(-acc[1], acc[2] + G), math.atan2(acc[0], acc[2] + G), 0.3)   # lean into it
            f = imu.specific_force_of(acc, eta, G) + np.asarray(bias) + noise * rng.standard_normal(3)
            check.add_reading(t_imu, f, eta)
            t_imu += 1.0 / imu_hz
        else:
            check.add_pose(t_pose, p(t_pose) + offset(t_pose - start))
            if check.check() is not None:
                return t_pose
            t_pose += 1.0 / pose_hz
    return None


def test_a_world_acceleration_survives_the_wire_and_back():
    eta = (0.2, -0.1, 2.5)
    a = np.array([0.7, -1.2, 0.4])
    f = imu.specific_force_of(a, eta, G)
    assert np.allclose(imu.world_acceleration(f, eta, G), a)
    fields = imu.scaled_imu_fields(imu.specific_force_of(np.zeros(3), (0.0, 0.0, 0.0), G))
    assert fields == (0, 0, -round(1000 * G / imu.STANDARD_GRAVITY_M_S2))   # at rest, level: -1 g on FRD z
    assert np.allclose(imu.specific_force_flu(*fields), [0.0, 0.0, G], atol=0.01)
    assert imu.scaled_imu_fields([float("nan"), 1e9, -float("inf")]) == (0, -32767, 32767)   # clipped, FRD


def test_the_simulated_accelerometer_reads_gravity_at_rest_and_the_climb_when_it_climbs():
    rng = np.random.default_rng(1)
    acc = Accelerometer({"accel_bias_m_s2": [0.05, -0.04, 0.08], "accel_noise_m_s2": 0.2}, 0.002, G, rng, np.zeros(3))
    readings = []
    for _ in range(5000):
        acc.step(np.zeros(3), np.zeros(3))
        readings.append(acc.reading_flu.copy())
    r = np.array(readings[500:])
    assert np.allclose(r.mean(axis=0), [0.05, -0.04, G + 0.08], atol=0.02)
    assert r.std(axis=0) == pytest.approx([0.2] * 3, rel=0.15)     # the filtered reading's noise, as configured
    acc = Accelerometer({"accel_bias_m_s2": [0.0] * 3, "accel_noise_m_s2": 0.0}, 0.002, G, rng, np.zeros(3))
    for k in range(1, 1000):                                      # climbing at 1 m/s^2
        acc.step(np.array([0.0, 0.0, 0.002 * k]), np.zeros(3))
    assert acc.reading_flu == pytest.approx([0.0, 0.0, G + 1.0])


def test_poses_that_move_as_the_accelerometer_says_are_never_refused():
    check = InertialCheck(G)
    assert _fly(check, 120.0, noise=0.2, seed=3) is None
    assert check.failed_why is None and check.peak.max() > 0.0      # it did judge, and found nothing
    assert (check.peak < np.array([lim for _, lim in SCALES])).all()


def test_a_sudden_offset_velocity_is_refused_within_the_short_half_window():
    check = InertialCheck(G)
    dv = 2.0 * SHORT[1][1]
    failed = _fly(check, 60.0, offset=lambda t: np.array([0.0, dv * max(0.0, t - 20.0), 0.0]), noise=0.2)
    assert failed is not None and 20.0 < failed <= 20.0 + 1.2 * SHORT[0], failed
    assert "y beyond" in check.failed_why and check.check() == check.failed_why    # for good


def test_a_steady_offset_acceleration_too_small_for_the_short_scale_is_refused_by_the_long_one():
    a = 0.5 * (SHORT[1][2] / SHORT[0] + LONG[1][2] / LONG[0])   # between the two scales' reach
    assert a * SHORT[0] < SHORT[1][2] and a * LONG[0] > LONG[1][2]
    check = InertialCheck(G)
    failed = _fly(check, 60.0, offset=lambda t: np.array([0.0, 0.0, -0.5 * a * max(0.0, t - 20.0) ** 2]))
    assert failed is not None and failed <= 20.0 + 2.0 * LONG[0], failed
    assert f"in {LONG[0]:g} s" in check.failed_why and "z beyond" in check.failed_why


def test_the_bias_measured_at_rest_is_taken_off_and_a_large_one_refuses_the_flight():
    bias = np.array([0.2, -0.1, 0.15])
    rng = np.random.default_rng(0)
    check = InertialCheck(G)
    for k in range(200):
        check.add_reading(k * 0.02, imu.specific_force_of(np.zeros(3), (0.0, 0.0, 1.0), G) + bias
                          + 0.05 * rng.standard_normal(3), (0.0, 0.0, 1.0))
    assert np.allclose(check.calibrate(), bias, atol=0.02)
    # with the bias off, a flight with that bias is judged as one without (no bias of ~0.2 m/s^2 x 4 s)
    assert _fly(check, 60.0, bias=bias, start=10.0) is None
    big = InertialCheck(G)
    for k in range(200):
        big.add_reading(k * 0.02, [0.6, 0.0, G], (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="0.60 m/s.2 off gravity at rest"):
        big.calibrate()
    with pytest.raises(ValueError, match="no SCALED_IMU reading"):
        InertialCheck(G).calibrate()


def test_hostile_readings_are_counted_and_a_gap_restarts_the_integration():
    check = InertialCheck(G)
    check.add_reading(1.0, [0.0, 0.0, G], (0.0, 0.0, 0.0))
    check.add_reading(1.02, [math.nan, 0.0, G], (0.0, 0.0, 0.0))
    check.add_reading(1.04, [0.0, 0.0, G], (math.inf, 0.0, 0.0))
    check.add_reading(1.0, [0.0, 0.0, G], (0.0, 0.0, 0.0))       # not after the last one
    assert check.bad_readings == 3 and check.readings == 1
    for k in range(30):
        check.add_pose(1.0 + k / 30, (0.0, 0.0, 1.0))
        check.add_reading(1.02 + k / 30, [0.0, 0.0, G], (0.0, 0.0, 0.0))
    had = len(check._residuals)
    check.add_reading(3.0, [0.0, 0.0, G], (0.0, 0.0, 0.0))       # 1 s without a reading
    assert had > 0 and check.restarts == 1 and len(check._residuals) == 0


def test_poses_at_the_floor_are_not_judged():
    """A 0.5 m/s descent onto the floor whose impact fell between two readings: the poses stop, the readings
    never saw it. Judged, that is a 0.5 m/s gap; at the floor, it is not judged."""
    for floor, refused in ((0.0, False), (None, True)):
        check = InertialCheck(G, floor_z_m=floor)
        for k in range(500):    # 5 s down, 5 s on the floor
            t = k * 0.02
            check.add_reading(t, [0.0, 0.0, G], (0.0, 0.0, 0.0))
            check.add_pose(t, (0.0, 0.0, max(0.0, 2.5 - 0.5 * t)))
            check.check()
        assert (check.failed_why is not None) == refused, floor


def test_the_boot_clock_is_mapped_by_the_fastest_delivery_not_each_ones_jitter():
    check = InertialCheck(G)
    rng = np.random.default_rng(2)
    boots = np.arange(0.0, 5.0, 0.02)
    mapped = [check.local_time(b, 100.0 + b + 0.003 + abs(rng.normal(0.0, 0.01))) for b in boots]
    assert abs(mapped[-1] - (100.0 + boots[-1] + 0.003)) < 0.002
