"""Wind: a mean vector plus Dryden-type gusts, drawn from the caller's generator.

Each axis is the first-order Dryden form (the longitudinal component's
spectrum, Phi(w) = sigma^2 2L/(pi V) / (1 + (L w / V)^2)), i.e. a Gauss-Markov
process with correlation time L/V and standard deviation sigma, discretized
exactly: w[k+1] = a w[k] + sigma sqrt(1 - a^2) n[k], a = exp(-V dt / L).
The lateral and vertical Dryden components are second order; using the first
order form for them too keeps their variance and time scale and is the usual
simplification for a hovering vehicle (V is then a reference airspeed, not the
flight speed). The process starts in its stationary distribution.
"""
from __future__ import annotations

import numpy as np

from bridge.kernel import kernel


@kernel
def _gauss_markov(a, b, noise, y0, out):
    """out[k] = a out[k-1] + b noise[k] per column, from out[-1] = y0 (scipy's lfilter, same operations;
    compiled here because importing scipy.signal costs every sitl start a second)."""
    for i in range(noise.shape[1]):
        y = y0[i]
        for k in range(noise.shape[0]):
            y = b[i] * noise[k, i] + a[i] * y
            out[k, i] = y


class DrydenWind:
    """Gust state for one run; step() needs 3 standard normals per call."""

    def __init__(self, wind: dict, dt: float, rng: np.random.Generator):
        self.mean = np.asarray(wind["mean_m_s"], dtype=float)
        self.sigma = np.asarray(wind["gust_sigma_m_s"], dtype=float)
        tau = np.asarray(wind["gust_length_m"], dtype=float) / wind["airspeed_ref_m_s"]
        self.a = np.exp(-dt / tau)
        self.b = self.sigma * np.sqrt(1.0 - self.a ** 2)
        self.gust = self.sigma * rng.standard_normal(3)
        self.rng = rng

    def step(self) -> np.ndarray:
        """Air velocity in W [m/s] for the next step."""
        self.gust = self.a * self.gust + self.b * self.rng.standard_normal(3)
        return self.mean + self.gust

    def series(self, n: int) -> np.ndarray:
        """n successive air velocities, shape (n, 3); the same draws step() would make."""
        noise = self.rng.standard_normal((n, 3))
        out = np.empty((n, 3))
        _gauss_markov(self.a, self.b, noise, self.gust, out)
        if n:
            self.gust = out[-1].copy()
        return out + self.mean
