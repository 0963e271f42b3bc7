"""Linear stability of each axis of a law + vehicle + sensing loop: closed-loop poles, delay margin, (51).

For a gain file, the vehicle profile, a scenario (for the mocap rate and
latency) and the controller rate, every axis is linearized about hover on the
reference (small angles, psi = 0, adaptive parameters frozen at their true or
typical values) and written as a loop transfer function L(s) = C(s) P(s) e^{-sD}:

- plant, from the profile: rotors as a first-order lag 1/(tau_r s + 1); the
  embedded controller's tilt loop (6) with rotational damping, its climb (5)
  and yaw-rate loops, for the normalized laws; the bare rigid body (2) with
  rotational damping and (1) with drag, for the direct-torque laws, whose
  attitude loop is closed here (IMU one step old; the yaw angle through the
  mocap, as they fly it);
- sensing: the pose estimator as it runs (outer_loop/estimator.py): its
  steady-state Kalman filter on the 30 Hz samples, extrapolated with its
  velocity over the samples' mean age (latency + half a mocap period), behind
  a delay D = latency + half a mocap period (sample and hold) + half a
  control period; Pade approximants stand in for e^{-sD} and the filter's
  one-frame delays;
- laws: ECPD as PD; GRNN as r = e' + alpha e through b1 b2 plus the network's
  integral action b3 b2 h int r, h = |H|^2 in [1/m, 1] (both ends checked);
  AMRC's PD on position with the Slotine-Li attitude loop at the true
  parameters; ANNC's PD (k_v, Lambda) with the RBF network's integral action
  A |P(0)|^2 and its attitude loop (k_w, k_eta), sign terms dropped.

Reported per axis: the closed-loop poles' largest real part (stable if < 0),
the delay margin (the extra mocap latency at which the closed loop first goes
unstable, the estimator still compensating it as it does in flight, since
capture times travel with the samples; a direct law's yaw loop is one of these:
its angle comes from the mocap) and, for GRNN, condition (51)
alpha_i (2 b1 - alpha_i^3) > 1 / b2^2. Tests check these verdicts against
batch simulation (tests/test_stability.py).

    python -m tools.study.stability --gains grnn_paper --gains grnn_stable --scenario lab
"""
from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass, replace
from functools import lru_cache
from math import factorial

import numpy as np
from scipy.linalg import solve_discrete_are

from outer_loop.estimator import load_estimator
from outer_loop.laws import NORMALIZED, Law
from outer_loop.laws.grnn import TYPICAL
from sitl.scenario import Scenario, load_scenario
from sitl.vehicle_profile import load_profile
from tools.study.polynomial import Poly

P = Poly
S = P([1.0, 0.0])
ONE = P([1.0])

# The scenario fields this linear model reads (timing_of, Vehicle): a key, or a section's prefix. Of them,
# the mocap latency only ever costs margin (the delay margin falls one for one with it).
LINEAR_MODEL_KEYS = ("mocap.latency_s", "mocap.rate_hz", "plant.")
WORSE_WHEN_HIGHER = ("mocap.latency_s",)


def _scenario(scenario: str | Scenario) -> Scenario:
    return scenario if isinstance(scenario, Scenario) else load_scenario(scenario)


def pade(delay: float, order: int | None = None) -> tuple[P, P]:
    """(num, den) of the Pade approximant of exp(-s delay).

    The default order grows with the delay (3 up to 40 ms, one more per 40 ms, at most 10) so the
    approximant stays good to w delay ~ 4 or more over the loops' crossover band even at the long
    latencies the delay-margin search visits."""
    if delay <= 0:
        return ONE, ONE
    if order is None:
        order = min(10, 3 + int(delay / 0.04))
    c = [factorial(2 * order - k) * factorial(order) / (factorial(2 * order) * factorial(k) * factorial(order - k))
         for k in range(order + 1)]
    num = P([c[k] * (-delay) ** k for k in range(order, -1, -1)])
    den = P([c[k] * delay ** k for k in range(order, -1, -1)])
    return num, den


