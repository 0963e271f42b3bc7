"""bridge.attitude_target: ArduCopter's reading of SET_ATTITUDE_TARGET, both ways."""
from __future__ import annotations

import math

import pytest

from bridge import attitude_target as at

SCALE = at.ClimbScale(up_m_s=2.5, down_m_s=1.5)  # ArduCopter defaults 250 / 150 cm/s
UP_DOWN = (SCALE.up_m_s, SCALE.down_m_s)


@pytest.mark.parametrize("thrust, climb", [
    (0.5, 0.0), (0.6, (0.6 - 0.5) * 2 * 2.5), (1.0, 2.5), (1.7, 2.5),
    (0.4, -(0.5 - 0.4) * 2 * 1.5), (0.0, -1.5), (-0.3, -1.5),
])
def test_thrust_is_a_climb_rate_scaled_asymmetrically(thrust, climb):
    assert at.thrust_to_climb_rate(thrust, *UP_DOWN) == pytest.approx(climb, abs=1e-12)


@pytest.mark.parametrize("climb", [-1.5, -0.7, 0.0, 0.3, 2.5])
def test_climb_rate_round_trips_through_thrust(climb):
    assert at.thrust_to_climb_rate(at.climb_rate_to_thrust(climb, *UP_DOWN), *UP_DOWN) == pytest.approx(climb)


def test_encode_decode_round_trip_in_world_frame():
    msg = at.encode(0.1, -0.2, 2.5, 0.4, 0.3, SCALE)
    assert msg.type_mask == 0
    d = at.decode(msg, SCALE)
    assert d.euler_w == pytest.approx((0.1, -0.2, 2.5), abs=1e-12)
    assert d.climb_rate_m_s == pytest.approx(0.3)
    # the feed-forward body rates are those of a pure yaw turn at 0.4 rad/s:
    # Euler rates W^-1 omega = (0, 0, 0.4)
    p, q, r = d.body_rates_flu
    phi, th = 0.1, -0.2
    psidot = (math.sin(phi) * q + math.cos(phi) * r) / math.cos(th)
    thetadot = math.cos(phi) * q - math.sin(phi) * r
    assert (psidot, thetadot) == pytest.approx((0.4, 0.0), abs=1e-12)


def test_identity_quaternion_points_the_nose_north():
    d = at.decode(at.AttitudeTarget(at.RATES_IGNORE, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.5), SCALE)
    assert d.euler_w == pytest.approx((0.0, 0.0, 0.0))
    assert d.body_rates_flu is None


def test_ned_yaw_east_is_world_yaw_minus_ninety():
    # Yaw +90 deg in NED (nose east) is psi = -90 deg in W (z up).
    half = math.pi / 4
    d = at.decode(at.AttitudeTarget(7, (math.cos(half), 0.0, 0.0, math.sin(half)), (0, 0, 0), 0.5), SCALE)
    assert d.euler_w[2] == pytest.approx(-math.pi / 2)


@pytest.mark.parametrize("mask, q, reason", [
    (at.THROTTLE_IGNORE | 7, (1, 0, 0, 0), "THROTTLE_IGNORE"),
    (at.BODY_ROLL_RATE_IGNORE, (1, 0, 0, 0), "partial body-rate"),
    (at.BODY_PITCH_RATE_IGNORE | at.BODY_YAW_RATE_IGNORE, (1, 0, 0, 0), "partial body-rate"),
    (7, (1.002, 0, 0, 0), "norm"),
    (7, (float("nan"), 0, 0, 0), "non-finite"),
    (at.ATTITUDE_IGNORE | at.RATES_IGNORE, (1, 0, 0, 0), "neither"),
])
def test_targets_arducopter_ignores_are_rejected(mask, q, reason):
    with pytest.raises(at.RejectedTarget, match=reason):
        at.decode(at.AttitudeTarget(mask, q, (0.0, 0.0, 0.0), 0.5), SCALE)


def test_quaternion_within_tolerance_is_accepted_and_normalized():
    d = at.decode(at.AttitudeTarget(7, (1.0009, 0, 0, 0), (0, 0, 0), 0.5), SCALE)
    assert d.euler_w == pytest.approx((0.0, 0.0, 0.0))


def test_rates_only_mask_128_and_thrust_as_thrust():
    d = at.decode(at.AttitudeTarget(at.ATTITUDE_IGNORE, (0, 0, 0, 0), (0.1, 0.2, 0.3), 1.4), SCALE,
                  thrust_is_thrust=True)
    assert d.euler_w is None
    assert d.body_rates_flu == pytest.approx((0.1, -0.2, -0.3))  # FRD -> FLU
    assert d.thrust == 1.0 and d.climb_rate_m_s is None
