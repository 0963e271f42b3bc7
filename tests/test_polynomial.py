"""tools.study.polynomial.Poly: numpy.poly1d's arithmetic to the bit, and right where poly1d was not (a numpy
scalar times a poly1d is an array, so the stability model's steady-state filter was once miscomputed)."""
from __future__ import annotations

import numpy as np

from tools.study import stability
from tools.study.polynomial import Poly


def test_poly_computes_what_poly1d_computes_to_the_bit():
    rng = np.random.default_rng(3)
    for _ in range(50):
        a, b, c = (rng.normal(size=rng.integers(1, 8)).tolist() for _ in range(3))
        k, x = float(rng.normal()), 1j * rng.uniform(0.1, 50.0, 16)
        old = (np.poly1d(a) * np.poly1d(b) + k * np.poly1d(c)) ** 2 * np.poly1d(b) + 1.5
        new = (Poly(a) * Poly(b) + k * Poly(c)) ** 2 * Poly(b) + 1.5
        assert np.array_equal(old.coeffs, new.coeffs)
        assert np.array_equal(old(x), new(x))
        assert np.array_equal(np.sort_complex(old.roots), np.sort_complex(new.roots))
    assert np.array_equal((Poly([1.0, 2.0]) + Poly([-1.0, 0.0])).coeffs, np.poly1d([2.0]).coeffs)   # leading zero


def test_a_numpy_scalar_times_a_poly_is_a_polynomial_product():
    p, q = Poly([1.0, 2.0]), Poly([3.0, 4.0])
    assert np.array_equal((np.float64(2.0) * p * q).coeffs, [6.0, 20.0, 16.0])
    assert isinstance(np.poly1d([1.0, 2.0]) * 1.0, np.poly1d) and not isinstance(np.float64(2.0) * np.poly1d([1.0]),
                                                                                  np.poly1d)


def test_the_steady_state_filter_is_the_sum_it_stands_for():
    """_in_w(c, (n, d), 2) = (c0 + c1 w + c2 w^2) d^2 with w = n/d, for numpy-scalar coefficients too."""
    n, d = stability.pade(1.0 / 30.0)
    c = [1.0, -np.float64(1.7), np.float64(0.72)]
    s = 1j * np.array([0.5, 3.0, 20.0, 80.0])
    w = n(s) / d(s)
    want = sum(ck * w ** k for k, ck in enumerate(c)) * d(s) ** 2
    got = stability._in_w(c, (n, d), 2)(s)
    assert np.max(np.abs(got - want) / np.abs(want)) < 1e-12