@dataclass
class Tf:
    num: P
    den: P

    def __mul__(self, other: "Tf") -> "Tf":
        return Tf(self.num * other.num, self.den * other.den)

    def __add__(self, other: "Tf") -> "Tf":
        return Tf(self.num * other.den + other.num * self.den, self.den * other.den)

    def feedback(self) -> "Tf":
        """Closed loop y/r of unity negative feedback around self."""
        return Tf(self.num, self.den + self.num)

    def at(self, w: np.ndarray) -> np.ndarray:
        s = 1j * w
        return self.num(s) / self.den(s)


def delay(d: float) -> Tf:
    return Tf(*pade(d))


@dataclass(frozen=True)
class Timing:
    mocap_latency_s: float
    mocap_period_s: float
    control_period_s: float
    imu_period_s: float

    @property
    def mocap_delay_s(self) -> float:
        """latency + half a mocap period (sample and hold) + half a control period."""
        return self.mocap_latency_s + 0.5 * self.mocap_period_s + 0.5 * self.control_period_s

    @property
    def mocap_age_s(self) -> float:
        """The mean age of the newest sample, over which the estimator extrapolates."""
        return self.mocap_latency_s + 0.5 * self.mocap_period_s

    @property
    def inner_delay_s(self) -> float:
        """IMU one step old + half a control period (the direct laws' attitude loop)."""
        return self.imu_period_s + 0.5 * self.control_period_s

    def with_extra_latency(self, extra_s: float) -> "Timing":
        return replace(self, mocap_latency_s=self.mocap_latency_s + extra_s)


def timing_of(scenario, profile, control_rate_hz: float | None = None) -> Timing:
    mc = scenario.mocap
    return Timing(mc["latency_s"], 1.0 / mc["rate_hz"], 1.0 / (control_rate_hz or profile.outer_rate_hz),
                  1.0 / profile.rate_hz)


def _in_w(coeffs: list[float], w: tuple[P, P], degree: int) -> P:
    """sum_k c_k w^k with w = n/d, times d^degree (a polynomial in s)."""
    n, d = w
    out = P([0.0])
    for k, c in enumerate(coeffs):
        out = out + c * n ** k * d ** (degree - k)
    return out


@lru_cache(maxsize=None)
def _steady_filter(t: float, q: float, r: float) -> tuple[P, P, P]:
    """(p numerator, v numerator, common denominator) in s of the steady-state filter (see below);
    independent of the latency, so the delay-margin search computes it once."""
    f = np.array([[1.0, t], [0.0, 1.0]])
    h = np.array([[1.0, 0.0]])
    qd = q * np.array([[t ** 3 / 3.0, t * t / 2.0], [t * t / 2.0, t]])
    pp = solve_discrete_are(f.T, h.T, qd, np.array([[r]]))
    k = (pp @ h.T / (h @ pp @ h.T + r)).ravel()
    a = (np.eye(2) - np.outer(k, h)) @ f
    w = pade(t)
    det = _in_w([1.0, -np.trace(a), np.linalg.det(a)], w, 2)
    p_num = _in_w([k[0], a[0, 1] * k[1] - a[1, 1] * k[0]], w, 2)
    v_num = _in_w([k[1], a[1, 0] * k[0] - a[0, 0] * k[1]], w, 2)
    return p_num, v_num, det


def estimator_sensing(timing: Timing, q: float, r: float, a1: float, a0: float, a_int: float = 0.0) -> Tf:
    """(a1 v_hat + a0 x_hat(now) + a_int int x_hat(now)) / x: what a law's term a1 s + a0 (+ a_int / s) on one
    coordinate sees through the estimator, per unit of the true coordinate, delays included.

    The estimator hands the law a position extrapolated to now but a velocity as filtered at
    the newest sample: a PD's derivative part is not latency-compensated, its proportional part is.

    The constant-velocity Kalman filter runs on samples one mocap period T apart; in steady state
    its state obeys x_k = A x_{k-1} + K y_k with A = (I - K H) F, so with w = z^-1
    p/y = ((1 - A22 w) K1 + A12 w K2) / det(I - A w),  v/y = (A21 w K1 + (1 - A11 w) K2) / det(I - A w).
    The output extrapolates p + v age; w becomes the Pade approximant of e^{-sT}."""
    p_num, v_num, det = _steady_filter(timing.mocap_period_s, float(q), float(r))
    x_now = p_num + timing.mocap_age_s * v_num
    if a_int:   # only then over s: the other laws' polynomials (and so their margins) stay exactly as they were
        return Tf(P([a0, a_int]) * x_now + P([a1, 0.0]) * v_num, det * S) * delay(timing.mocap_delay_s)
    return Tf(a0 * x_now + a1 * v_num, det) * delay(timing.mocap_delay_s)


