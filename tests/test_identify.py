"""outer_loop.identify: the fits recover a known response; the excitation is small, short and balanced."""
from __future__ import annotations

import numpy as np
import pytest

from outer_loop import identify


def test_a_known_first_order_plus_dead_time_response_is_recovered_through_noise():
    t = np.arange(0.0, 4.0, 0.01)
    u = np.where((t > 1.0) & (t < 1.6), 0.05, 0.0) - np.where((t >= 1.6) & (t < 2.2), 0.05, 0.0)
    y = 0.9 * identify.first_order(u, 0.01, 0.08, 0.12) + np.random.default_rng(0).normal(0.0, 5e-4, len(t))
    fit = identify.fit_lag(t, u, y)
    assert fit.gain == pytest.approx(0.9, rel=0.05)
    assert fit.delay_s == pytest.approx(0.08, abs=0.011)
    assert fit.tau_s == pytest.approx(0.12, rel=0.15)
    assert fit.r2 > 0.95


def test_a_command_that_never_moves_cannot_be_fitted():
    t = np.arange(0.0, 3.0, 0.01)
    with pytest.raises(ValueError, match="did not move"):
        identify.fit_lag(t, np.zeros_like(t), np.zeros_like(t))


def test_the_lift_off_delay_counts_from_the_first_climb_asked_to_5_cm_up():
    t = np.arange(0.0, 6.0, 0.01)
    climb = np.where(t >= 0.5, 0.3, 0.0)
    z = 0.09 + np.where(t > 3.0, 0.3 * (t - 3.0), 0.0)
    assert identify.liftoff_delay(t, climb, z, 0.0) == pytest.approx(2.5 + 0.05 / 0.3, abs=0.02)
    assert np.isnan(identify.liftoff_delay(t, climb, np.full_like(t, 0.09), 0.0))


def test_the_excitation_is_a_set_of_balanced_doublets_within_the_stated_limits():
    t = np.arange(0.0, identify.EXCITATION_S, 0.001)
    e = np.array([identify.excitation(x) for x in t])
    assert np.max(np.abs(e[:, 0:2])) <= identify.LEAN_STEP_RAD and np.max(np.abs(e[:, 2])) <= identify.CLIMB_STEP_M_S
    assert np.abs(e.sum(axis=0) * 0.001).max() < 1e-6          # each doublet nets to zero: no drift asked for
    assert np.all(e[t > identify.EXCITATION_S - 1.0] == 0.0)   # it ends at rest
