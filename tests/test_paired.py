"""The paired statistics the claim table's verdicts use (tools.study.paired), on data with a known answer."""
from __future__ import annotations

import math

import numpy as np
import pytest

from tools.study.paired import ALPHA, adjusted, compare, holm, p90_difference


def test_holm_adjusts_as_the_textbook_example_does():
    # sorted 0.005, 0.01, 0.03, 0.04 -> 4 x 0.005, 3 x 0.01, max(.., 2 x 0.03), max(.., 1 x 0.04)
    assert holm([0.01, 0.04, 0.03, 0.005]) == pytest.approx([0.03, 0.06, 0.06, 0.02])
    assert holm([0.5, 0.9]) == pytest.approx([1.0, 1.0])     # capped at 1, never below the one before


def test_a_scheme_ten_percent_better_on_every_draw_is_clearly_better():
    rng = np.random.default_rng(0)
    b = rng.uniform(0.01, 0.05, 20)              # the draws differ a lot from one another ...
    a = 0.9 * b * np.exp(rng.normal(0.0, 0.01, 20))   # ... and a is 10 % below b on each
    c = compare(a, b)
    assert c.ratio == pytest.approx(0.9, abs=0.01) and c.lo < 0.9 < c.hi
    assert c.p < 1e-4 and c.direction == -1 and (c.a_wins, c.b_wins) == (20, 0)
    # unpaired, the two 95 % intervals of the means overlap: only the pairing sees it
    half = [1.96 * x.std(ddof=1) / math.sqrt(20) for x in (a, b)]
    assert a.mean() + half[0] > b.mean() - half[1]


def test_the_interval_covers_the_true_ratio_about_95_times_in_100():
    rng = np.random.default_rng(1)
    covered = 0
    for _ in range(400):
        b = rng.uniform(0.01, 0.05, 20)
        a = b * 1.05 * np.exp(rng.normal(0.0, 0.1, 20))
        c = compare(a, b)
        covered += c.lo <= 1.05 <= c.hi
    assert 0.92 <= covered / 400 <= 0.98, covered


def test_no_difference_is_not_clear_and_identical_runs_give_p_one():
    rng = np.random.default_rng(2)
    b = rng.uniform(0.01, 0.05, 20)
    same = compare(b, b)
    assert same.p == 1.0 and same.direction == 0 and same.ratio == pytest.approx(1.0)
    noisy = compare(b * np.exp(rng.normal(0.0, 0.1, 20)), b)
    assert noisy.p > ALPHA


def test_a_failed_run_loses_its_draw_and_counts():
    b = np.full(10, 0.02)
    a = np.full(10, 0.01)
    a[:3] = math.inf                             # failed three draws, better on the seven others
    c = compare(a, b)
    assert (c.a_failed, c.b_failed, c.a_wins, c.b_wins) == (3, 0, 7, 3)
    assert c.ratio == pytest.approx(0.5)         # over the draws both flew
    all_failed = compare(np.full(10, math.nan), b)
    assert all_failed.direction == 1 and all_failed.p < ALPHA and math.isnan(all_failed.ratio)


def test_the_family_correction_turns_a_lone_small_p_into_a_tie():
    """One real 3 % difference on 12 draws (p about 0.012 alone) among 30 comparisons of no difference: clear
    alone, not after Holm's correction over the 31; a large difference stays clear."""
    rng = np.random.default_rng(0)
    b = rng.uniform(0.01, 0.05, 12)
    borderline = compare(b * np.exp(rng.normal(-0.03, 0.05, 12)), b)
    big = compare(0.5 * b, b)
    nulls = {f"null{k}": compare(b * np.exp(rng.normal(0.0, 0.1, 12)), b) for k in range(29)}
    adj = adjusted({"one": borderline, "big": big} | nulls)
    assert borderline.p < ALPHA and not adj["one"].clear and adj["one"].verdict() == 0
    assert adj["big"].clear and adj["big"].verdict() == -1
    assert all(adj[k].p_adjusted >= nulls[k].p for k in nulls)


def test_the_p90_difference_has_a_paired_bootstrap_interval_that_is_reproducible():
    rng = np.random.default_rng(4)
    b = rng.uniform(0.02, 0.06, 20)
    a = b - 0.01 + rng.normal(0.0, 0.001, 20)
    d, lo, hi = p90_difference(a, b, 0.95, seed=7)
    assert d == pytest.approx(-0.01, abs=0.003) and lo < d < hi < 0
    assert p90_difference(a, b, 0.95, seed=7) == (d, lo, hi)
    tie = p90_difference(b + rng.normal(0.0, 0.005, 20), b, 0.95, seed=7)
    assert tie[1] < 0 < tie[2]