# -- plants -------------------------------------------------------------------------------

class Vehicle:
    def __init__(self, profile, scenario):
        pl = scenario.plant(profile)
        self.m = pl.mass_kg
        self.g = pl.gravity_m_s2
        self.j = pl.inertia_kg_m2
        self.c = pl.rot_damping_per_s
        self.d = pl.drag_per_s
        self.rotor = Tf(ONE, P([1.0 / pl.rotor_bandwidth_rad_s, 1.0]))
        e = profile.values["embedded"]
        self.omega = (e["omega_roll_rad_s"], e["omega_pitch_rad_s"])
        self.xi = (e["xi_roll"], e["xi_pitch"])
        self.tau_climb = e["tau_climb_s"]
        self.tau_yaw = e["tau_yaw_rate_s"]
        self.input_tc = e["input_tc_s"]
        self.scale = profile.values["command_scale"]
        self.j_nominal = np.array(e["inertia_kg_m2"])
        self.m_nominal = e["mass_kg"]
        self.thrust_max_n = 4.0 * pl.rotor_force_max_n
        self.vertical = profile.vertical
        self.shaping_slowdown = 1.0   # the accel-limit check slows the climb shaping by this factor
        self.imu_period_s = 1.0 / profile.rate_hz
        self._plants: dict[tuple[str, float], Tf] = {}

    def embedded_tilt(self, axis: int) -> Tf:
        """theta/theta_d of the embedded loop (6) through the rotor lag, with rotational damping and input shaping."""
        w, xi, c = self.omega[axis], self.xi[axis], self.c[axis]
        tr = self.rotor.den
        # J theta'' = R(s) J (w^2 (theta_d - theta) - 2 xi w theta') - J c theta'  (nominal J = plant J to first order)
        ratio = self.j_nominal[axis] / self.j[axis]
        den = (S * S + c * S) * tr + ratio * (w * w + 2 * xi * w * S)
        if self.input_tc > 0:  # the targets' input shaping (sitl.embedded_controller.shape_lean_targets)
            den = den * P([self.input_tc, 1.0])
        return Tf(P([ratio * w * w]), den)

    def embedded_attitude_open_loop(self, axis: int) -> Tf:
        """The embedded loop (6)'s own open loop on its IMU (one step old, half a step of hold), through the rotor
        lag: the actuator-side margin a direct law's attitude loop is held to."""
        w, xi, c = self.omega[axis], self.xi[axis], self.c[axis]
        ratio = self.j_nominal[axis] / self.j[axis]
        return Tf(P([ratio * 2.0 * xi * w, ratio * w * w]), (S * S + c * S) * self.rotor.den) * \
            delay(1.5 * self.imu_period_s)

    def translation(self, axis: int) -> Tf:
        """x / theta (or -y / phi): g / (s^2 + d s) (thrust = weight to first order)."""
        return Tf(P([self.g]), S * S + self.d[axis] * S)

    def normalized_plant(self, axis: str) -> Tf:
        """Position (or yaw) per unit normalized command u, with the embedded controller in the loop; built once
        per axis and shaping (the margin search asks for it hundreds of times)."""
        key = (axis, self.shaping_slowdown)
        if key not in self._plants:
            self._plants[key] = self._normalized_plant(axis)
        return self._plants[key]

    def _normalized_plant(self, axis: str) -> Tf:
        tr = self.rotor.den
        if axis in ("x", "y"):
            i = 1 if axis == "x" else 0
            gain = self.scale["pitch_max_rad"] if axis == "x" else self.scale["roll_max_rad"]
            return Tf(P([gain]), ONE) * self.embedded_tilt(i) * self.translation(0 if axis == "x" else 1)
        if axis == "z" and self.vertical is not None:
            return self.vertical_plant()
        if axis == "z":
            k = self.scale["climb_max_m_s"] / self.tau_climb * self.m_nominal / self.m
            return Tf(P([k]), S * ((S + self.d[2]) * tr + self.m_nominal / self.m / self.tau_climb))
        k = self.scale["yaw_rate_max_rad_s"] / self.tau_yaw * self.j_nominal[2] / self.j[2]
        return Tf(P([k]), S * ((S + self.c[2]) * tr + self.j_nominal[2] / self.j[2] / self.tau_yaw))


    def vertical_plant(self) -> Tf:
        """Height per unit u_zdot through ArduCopter's vertical controller (sitl.vertical_controller), linearized:
        the shaping's linear region 1 / (tau_s s + 1) with tau_s = accel_max / jerk_max, the desired height
        its integral, tracked by the position P (Kp) and velocity P (Kv) loops with their feed-forward, the
        acceleration reached through the throttle's PI loop on the measured acceleration
        H = b (ka s + ki) / ((tau_r s + 1) s + b (ka s + ki)) (b the acceleration per unit throttle, the
        rotors' lag inside): z / v_d = Nh (s^2 + Kv s + Kv Kp) / (s (Dh s^2 + Nh Kv s + Nh Kv Kp))."""
        v = self.vertical
        tau_s = v["accel_max_m_s2"] / v["jerk_max_m_s3"] * self.shaping_slowdown
        kp, kv = v["pos_p_per_s"], v["vel_p_per_s"]
        b = self.thrust_max_n / self.m
        ka, ki = v["accz_p"] * 0.1, v["accz_i"] * 0.1     # per m/s^2: x 100 (cm) x 1e-3 (kt)
        nh = P([b * ka, b * ki])
        dh = self.rotor.den * S + nh
        den = S * (dh * S * S + nh * P([kv, kv * kp]))
        return Tf(P([self.scale["climb_max_m_s"]]), P([tau_s, 1.0])) * Tf(nh * P([1.0, kv, kv * kp]), den)


