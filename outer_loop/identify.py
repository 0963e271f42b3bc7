"""Identification of the autopilot's inner loops from what was commanded and what the vehicle did (pure).

`outer-loop --identify FILE` hovers under its law and adds a known excitation
to the targets it sends (EXCITATION: doublets in pitch, roll and climb rate,
small and short enough to stay within a cage: +-3 deg for 0.6 s, +-0.25 m/s
for 1.2 s). The autopilot's path from a target to the vehicle's response is
open-loop whatever the law does around it, so each response is fitted to the
target actually sent over the excitation's window:

    first order plus dead time:  y(t) = K u(t - L) filtered by 1 / (T s + 1),

by least squares over a grid of L and T (K solved for each). The figure
reported as a channel's lag is L + T, the time to 63 % of a step. The
lift-off delay is the time from the first climb asked for on the ground
(armed) to the vehicle's height 5 cm above rest.

The same functions measure sitl's emulation (tests/test_arducopter_profile.py),
so "within 20 %" compares like with like.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from outer_loop.flight_log import COL, PHASES

# (start s, duration s, channel, amplitude) relative to the start of the excitation; each pulse pair is a
# doublet (+a then -a), so the vehicle ends where it started, its law holding it in between.
LEAN_STEP_RAD = math.radians(3.0)
CLIMB_STEP_M_S = 0.25
EXCITATION = (
    (1.0, 0.6, "theta", LEAN_STEP_RAD), (1.6, 0.6, "theta", -LEAN_STEP_RAD),
    (4.0, 0.6, "phi", LEAN_STEP_RAD), (4.6, 0.6, "phi", -LEAN_STEP_RAD),
    (7.0, 1.2, "climb", CLIMB_STEP_M_S), (8.2, 1.2, "climb", -CLIMB_STEP_M_S),
)
CHANNELS = ("phi", "theta", "climb")
EXCITATION_S = 11.0
LIFTOFF_RISE_M = 0.05


def excitation(t: float) -> tuple[float, float, float]:
    """(d_phi rad, d_theta rad, d_climb m/s) added to the targets at time t into the excitation."""
    out = {"phi": 0.0, "theta": 0.0, "climb": 0.0}
    for start, length, channel, amp in EXCITATION:
        if start <= t < start + length:
            out[channel] += amp
    return out["phi"], out["theta"], out["climb"]


def window(channel: str) -> tuple[float, float]:
    """The part of the excitation a channel's fit uses: its doublet and 1 s after it."""
    pulses = [(s, d) for s, d, c, _ in EXCITATION if c == channel]
    return pulses[0][0] - 0.5, pulses[-1][0] + pulses[-1][1] + 1.0


@dataclass(frozen=True)
class Fit:
    gain: float
    delay_s: float
    tau_s: float
    r2: float

    @property
    def lag_s(self) -> float:
        return self.delay_s + self.tau_s


def first_order(u: np.ndarray, dt: float, delay_s: float, tau_s: float) -> np.ndarray:
    """u delayed by delay_s and filtered by 1/(tau s + 1) (exact discretization, zero-order hold)."""
    from scipy.signal import lfilter   # here: importing scipy.signal costs every outer-loop start 0.7 s

    n = int(round(delay_s / dt))
    shifted = np.concatenate([np.full(n, u[0]), u[:len(u) - n]]) if n else u
    a = math.exp(-dt / tau_s)
    y, _ = lfilter([1.0 - a], [1.0, -a], shifted, zi=[a * shifted[0]])
    return y


