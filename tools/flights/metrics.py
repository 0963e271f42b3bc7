"""Figures of merit of docs/MODEL.md: RMS of the tracking errors over a window, and P_imp%."""
from __future__ import annotations

import math

import numpy as np
# Student's t quantile from scipy.special: scipy.stats would cost every tool process 0.5 s more to import
from scipy.special import stdtrit

from tools.flights.batch_flight import COL, FlightResult

AXES = ("x", "y", "z", "psi")
WINDOW_S = (10.0, 35.0)
# A flight that stays bounded but tracks with a position error RMS above this has lost its trajectory (half
# the lemniscate's x amplitude, a third of the circle's radius): a loop that lost stability and sits in a
# bounded limit cycle (the tilt clamp and |u| <= 1 keep it far below the 10 m divergence rule). Counted as
# a failed flight by the tuning rule and the experiment tables, its score kept.
LOST_TRACK_POS_RMS_M = 0.25


def window_mask(t: np.ndarray, window: tuple[float, float]) -> np.ndarray:
    """The samples of trajectory time t inside the window (its ends included, to a rounding)."""
    return (t >= window[0] - 1e-9) & (t <= window[1] + 1e-9)


def tracking_scores(t: np.ndarray, truth: np.ndarray, reference: np.ndarray,
                    window: tuple[float, float] = WINDOW_S, min_samples: int = 1) -> dict[str, float]:
    """The one scoring function: RMS of x~, y~, z~ [m], psi~ [deg] (wrapped) and pos~ [m] over the window of
    trajectory time t, truth against reference ((n, 4): x, y, z [m], psi [rad]). Every runner's flight is
    scored by it (tools.flights.result.Flight.scores); ValueError with fewer than min_samples in the window."""
    m = window_mask(np.asarray(t), window)
    if m.sum() < min_samples:
        raise ValueError(f"only {int(m.sum())} samples in the window {window}"
                         + (f" (the flight's trajectory time reached {float(np.max(t)):.1f} s)" if len(t) else ""))
    err = np.asarray(truth)[m, 0:4] - np.asarray(reference)[m, 0:4]
    err[:, 3] = (err[:, 3] + math.pi) % (2 * math.pi) - math.pi
    out = {a: float(np.sqrt(np.mean(err[:, i] ** 2))) for i, a in enumerate(("x", "y", "z"))}
    out["psi_deg"] = math.degrees(float(np.sqrt(np.mean(err[:, 3] ** 2))))
    out["pos"] = position_error_rms(out)
    return out


def tracking_rms(result: FlightResult, window: tuple[float, float] = WINDOW_S) -> dict[str, float]:
    """A batch flight's tracking_scores (less pos~), inf for a run that diverged, that a LAND failsafe
    ended (the lost pose's, the floor contact's), or that never took off; also the RMS of the thrust F [N] and the torques [N m] asked of the
    rotors."""
    keys = ("x", "y", "z", "psi_deg", "F", "tau_x", "tau_y", "tau_z")
    if result.diverged or result.pose_lost or result.takeoff_failed or result.touched_floor:
        return {k: math.inf for k in keys}
    log = result.log
    t = log[:, COL["t"]]
    out = tracking_scores(t, log[:, [COL[a] for a in ("x", "y", "z", "psi")]],
                          log[:, [COL[a] for a in ("x_d", "y_d", "z_d", "psi_d")]], window)
    del out["pos"]
    m = window_mask(t, window)
    for k in ("F", "tau_x", "tau_y", "tau_z"):
        out[k] = float(np.sqrt(np.mean(log[m, COL[k]] ** 2)))
    return out


ADAPTATION_GROWTH_MAX = 0.05   # "not growing at the end": the last third's peak within 5 % of the rest's


def adaptation_growth(result: FlightResult) -> tuple[float, float]:
    """(peak, growth) of the law's adapted-parameter norm over the trajectory (log column adapted_norm): the
    largest norm flown, and how much the peak of the trajectory's last third exceeds that of its first two
    thirds (relative; inf if the norm went non-finite). A finite flight cannot prove Proposition 1's
    boundedness; a norm still climbing at the end is what would contradict it."""
    t = result.log[:, COL["t"]]
    n = result.log[:, COL["adapted_norm"]]
    on = t >= 0.0
    if not on.any():
        return math.nan, math.nan
    t, n = t[on], n[on]
    if not np.all(np.isfinite(n)):
        return math.inf, math.inf
    split = t[0] + 2.0 * (t[-1] - t[0]) / 3.0
    early, late = n[t < split], n[t >= split]
    if not len(early) or not len(late):
        return float(n.max()), math.nan
    peak_early = float(early.max())
    growth = float(late.max()) / peak_early - 1.0 if peak_early > 0 else (0.0 if late.max() == 0 else math.inf)
    return float(n.max()), growth


def position_error_rms(scores: dict[str, float]) -> float:
    """RMS of the 3-D position error vector [m]: sqrt(x~^2 + y~^2 + z~^2) of the per-axis RMS."""
    return math.sqrt(scores["x"] ** 2 + scores["y"] ** 2 + scores["z"] ** 2)


def lost_track(pos_rms: float) -> bool:
    """A bounded flight whose pos~ [m] says it did not track (LOST_TRACK_POS_RMS_M); False for inf (a
    diverged or ended flight is counted as that)."""
    return math.isfinite(pos_rms) and pos_rms > LOST_TRACK_POS_RMS_M


def mean_ci95(values) -> tuple[float, float]:
    """Mean and the half-width of its 95 % confidence interval (Student t; 0 for one value)."""
    v = np.asarray(values, dtype=float)
    if not np.isfinite(v).all():
        return math.inf, 0.0
    if len(v) < 2:
        return float(v.mean()), 0.0
    half = float(stdtrit(len(v) - 1, 0.975) * v.std(ddof=1) / math.sqrt(len(v)))
    return float(v.mean()), half


def position_rms(scores: dict[str, float]) -> float:
    """One number for tuning: the mean of the x, y, z RMS [m]."""
    return (scores["x"] + scores["y"] + scores["z"]) / 3.0


def improvement_percent(baseline: float, scheme: float) -> float:
    """P_imp% = (RMS_ECPD - RMS_scheme) / RMS_ECPD * 100."""
    if not math.isfinite(baseline) or baseline == 0.0:
        return math.nan
    if not math.isfinite(scheme):
        return -math.inf
    return (baseline - scheme) / baseline * 100.0