# -- laws -----------------------------------------------------------------------------------

AXES = ("x", "y", "z", "psi")


def loops(law: Law, veh: Vehicle, timing: Timing, est, lin=None, axes=AXES) -> dict[str, list[tuple[str, Tf]]]:
    """axis -> [(case label, loop transfer function L(s) including the sensing path)] for each of `axes`, from
    the law's own linearization (its spec's: outer_loop.laws.contract; `lin` if the caller has it already)
    and this vehicle."""
    lin = law.spec.linearization(law.values) if lin is None else lin

    def controller(i: int, m) -> Tf:
        """The law's command on axis i per unit of the true coordinate, through the estimator."""
        sensed = estimator_sensing(timing, est.q[i], est.r[i], m.a1, m.a0, m.a_int)
        return Tf(P(list(m.num)), P(list(m.den))) * sensed
    if law.command_kind == NORMALIZED:
        return {axis: [(m.case, controller(i, m) * veh.normalized_plant(axis)) for m in lin.axes[axis]]
                for i, axis in enumerate(AXES) if axis in axes}
    inner = delay(timing.inner_delay_s)
    out: dict[str, list[tuple[str, Tf]]] = {}
    for i, axis in enumerate(AXES[:3]):
        if axis not in axes:
            continue
        if axis == "z":
            body = Tf(ONE, (S + veh.d[2]) * S * veh.m) * veh.rotor
            out[axis] = [(m.case, controller(2, m) * body) for m in lin.axes[axis]]
            continue
        att = 1 if axis == "x" else 0       # x is driven by pitch, y by roll
        g_att = _attitude_closed_loop(lin.attitude[att], veh, att, inner)
        out[axis] = [(m.case, controller(i, m) * g_att * veh.translation(i)) for m in lin.axes[axis]]
    if "psi" in axes:
        out["psi"] = [("", _direct_yaw_loop(lin.attitude[2], veh, timing, est, inner))]
    return out


