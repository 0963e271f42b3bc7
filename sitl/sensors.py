"""Sensor models: motion capture (rate, latency, noise, dropouts) and the IMU.

The draws are made here, from the caller's generator, as arrays: the batch
run draws a whole flight at once, the live simulator a sample at a time, and
both feed the same compiled loop code. Nothing here keeps a clock.

Motion capture (OptiTrack-like): the k-th frame is captured at
t_k = k / rate; it carries the true pose at t_k plus noise, and reaches the
subscriber at t_k + latency_k (latency_k = latency + jitter * N(0, 1), never
below zero, so jitter can reorder frames); a dropped frame never arrives.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

# Columns of MocapDraws.noise: position x, y, z [m] then roll, pitch, yaw [rad].
MOCAP_NOISE_COLS = 6
# Columns of the IMU noise rows: roll, pitch, yaw [rad], gyro x, y, z [rad/s], climb rate [m/s].
IMU_NOISE_COLS = 7


class MocapDraws(NamedTuple):
    latency_s: np.ndarray   # (n,)
    dropped: np.ndarray     # (n,) bool
    noise: np.ndarray       # (n, 6)


def draw_mocap(mocap: dict, rng: np.random.Generator, n: int) -> MocapDraws:
    """Random parts of n successive mocap frames."""
    latency = mocap["latency_s"] + mocap["latency_jitter_s"] * rng.standard_normal(n)
    np.maximum(latency, 0.0, out=latency)
    dropped = rng.random(n) < mocap["dropout_probability"]
    scale = np.array([mocap["position_noise_m"]] * 3
                     + [mocap["tilt_noise_rad"]] * 2 + [mocap["yaw_noise_rad"]])
    noise = rng.standard_normal((n, MOCAP_NOISE_COLS)) * scale
    return MocapDraws(latency, dropped, noise)


MOCAP_BLOCK = 512   # frames drawn at a time, live and in batch, so one seed draws the same frames both ways


def draw_mocap_frames(mocap: dict, rng: np.random.Generator, n: int) -> MocapDraws:
    """At least n frames' draws, made MOCAP_BLOCK at a time as the live emulator makes them."""
    blocks = [draw_mocap(mocap, rng, MOCAP_BLOCK) for _ in range(max(1, -(-n // MOCAP_BLOCK)))]
    return MocapDraws(*(np.concatenate([getattr(b, f) for b in blocks]) for f in MocapDraws._fields))


def draw_imu(imu: dict, rng: np.random.Generator, n: int) -> np.ndarray:
    """IMU noise for n steps, shape (n, 7) (see IMU_NOISE_COLS)."""
    scale = np.array([imu["angle_noise_rad"]] * 3 + [imu["gyro_noise_rad_s"]] * 3
                     + [imu["climb_rate_noise_m_s"]])
    return rng.standard_normal((n, IMU_NOISE_COLS)) * scale
