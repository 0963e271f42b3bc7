"""The simulated accelerometer: what the autopilot's IMU would read, for SCALED_IMU.

Each simulation step the vehicle's mean acceleration over the step (its
velocity change / dt, ground reaction and all) becomes a specific force in
FLU (bridge.imu.specific_force_of), plus the sensor's constant bias and white
noise, through a first-order low-pass at FILTER_HZ: ArduPilot's
INS_ACCEL_FILTER default, so what SCALED_IMU reports is a filtered reading as
ArduPilot's is. `accel_noise_m_s2` is the standard deviation of that filtered
reading; the noise before the filter is scaled so that it comes out so.

Only the live programs read it (the outer loop's inertial check); the batch
flight has no network and no one to spoof its poses, and does not model it.
Pure: the caller gives the generator and the state, step by step.
"""
from __future__ import annotations

import math

import numpy as np

from bridge.imu import specific_force_of
from sitl.vertical_controller import low_pass_gain

FILTER_HZ = 20.0
_BLOCK = 500   # noise rows drawn at a time


class Accelerometer:
    def __init__(self, imu: dict, dt: float, gravity_m_s2: float, rng: np.random.Generator, velocity_w):
        self.dt = dt
        self.gravity = gravity_m_s2
        self.bias = np.array(imu["accel_bias_m_s2"], dtype=float)
        self.alpha = float(low_pass_gain(dt, FILTER_HZ))   # the filter the vertical controller runs too
        # var(filtered) = var(input) * alpha / (2 - alpha) for this filter
        self._sigma_in = float(imu["accel_noise_m_s2"]) * math.sqrt((2.0 - self.alpha) / self.alpha)
        self._rng = rng
        self._noise = np.zeros((0, 3))
        self._i = 0
        self._v_before = np.array(velocity_w, dtype=float)
        self.reading_flu = np.array([0.0, 0.0, gravity_m_s2]) + self.bias   # at rest, level, before any step

    def step(self, velocity_w, eta_w) -> None:
        """One simulation step ended with this velocity [m/s, W] and attitude (phi, theta, psi)."""
        if self._i >= len(self._noise):
            self._noise = self._rng.standard_normal((_BLOCK, 3)) * self._sigma_in
            self._i = 0
        v = np.asarray(velocity_w, dtype=float)
        raw = specific_force_of((v - self._v_before) / self.dt, eta_w, self.gravity) + self.bias + self._noise[self._i]
        self._i += 1
        self._v_before = v.copy()
        self.reading_flu += self.alpha * (raw - self.reading_flu)