def _direct_yaw_loop(model, veh: Vehicle, timing: Timing, est, inner: Tf) -> Tf:
    """A direct law's yaw loop as it is flown (outer_loop.laws.attitude.measured_attitude): its rate term on the
    gyroscope (one IMU step old), its angle term on the mocap's yaw through the estimator, so a mocap loop."""
    rate_gain, angle_gain = model.feedback
    rate = Tf(P([rate_gain, 0.0]), ONE) * inner
    return (rate + estimator_sensing(timing, est.q[3], est.r[3], 0.0, angle_gain)) * _rigid_attitude(veh, 2)


def _rigid_attitude(veh: Vehicle, i: int) -> Tf:
    """Angle i of the bare rigid body (2) with rotational damping, per unit torque, behind the rotors' lag."""
    return Tf(ONE, P([veh.j[i], veh.j[i] * veh.c[i], 0.0])) * veh.rotor


def _attitude_open_loop(model, veh: Vehicle, i: int, inner: Tf) -> Tf:
    return Tf(P(list(model.feedback)), ONE) * _rigid_attitude(veh, i) * inner


def _attitude_closed_loop(model, veh: Vehicle, i: int, inner: Tf) -> Tf:
    """eta / eta_d of the direct law's attitude loop (torque = ff eta_d - feedback eta, plant J s^2 + J c s)."""
    loop = _attitude_open_loop(model, veh, i, inner)   # fb * plant: the plant's numerator is the delay's
    # eta = plant (ff eta_d - fb eta)  ->  eta/eta_d = plant ff / (1 + fb plant)
    return Tf(inner.num * P(list(model.ff_num)), P(list(model.ff_den)) * (loop.den + loop.num))


# -- margins ---------------------------------------------------------------------------------

@dataclass
class AxisVerdict:
    axis: str
    case: str
    max_real_pole: float
    delay_margin_s: float
    accel_limit_margin: float = math.inf   # z on a vehicle with a vertical controller (accel_limit_margin)

    @property
    def stable(self) -> bool:
        return self.max_real_pole < 0.0 and self.accel_limit_margin >= ACCEL_LIMIT_MARGIN_MIN


def max_real_pole(loop: Tf) -> float:
    return float(np.max((loop.den + loop.num).roots.real))


def phase_delay_margin(loop: Tf) -> float:
    """Phase margin / crossover frequency, the smallest over crossovers [s]."""
    w = np.logspace(-2, 3, 20000)
    mag = np.abs(loop.at(w))
    phase = np.unwrap(np.angle(loop.at(w)))
    margins = []
    for k in np.nonzero(np.diff(np.sign(mag - 1.0)))[0]:
        wc = w[k]
        pm = math.pi + phase[k]
        pm = (pm + math.pi) % (2 * math.pi) - math.pi
        margins.append(pm / wc if pm > 0 else 0.0)
    return min(margins) if margins else math.inf


MARGIN_STEP_S = 0.005
MARGIN_LIMIT_S = 0.5


def latency_margins(law: Law, veh: Vehicle, timing: Timing, est) -> dict[tuple[str, str], float]:
    """(axis, case) -> the extra mocap latency [s] at which that loop first goes unstable (inf beyond
    MARGIN_LIMIT_S): stepped in MARGIN_STEP_S, then bisected to 0.1 ms. The estimator keeps
    compensating the latency it is given, as it does in flight."""
    lin = law.spec.linearization(law.values)

    def unstable_at(extra, axes=AXES):
        return {(axis, case): max_real_pole(loop) >= 0.0
                for axis, cases in loops(law, veh, timing.with_extra_latency(extra), est, lin, axes).items()
                for case, loop in cases}

    first = unstable_at(0.0)
    out = {k: 0.0 for k, bad in first.items() if bad}
    pending = {k for k, bad in first.items() if not bad}
    lo = 0.0
    while pending and lo < MARGIN_LIMIT_S:
        hi = lo + MARGIN_STEP_S
        now = unstable_at(hi, {k[0] for k in pending})
        for k in [k for k in pending if now[k]]:
            a, b = lo, hi
            while b - a > 1e-4:
                mid = 0.5 * (a + b)
                a, b = (a, mid) if unstable_at(mid, (k[0],))[k] else (mid, b)
            out[k] = b
            pending.discard(k)
        lo = hi
    out.update({k: math.inf for k in pending})
    return out


