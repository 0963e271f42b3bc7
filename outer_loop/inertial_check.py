"""Do the poses move the way the vehicle's own accelerometer says it moves?

A stranger who can publish on the pose key and silences the genuine publisher
(or sits between it and the outer loop) sends one clean stream: no sequence
number repeats, every stamp is right, and an offset that grows slowly passes
the innovation gate (outer_loop.estimator). What it cannot forge is the
autopilot's accelerometer. The vehicle's acceleration in W, from SCALED_IMU
and ATTITUDE (bridge.imu), integrated twice, must account for every pose
but for a constant and a constant velocity (the integration's unknowns):

    r(t) = p_pose(t) - P_imu(t) = r0 + v0 t + (spoof offset) + noise.

The check fits a line to r over each of the last two half-windows (per
axis) and compares their slopes: the velocity the poses gained over one
half-window that the accelerometer did not see. It does so at two scales
(SCALES): a short one, for an offset that starts moving suddenly (a step dv
is seen whole one half-window later), and a long one, for one that
accelerates steadily (a for a half-window H gives dv = a H, so the long
scale sees accelerations four times smaller). When any axis of either scale
passes its limit the check fails for good (the caller refuses the pose
stream: the pose goes stale and the failsafes land the vehicle). What it
cannot see is an offset whose velocity changes by less than the limits allow
at both scales: one that creeps in as slowly as the accelerometer's own noise
and drift. The limits (set above the peaks of unspoofed flights) and what
gets through are measured on the ensemble (tools.bench.inertial_margin) and
stated in docs/HARDWARE.md.

The accelerometer's bias (and a constant attitude error, which reads as one)
is measured at rest before arming (`calibrate`) and taken off every reading;
a bias beyond BIAS_LIMIT_M_S2 refuses the flight. Touching the floor is left
out (a touchdown's spike is shorter than SCALED_IMU's sample period, so its
integral is not to be trusted): the residuals restart after it, as they do
after a gap in either stream.

Time: poses come stamped with their capture on this host's clock; the
autopilot stamps SCALED_IMU with its boot time, moved onto this host's clock by
the smallest (arrival - boot time) seen lately, so the link's jitter does not
move it. Pure: the caller gives every time and every reading.
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np

from bridge.imu import specific_force_of, world_acceleration

# (half-window [s], limit per axis x, y, z [m/s]): a velocity the poses gained over the half-window that the
# accelerometer did not see. Set 1.5-1.7 times above the peaks of 40 unspoofed lockstep flights of the lab
# ensemble, the payload step and the gusty room (`python -m tools.bench.inertial_margin --margin-only`; the
# figures are in docs/HARDWARE.md): the accelerometer's noise and the error of the 2 s bias estimate make most
# of them. A vehicle whose accelerometer is noisier needs its own limits, measured the same way.
SCALES = ((1.0, (0.3, 0.3, 0.3)), (4.0, (0.8, 0.8, 0.8)))
MIN_POSES_PER_HALF = 8
MAX_IMU_GAP_S = 0.25                 # longer without a reading and the integration restarts
BIAS_LIMIT_M_S2 = 0.5                # a bias beyond this at rest: uncalibrated, or the attitude is wrong
CALIBRATION_S = 2.0                  # the newest rest readings the bias is measured over (at most)
FLOOR_MARGIN_M = 0.05                # poses this close to the floor restart the residuals
OFFSET_MEMORY = 256                  # readings the clock offset is the smallest of (5 s at 50 Hz)
REST_MEMORY = 512                    # readings kept for calibrate()


class InertialCheck:
    def __init__(self, gravity_m_s2: float, scales=None, floor_z_m: float | None = None):
        self.gravity = float(gravity_m_s2)
        self.scales = tuple((float(h), np.asarray(lim, dtype=float)) for h, lim in (scales or SCALES))
        self.memory_s = 2.0 * max(h for h, _ in self.scales)   # residuals kept: the longest window
        self.floor_z = floor_z_m          # poses below floor_z + FLOOR_MARGIN_M restart the residuals
        self.bias_flu = np.zeros(3)
        self.failed_why: str | None = None
        self.failed_at_s: float | None = None   # the newest pose's capture time when it failed
        self.peak = np.zeros((len(self.scales), 3))   # per scale and axis, the largest |velocity gap| seen
        self.readings = 0
        self.bad_readings = 0
        self.restarts = 0
        self._offsets: deque = deque(maxlen=OFFSET_MEMORY)
        self._rest: deque = deque(maxlen=REST_MEMORY)   # (t, f, eta): the readings calibrate() may take
        self._imu: deque = deque()        # (t, a_w, V, P) on this host's clock
        self._pending: deque = deque()    # poses not yet covered by the readings
        self._residuals = _Series()       # (t, r): the residuals of the last memory_s
        self._fresh = False               # a residual came since the last check()

    # -- the accelerometer -------------------------------------------------------------------
    def local_time(self, boot_s: float, t_rx: float) -> float:
        """A reading's boot time on this host's clock (the smallest arrival - boot lately)."""
        self._offsets.append(t_rx - boot_s)
        return boot_s + min(self._offsets)

    def add_reading(self, t: float, f_flu, eta_w) -> None:
        """A specific force [m/s^2, FLU] at time t (this host's clock) with the attitude eta_w of that time."""
        f = np.asarray(f_flu, dtype=float)
        eta = np.asarray(eta_w[:3], dtype=float)
        if not (np.all(np.isfinite(f)) and np.all(np.isfinite(eta)) and math.isfinite(t)):
            self.bad_readings += 1
            return
        if self._imu and t <= self._imu[-1][0]:
            self.bad_readings += 1        # not after the last one: a repeat or the clock stepped back
            return
        self.readings += 1
        a = world_acceleration(f - self.bias_flu, eta, self.gravity)
        self._rest.append((t, f, eta))
        if self._imu and t - self._imu[-1][0] > MAX_IMU_GAP_S:
            self._restart()
        if not self._imu:
            self._imu.append((t, a, np.zeros(3), np.zeros(3)))
        else:
            t0, a0, v0, p0 = self._imu[-1]
            dt = t - t0
            # exact for an acceleration linear between readings
            self._imu.append((t, a, v0 + 0.5 * (a0 + a) * dt, p0 + v0 * dt + (a0 / 3.0 + a / 6.0) * dt * dt))
        while len(self._imu) > 2 and self._imu[1][0] < t - self.memory_s - 1.0:
            self._imu.popleft()
        self._cover_pending()

    def calibrate(self) -> np.ndarray:
        """The bias [m/s^2, FLU] from the readings of the last CALIBRATION_S, the vehicle at rest; raises
        ValueError when there are too few or it is beyond BIAS_LIMIT_M_S2. The residuals restart."""
        if not self._rest:
            raise ValueError("no SCALED_IMU reading from the vehicle: the inertial check cannot run")
        t_end = self._rest[-1][0]
        rest = [(f, eta) for t, f, eta in self._rest if t >= t_end - CALIBRATION_S]
        if len(rest) < 20:
            raise ValueError(f"only {len(rest)} SCALED_IMU readings in {CALIBRATION_S:g} s at rest: ask for more "
                             "(the inertial check needs the accelerometer at 50 Hz)")
        # at rest the reading is what a still accelerometer reads: what is left is the bias (and a constant
        # attitude error)
        bias = np.mean([f - specific_force_of(np.zeros(3), eta, self.gravity) for f, eta in rest], axis=0)
        size = float(np.linalg.norm(bias))
        if size > BIAS_LIMIT_M_S2:
            raise ValueError(f"the accelerometer reads {size:.2f} m/s^2 off gravity at rest (FLU "
                             f"{np.round(bias, 3).tolist()}; at most {BIAS_LIMIT_M_S2:g}): calibrate its "
                             "accelerometers, or the attitude it reports is wrong")
        self.bias_flu = bias
        self._rest.clear()
        self._restart()
        return bias

    # -- the poses -------------------------------------------------------------------------------
    def add_pose(self, t: float, p) -> None:
        """A pose the estimator took: capture time t (this host's clock), position [m, W]."""
        p = np.asarray(p[:3], dtype=float)
        if self.floor_z is not None and p[2] < self.floor_z + FLOOR_MARGIN_M:
            self._restart()               # on (or at) the floor: a touchdown's spike is not integrated well
            return
        self._pending.append((t, p))
        self._cover_pending()

    def _cover_pending(self) -> None:
        while self._pending and self._imu and self._pending[0][0] <= self._imu[-1][0]:
            t, p = self._pending.popleft()
            if t < self._imu[0][0]:
                continue                  # before the integration began
            self._residuals.append(t, p - self._position_at(t))
            self._fresh = True
        self._residuals.drop_before(self._residuals.newest() - self.memory_s)

    def _position_at(self, t: float) -> np.ndarray:
        imu = self._imu
        k = len(imu) - 2
        while k > 0 and imu[k][0] > t:
            k -= 1
        t0, a0, v0, p0 = imu[k]
        t1, a1, _, _ = imu[k + 1] if k + 1 < len(imu) else imu[k]
        tau = t - t0
        jerk = (a1 - a0) / (t1 - t0) if t1 > t0 else np.zeros(3)
        return p0 + v0 * tau + a0 * tau * tau / 2.0 + jerk * tau ** 3 / 6.0

    def _restart(self) -> None:
        self.restarts += len(self._residuals) > 0
        self._imu.clear()
        self._pending.clear()
        self._residuals.clear()

    # -- the verdict -----------------------------------------------------------------------------
    def velocity_gap(self, half_s: float) -> np.ndarray | None:
        """Per axis, the slope of the residuals over the newest half-window minus that over the one before
        [m/s]; None until both halves are covered and hold MIN_POSES_PER_HALF poses each."""
        if len(self._residuals) < 2 * MIN_POSES_PER_HALF:
            return None
        t, r = self._residuals.arrays()
        t_end = t[-1]
        if t[0] > t_end - 1.9 * half_s:
            return None                   # the window is not yet full
        start, mid = np.searchsorted(t, (t_end - 2.0 * half_s, t_end - half_s))
        if len(t) - mid < MIN_POSES_PER_HALF or mid - start < MIN_POSES_PER_HALF:
            return None
        return _slope(t[mid:], r[mid:]) - _slope(t[start:mid], r[start:mid])

    def check(self) -> str | None:
        """None while the poses agree with the accelerometer; else (and from then on) why not."""
        if self.failed_why is not None or not self._fresh:
            return self.failed_why
        self._fresh = False               # judged once per new pose, not once per cycle
        for k, (half, limit) in enumerate(self.scales):
            gap = self.velocity_gap(half)
            if gap is None:
                continue
            self.peak[k] = np.maximum(self.peak[k], np.abs(gap))
            if (np.abs(gap) > limit).any():
                axis = int(np.argmax(np.abs(gap) / limit))
                self.failed_at_s = self._residuals.newest()
                self.failed_why = (f"the poses moved {np.round(gap, 3).tolist()} m/s in {half:g} s that the "
                                   f"vehicle's accelerometer did not ({'xyz'[axis]} beyond {limit[axis]:g}): "
                                   "the pose stream is not this vehicle's")
                break
        return self.failed_why

    def counters(self) -> dict:
        peaks = {f"{h:g}s": p.round(4).tolist() for (h, _), p in zip(self.scales, self.peak, strict=True)}
        return {"readings": self.readings, "bad_readings": self.bad_readings, "restarts": self.restarts,
                "bias_flu_m_s2": self.bias_flu.round(4).tolist(), "peak_velocity_gap_m_s": peaks,
                "failed": self.failed_why, "failed_at_s": self.failed_at_s}


class _Series:
    """Times and 3-vectors appended in time order, the oldest dropped: numpy arrays with a moving start
    (compacted when the end reaches the capacity), so a check reads views, not lists."""

    def __init__(self, capacity: int = 4096):
        self._t = np.zeros(capacity)
        self._r = np.zeros((capacity, 3))
        self._lo = self._hi = 0

    def __len__(self) -> int:
        return self._hi - self._lo

    def append(self, t: float, r) -> None:
        if self._hi == len(self._t):
            n = len(self)
            self._t[:n] = self._t[self._lo:self._hi]
            self._r[:n] = self._r[self._lo:self._hi]
            self._lo, self._hi = 0, n
        self._t[self._hi] = t
        self._r[self._hi] = r
        self._hi += 1

    def newest(self) -> float:
        return float(self._t[self._hi - 1]) if len(self) else -math.inf

    def drop_before(self, t: float) -> None:
        self._lo += int(np.searchsorted(self._t[self._lo:self._hi], t))

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        return self._t[self._lo:self._hi], self._r[self._lo:self._hi]

    def clear(self) -> None:
        self._lo = self._hi = 0


def _slope(t: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Least-squares slope of each column of r against t."""
    tc = t - t.mean()
    return tc @ (r - r.mean(axis=0)) / float(tc @ tc)
