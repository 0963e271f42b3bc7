"""The stability probe: hover, take one horizontal kick, and see whether the error dies out.

A trajectory's error is mostly the forced response to the reference, and once a
loop loses stability the vehicle's saturations (tilt clamp, |u| <= 1) turn the
growing oscillation into a bounded limit cycle, which never trips the batch
run's divergence check. So "where does the loop go unstable" is measured the
textbook way: hover at the reference's start point, push the vehicle sideways
with an impulse (1 N for 0.1 s on x and y: ~5 cm/s, a few centimetres) under
the scenario with its random parts off (no gusts, no noise, no dropouts: only
the kick excites the loop), and compare the error long after the kick with the
error just after it. A stable loop's response decays towards nothing (ratio
e^{-sigma 15 s}, well below one unless sigma is near zero); an unstable one
grows until a saturation (the GRNN's tanh, the tilt clamp) holds it in a limit
cycle (ratio near or above one). Small kicks keep the saturations out of the
way, so the probe measures the small-signal stability the linear analysis
predicts.
"""
from __future__ import annotations

import math

import numpy as np

from outer_loop.references import by_name
from tools.flights.batch_flight import COL, FlightResult, FlightSetup

NAME = "kick"                      # the experiment's name in tools.study.sweep
KICK_TIME_S = 12.0
KICK = {"impulse.time_s": KICK_TIME_S, "impulse.duration_s": 0.1, "impulse.force_n": [1.0, 1.0, 0.0]}
# The scenario's random parts off: the probe asks about the loop's small-signal stability, so nothing
# but the kick may excite it (the biases stay: they set the operating point).
QUIET = {"wind.gust_sigma_m_s": [0.0, 0.0, 0.0], "mocap.position_noise_m": 0.0, "mocap.yaw_noise_rad": 0.0,
         "mocap.tilt_noise_rad": 0.0, "mocap.dropout_probability": 0.0, "mocap.latency_jitter_s": 0.0,
         "imu.angle_noise_rad": 0.0, "imu.gyro_noise_rad_s": 0.0, "imu.climb_rate_noise_m_s": 0.0}
EARLY_S = (KICK_TIME_S, KICK_TIME_S + 5.0)     # the kick's response
LATE_S = (25.0, 35.0)                          # ten seconds later
SUSTAINED_RATIO = 1.0   # late / early RMS above this: the oscillation does not decay (neutral stability or worse)


def probe_scenario(scenario):
    """The scenario with its random parts off and the kick added."""
    return scenario.with_changes({**QUIET, **KICK})


def setup(profile, scenario, gains: str, seed: int = 0, impairment=None) -> FlightSetup:
    """The probe's flight: hover at 1 m, the probe scenario, the pose failsafes off.

    Off because at long latencies the stale-pose failsafe's level setpoints would step in between
    frames and damp the loop: the probe measures the law's loop, not the failsafe's."""
    return FlightSetup(profile, probe_scenario(scenario), gains, by_name("hover"), seed=seed, impairment=impairment,
                       stale_pose_s=math.inf, lost_pose_s=math.inf)


def decay_ratio(result: FlightResult, axis: str) -> float:
    """RMS of the axis's error about its late mean, over LATE_S / over EARLY_S (inf if it diverged, or a failsafe
    ended it early: the pose lost, the take-off timed out, or it came down on the floor).

    About the late mean: a law without integral action (ECPD) hovers with a steady offset under a
    constant bias, which is not an oscillation."""
    if result.diverged or result.pose_lost or result.takeoff_failed or result.touched_floor:
        return float("inf")
    t = result.log[:, COL["t"]]
    e = result.log[:, COL[axis]] - result.log[:, COL[axis + "_d"]]

    def within(window):
        m = (t >= window[0]) & (t <= window[1])
        if not m.any():
            raise ValueError(f"no samples in {window} (flight lasted {t[-1]:.1f} s)")
        return e[m]

    late = within(LATE_S)
    offset = late.mean()
    return float(np.sqrt(np.mean((late - offset) ** 2)) / np.sqrt(np.mean((within(EARLY_S) - offset) ** 2)))


def sustained(result: FlightResult, axis: str) -> bool:
    return decay_ratio(result, axis) > SUSTAINED_RATIO
