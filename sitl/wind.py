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
def gust_step(rng, a, b, gust, mean, out):
    """One step of the three gust processes in place, gust = a gust + b n (n: 3 standard normals from rng, in
    axis order), and the air velocity out = mean + gust. DrydenWind steps through it, and the batch loop calls it
    inside its compiled code: one kernel, the same numbers both ways."""
    for i in range(3):
        gust[i] = b[i] * rng.standard_normal() + a[i] * gust[i]
        out[i] = gust[i] + mean[i]


@kernel
def gust_series(rng, a, b, gust, mean, out):
    for k in range(out.shape[0]):
        gust_step(rng, a, b, gust, mean, out[k])


class DrydenWind:
    """Gust state for one run (gust, advanced in place); step() needs 3 standard normals per call."""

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
        out = np.empty(3)
        gust_step(self.rng, self.a, self.b, self.gust, self.mean, out)
        return out

    def series(self, n: int) -> np.ndarray:
        """n successive air velocities, shape (n, 3); the same draws step() would make."""
        out = np.empty((n, 3))
        gust_series(self.rng, self.a, self.b, self.gust, self.mean, out)
        return out
