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
from scipy.signal import lfilter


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
        for i in range(3):  # y[k] = a y[k-1] + b n[k], from y[-1] = gust
            out[:, i], _ = lfilter([self.b[i]], [1.0, -self.a[i]], noise[:, i],
                                   zi=[self.a[i] * self.gust[i]])
        if n:
            self.gust = out[-1].copy()
        return out + self.mean