SLOWDOWN_LIMIT = 20.0
ACCEL_LIMIT_MARGIN_MIN = 3.0   # what "stable with margin" asks of a vehicle whose climb is acceleration-limited


def accel_limit_margin(law: Law, veh: Vehicle, timing: Timing, est) -> float:
    """For a vehicle with a vertical controller: how much slower its climb shaping may get before the height
    loop goes unstable (inf if never, up to SLOWDOWN_LIMIT). The shaping's acceleration limit is a
    saturation inside the loop: a larger height error makes the shaping slower, as if its time constant
    grew, and a loop that is unstable for a slower shaping (conditionally stable: integral action, or a
    derivative gain that leans on the vehicle's own speed) oscillates in a limit cycle once errors are
    large enough to saturate it. 1.0 means unstable as it is."""
    if veh.vertical is None:
        return math.inf
    lin = law.spec.linearization(law.values)
    try:
        for f in np.geomspace(1.0, SLOWDOWN_LIMIT, 40):
            veh.shaping_slowdown = float(f)
            if any(max_real_pole(loop) >= 0.0 for case, loop in loops(law, veh, timing, est, lin, ("z",))["z"]
                   if case in ("", TYPICAL)):
                return float(f)
        return math.inf
    finally:
        veh.shaping_slowdown = 1.0


def verdicts(gains: str | dict, scenario: str | Scenario = "lab", vehicle: str = "qball2",
             control_rate_hz: float | None = None):
    law = Law(gains, np.random.default_rng(0))
    profile, sc = load_profile(vehicle), _scenario(scenario)
    veh = Vehicle(profile, sc)
    t = timing_of(sc, profile, control_rate_hz)
    est = load_estimator()
    margins = latency_margins(law, veh, t, est)
    accel_margin = accel_limit_margin(law, veh, t, est)
    out = []
    for axis, cases in loops(law, veh, t, est).items():
        for case, loop in cases:
            out.append(AxisVerdict(axis, case, max_real_pole(loop), margins[(axis, case)],
                                   accel_margin if axis == "z" else math.inf))
    return law, out, t


def attitude_margins(gains: str | dict, scenario: str | Scenario = "lab", vehicle: str = "qball2",
                     control_rate_hz: float | None = None) -> dict[str, float]:
    """Delay margins [s] (phase margin / crossover) of the attitude loops on the IMU: a direct law's own roll
    and pitch loops, and the vehicle's embedded loop (6) on roll and pitch ("embedded"), which the normalized
    laws fly through; {} for a normalized law. (A direct law's yaw loop closes its angle on the mocap: it is
    one of the mocap loops, in verdicts.)"""
    law = Law(gains, np.random.default_rng(0))
    if law.command_kind == NORMALIZED:
        return {}
    profile, sc = load_profile(vehicle), _scenario(scenario)
    veh = Vehicle(profile, sc)
    inner = delay(timing_of(sc, profile, control_rate_hz).inner_delay_s)
    lin = law.spec.linearization(law.values)
    out = {name: phase_delay_margin(_attitude_open_loop(lin.attitude[i], veh, i, inner))
           for i, name in enumerate(("roll", "pitch"))}
    out["embedded"] = min(phase_delay_margin(veh.embedded_attitude_open_loop(i)) for i in (0, 1))
    return out


def deciding(vs: list[AxisVerdict]) -> list[AxisVerdict]:
    """The cases the verdict rests on: GRNN at its typical |H|^2 (its bounds are information only)."""
    return [v for v in vs if v.case in ("", TYPICAL)]


