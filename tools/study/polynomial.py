"""Polynomials in s for the stability analysis (tools.study.stability): numpy.poly1d's arithmetic, to the bit,
without its cost.

The delay-margin search builds every loop again at each latency it tries, tens of thousands of
polynomial products a candidate; poly1d spent most of that in `trim_zeros` (a generic routine run on
every construction). `Poly` does what poly1d does with each operation, in the same order (products by
numpy.convolve, sums padded at the front, leading zeros dropped, Horner evaluation from zero, roots by
numpy.roots), so every margin is the same number; it checks the leading coefficient before trimming.
"""
from __future__ import annotations

import numpy as np


def _trimmed(c: np.ndarray) -> np.ndarray:
    """c without its leading zeros (one zero if all are), as poly1d stores it."""
    if c.shape[0] and c[0] != 0:
        return c
    nz = np.flatnonzero(c)
    return c[nz[0]:] if nz.shape[0] else np.zeros(1, dtype=c.dtype)


class Poly:
    """Coefficients highest power first, as numpy.poly1d."""

    __slots__ = ("coeffs",)
    __array_ufunc__ = None   # numpy scalars then leave `2.0 * p` to __rmul__ rather than make an object array

    def __init__(self, coeffs):
        c = np.atleast_1d(np.asarray(coeffs))
        if c.ndim != 1:
            raise ValueError("Polynomial must be 1d only.")
        self.coeffs = _trimmed(c)

    @classmethod
    def _of(cls, c: np.ndarray) -> "Poly":
        p = cls.__new__(cls)
        p.coeffs = _trimmed(c)
        return p

    def __mul__(self, other) -> "Poly":
        if np.isscalar(other):
            return Poly._of(self.coeffs * other)
        return Poly._of(np.convolve(self.coeffs, _coeffs(other)))

    def __rmul__(self, other) -> "Poly":
        if np.isscalar(other):
            return Poly._of(other * self.coeffs)
        return Poly._of(np.convolve(self.coeffs, _coeffs(other)))   # poly1d's order, self first

    def __add__(self, other) -> "Poly":
        a, b = self.coeffs, _coeffs(other)
        diff = b.shape[0] - a.shape[0]
        if diff > 0:
            a = np.concatenate((np.zeros(diff, a.dtype), a))
        elif diff < 0:
            b = np.concatenate((np.zeros(-diff, b.dtype), b))
        return Poly._of(a + b)

    __radd__ = __add__

    def __pow__(self, k: int) -> "Poly":
        if int(k) != k or k < 0:
            raise ValueError("Power to non-negative integers only.")
        res = np.array([1])
        for _ in range(int(k)):
            res = np.convolve(self.coeffs, _trimmed(res))
        return Poly._of(res)

    def __call__(self, x):
        x = np.asanyarray(x)
        y = np.zeros_like(x)
        for c in self.coeffs:
            y = y * x + c
        return y

    @property
    def roots(self) -> np.ndarray:
        return np.roots(self.coeffs)

    def __repr__(self) -> str:
        return f"Poly({self.coeffs.tolist()})"


def _coeffs(p) -> np.ndarray:
    if isinstance(p, Poly):
        return p.coeffs
    return Poly(p).coeffs