def fit_lag(t, command, response, dt: float = 0.01, max_delay_s: float = 0.5) -> Fit:
    """The FOPDT model of response to command (both sampled at times t, any spacing; resampled to dt)."""
    t = np.asarray(t, dtype=float)
    ok = np.isfinite(t) & np.isfinite(command) & np.isfinite(response)
    t, u, y = t[ok], np.asarray(command, float)[ok], np.asarray(response, float)[ok]
    if len(t) < 20 or t[-1] - t[0] < 1.0:
        raise ValueError(f"too few samples to fit ({len(t)} over {t[-1] - t[0] if len(t) else 0:.2f} s)")
    grid = np.arange(t[0], t[-1], dt)
    u = np.interp(grid, t, u) - np.interp(grid[0], t, u)
    y = np.interp(grid, t, y) - np.interp(grid[0], t, y)
    if np.ptp(u) <= 0:
        raise ValueError("the command did not move: nothing to fit")
    best = None
    for delay in np.arange(0.0, max_delay_s + 1e-9, dt):
        for tau in np.geomspace(0.01, 3.0, 60):
            m = first_order(u, dt, delay, tau)
            mm = float(m @ m)
            if mm <= 0:
                continue
            k = float(m @ y) / mm
            sse = float(np.sum((y - k * m) ** 2))
            if best is None or sse < best[0]:
                best = (sse, k, delay, tau)
    sse, k, delay, tau = best
    sst = float(np.sum((y - y.mean()) ** 2))
    return Fit(k, float(delay), float(tau), 1.0 - sse / sst if sst > 0 else 0.0)


def liftoff_delay(t, climb_command, height, armed_from: float) -> float:
    """Seconds from the first positive climb command at or after armed_from to the height LIFTOFF_RISE_M
    above its value then; NaN if it never rises."""
    t = np.asarray(t, float)
    climb_command, height = np.asarray(climb_command, float), np.asarray(height, float)
    asked = np.flatnonzero((t >= armed_from) & (climb_command > 0.0))
    if not len(asked):
        return math.nan
    i0 = asked[0]
    rose = np.flatnonzero((np.arange(len(t)) > i0) & (height > height[i0] + LIFTOFF_RISE_M))
    return float(t[rose[0]] - t[i0]) if len(rose) else math.nan


def analyse(log: np.ndarray, rate_hz: float) -> dict:
    """The fits of an --identify flight's log (outer_loop.flight_log columns)."""
    track = log[:, COL["phase"]] == PHASES.index("track")
    t_traj = log[:, COL["t_traj"]]
    out: dict = {"fits": {}}
    for channel, cmd, resp in (("theta", "theta_sent", "theta_imu"), ("phi", "phi_sent", "phi_imu"),
                               ("climb", "climb_sent", "vz_hat")):
        lo, hi = window(channel)
        m = track & (t_traj >= lo) & (t_traj <= hi)
        fit = fit_lag(t_traj[m], log[m, COL[cmd]], log[m, COL[resp]])
        out["fits"][channel] = {"gain": fit.gain, "delay_s": fit.delay_s, "tau_s": fit.tau_s, "lag_s": fit.lag_s,
                                "r2": fit.r2, "samples": int(m.sum())}
    out["lean_lag_s"] = 0.5 * (out["fits"]["theta"]["lag_s"] + out["fits"]["phi"]["lag_s"])
    out["climb_lag_s"] = out["fits"]["climb"]["lag_s"]
    out["liftoff_delay_s"] = liftoff_delay(log[:, COL["t_plan"]], log[:, COL["climb_sent"]], log[:, COL["z_hat"]], 0.0)
    out["rate_hz"] = rate_hz
    return out


def to_toml(found: dict) -> str:
    """The identification as a TOML table a vehicle profile's [measured] section can take figures from."""
    lines = ["# outer-loop --identify (outer_loop/identify.py): first order plus dead time fits, lag = delay + tau",
             f"lean_lag_s = {found['lean_lag_s']:.4f}", f"climb_lag_s = {found['climb_lag_s']:.4f}",
             f"liftoff_delay_s = {found['liftoff_delay_s']:.4f}", f'profile = "{found.get("profile", "")}"', ""]
    for channel, fit in found["fits"].items():
        lines.append(f"[fits.{channel}]")
        lines += [f"{k} = {v:.6g}" if isinstance(v, float) else f"{k} = {v}" for k, v in fit.items()]
        lines.append("")
    lines.append("[parameters]")
    lines += [f"{k} = {v:.6g}" for k, v in found.get("parameters", {}).items()]
    return "\n".join(lines) + "\n"