def mocap_path_margin(vs: list[AxisVerdict], every_case: bool = False) -> float:
    """The smallest delay margin [s] of the loops closed through the mocap (a direct law's roll and pitch loops,
    closed on the IMU, are judged apart: attitude_margins); 0 if any deciding case is unstable. every_case:
    over every case, GRNN's |H|^2 bounds too, not only the deciding ones."""
    sel = vs if every_case else deciding(vs)
    if not all(v.stable for v in sel):
        return 0.0
    return min((v.delay_margin_s for v in sel), default=math.inf)


def ensemble_corners(ensemble) -> list[Scenario]:
    """The corners of a plant ensemble (sitl.ensemble) that this model can tell apart: every end of the ranges
    it reads, the latency at its high end only."""
    return ensemble.corners(LINEAR_MODEL_KEYS, WORSE_WHEN_HIGHER)


def corner_margin(gains: str | dict, corners: list[Scenario], vehicle: str = "qball2",
                  control_rate_hz: float | None = None) -> float:
    """The smallest mocap-path delay margin [s] over an ensemble's corners (ensemble_corners; 0 if unstable at
    any)."""
    return min(mocap_path_margin(verdicts(gains, c, vehicle, control_rate_hz)[1]) for c in corners)


def smallest_margin(vs: list[AxisVerdict], axes=AXES) -> float:
    """The deciding cases' smallest delay margin over `axes` [s]; 0 if any of them is unstable."""
    sel = [v for v in deciding(vs) if v.axis in axes]
    return 0.0 if not all(v.stable for v in sel) else min(v.delay_margin_s for v in sel)


def is_stable(gains: str | dict, **kw) -> bool:
    """The verdict: every axis stable."""
    return all(v.stable for v in deciding(verdicts(gains, **kw)[1]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gains", action="append", required=True)
    ap.add_argument("--scenario", default="lab")
    ap.add_argument("--vehicle", default="qball2")
    ap.add_argument("--control-rate", type=float, help="outer-loop rate [Hz] (default: the profile's)")
    ap.add_argument("--trajectory", action="append", default=[],
                    help="also check a trajectory (a preset or a file) against the vehicle's limits")
    ap.add_argument("--duration", type=float, default=35.0, help="of each --trajectory [s]")
    args = ap.parse_args(argv)
    from outer_loop.references import by_name, check_feasible
    feasible = True
    for name in args.trajectory:
        try:
            check_feasible(by_name(name), load_profile(args.vehicle).values["limits"], args.duration)
            print(f"trajectory {name}: within {args.vehicle}'s limits over {args.duration:g} s")
        except ValueError as e:
            print(f"trajectory {name}: {e}")
            feasible = False
    for g in args.gains:
        law, vs, t = verdicts(g, args.scenario, args.vehicle, args.control_rate)
        print(f"{law.name.upper()}:{law.gain_set} - scenario {args.scenario}; sensing delay "
              f"{t.mocap_delay_s * 1e3:.1f} ms, attitude-loop delay {t.inner_delay_s * 1e3:.1f} ms")
        for v in vs:
            dm = "inf" if math.isinf(v.delay_margin_s) else f"{v.delay_margin_s * 1e3:7.1f} ms"
            am = "" if math.isinf(v.accel_limit_margin) and v.axis != "z" else (
                f"   accel-limit margin {'inf' if math.isinf(v.accel_limit_margin) else f'x{v.accel_limit_margin:.2f}'}")
            print(f"  {v.axis:4s} {v.case:14s} max Re(pole) {v.max_real_pole:+9.3f} 1/s   delay margin {dm:>10}"
                  f"{am}   {'stable' if v.stable else 'UNSTABLE'}")
        for note in law.spec.linearization(law.values).notes:   # the law's own conditions (GRNN's (51))
            print(f"  {note}")
        print(f"  verdict: {'stable' if is_stable(g, scenario=args.scenario, vehicle=args.vehicle, control_rate_hz=args.control_rate) else 'UNSTABLE'}")
        print()
    return 0 if feasible else 1


if __name__ == "__main__":
    sys.exit(main())
