"""Sensor models: motion capture (rate, latency, noise, dropouts) and the IMU.

The draws are made here, from the caller's generator, by compiled kernels
(numba's Generator: numpy's algorithms on the generator's own state, so numpy's
numbers, tests/test_estimator_and_sensors.py). The IMU's kernel draws
STEP_BLOCK steps at a time, called by the batch loop inside its compiled code
and by the live simulator through draw_imu; motion capture draws MOCAP_BLOCK
frames at a time, live and in batch. So one seed draws the same numbers in the
same order both ways. Nothing here keeps a clock.

Motion capture (OptiTrack-like): the k-th frame is captured at
t_k = k / rate; it carries the true pose at t_k plus noise, and reaches the
subscriber at t_k + latency_k (latency_k = latency + jitter * N(0, 1), never
below zero, so jitter can reorder frames); a dropped frame never arrives.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from bridge.kernel import kernel

# Columns of MocapDraws.noise: position x, y, z [m] then roll, pitch, yaw [rad].
MOCAP_NOISE_COLS = 6
# Columns of the IMU noise rows: roll, pitch, yaw [rad], gyro x, y, z [rad/s], climb rate [m/s].
IMU_NOISE_COLS = 7


class MocapDraws(NamedTuple):
    latency_s: np.ndarray   # (n,)
    dropped: np.ndarray     # (n,) bool
    noise: np.ndarray       # (n, 6)


def draw_mocap(mocap: dict, rng: np.random.Generator, n: int) -> MocapDraws:
    """Random parts of n successive mocap frames: n latencies (latency + jitter N(0, 1), never below zero),
    then n dropouts, then n noise rows, in that order from rng."""
    return _draw_blocks(mocap, rng, n, n)


MOCAP_BLOCK = 512   # frames drawn at a time, live and in batch, so one seed draws the same frames both ways
STEP_BLOCK = 500    # steps of IMU noise and wind drawn at a time, live (sitl.simulation) and in batch


def draw_mocap_frames(mocap: dict, rng: np.random.Generator, n: int) -> MocapDraws:
    """At least n frames' draws, made MOCAP_BLOCK at a time as the live emulator makes them (draw_mocap's)."""
    return _draw_blocks(mocap, rng, max(1, -(-n // MOCAP_BLOCK)) * MOCAP_BLOCK, MOCAP_BLOCK)


def _draw_blocks(mocap: dict, rng: np.random.Generator, n: int, block: int) -> MocapDraws:
    draws = MocapDraws(np.empty(n), np.empty(n, dtype=np.bool_), np.empty((n, MOCAP_NOISE_COLS)))
    scale = np.array([mocap["position_noise_m"]] * 3 + [mocap["tilt_noise_rad"]] * 2 + [mocap["yaw_noise_rad"]])
    _mocap_blocks(rng, float(mocap["latency_s"]), float(mocap["latency_jitter_s"]),
                  float(mocap["dropout_probability"]), scale, block, *draws)
    return draws


@kernel
def _mocap_blocks(rng, latency_s, jitter_s, p_drop, scale, block, latency, dropped, noise):
    """Fill the draws block by block (n a multiple of block), each as numpy would draw it: its latencies
    (np.maximum(latency, 0): NaN kept), its dropouts (rng.random() < p), its noise rows (scaled normals)."""
    for start in range(0, latency.shape[0], block):
        for i in range(start, start + block):
            v = latency_s + jitter_s * rng.standard_normal()
            latency[i] = v if (v >= 0.0 or math.isnan(v)) else 0.0
        for i in range(start, start + block):
            dropped[i] = rng.random() < p_drop
        for i in range(start, start + block):
            for k in range(MOCAP_NOISE_COLS):
                noise[i, k] = rng.standard_normal() * scale[k]


def imu_noise_scale(imu: dict) -> np.ndarray:
    """The standard deviation of each IMU noise column (IMU_NOISE_COLS), from the scenario's imu table."""
    return np.array([imu["angle_noise_rad"]] * 3 + [imu["gyro_noise_rad_s"]] * 3 + [imu["climb_rate_noise_m_s"]])


@kernel
def imu_noise_rows(rng, scale, out):
    """Rows of IMU noise into out (n, IMU_NOISE_COLS): a standard normal from rng per column, row by row, times
    the column's scale (as numpy's rng.standard_normal((n, 7)) * scale)."""
    for i in range(out.shape[0]):
        for k in range(IMU_NOISE_COLS):
            out[i, k] = rng.standard_normal() * scale[k]


def draw_imu(imu: dict, rng: np.random.Generator, n: int) -> np.ndarray:
    """IMU noise for n steps, shape (n, 7) (see IMU_NOISE_COLS), by imu_noise_rows."""
    out = np.empty((n, IMU_NOISE_COLS))
    imu_noise_rows(rng, imu_noise_scale(imu), out)
    return out
