"""Reference trajectories x_d^w(t) = (x_d, y_d, z_d, psi_d) with analytic rates, named or from a file.

Every reference is one form in W (z up), evaluated exactly:
    x_d^w(t) = origin + sum of harmonics + a piecewise cubic,
- a harmonic: amplitude sin(omega t + phase) on one axis (x, y, z or psi);
- the piecewise cubic: a C2 spline through time-stamped waypoints (zero velocity at both ends), or a
  cubic Hermite through a CSV of positions and velocities (velocities estimated by the same spline when the
  CSV has none); before its first time it holds its first point, after its last its last, at rest.
The paper's references are harmonics (the Lissajous form of (75)-(78)):
- lemniscate (75)-(76): x = 0.5 sin(2 pi t / 4), y = cos(2 pi t / 8), z = 1
- circle (77)-(78):     x = 0.75 sin(2 pi t / 5), y = 0.75 cos(2 pi t / 5), z = 1
- hover: the origin, nothing else.
A trajectory file (TOML, or a bare CSV) is any of these (`load_trajectory`, format in docs/MODEL.md);
`check_feasible` tests one against a vehicle profile's limits before anything flies.
Output layout (float64[12]): [0:4] position and yaw, [4:8] their rates,
[8:12] their accelerations (m, m/s, m/s^2; rad, rad/s, rad/s^2).
"""
from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import NamedTuple

import numpy as np

from bridge.kernel import kernel

AXES = ("x", "y", "z", "psi")
MAX_OFFSET_M = 100.0       # a reference further than this from the lab's origin is a typo
FEASIBLE_FRACTION = 0.8    # of each limit: the rest is the feedback's authority
FEASIBILITY_RATE_HZ = 100.0


class Reference(NamedTuple):
    name: str
    origin: np.ndarray     # (4,) x0, y0, z0 [m], psi0 [rad]
    amplitude: np.ndarray  # (n, 4) harmonic amplitudes per axis [m | rad]
    omega: np.ndarray      # (n, 4) their angular frequencies [rad/s]
    phase: np.ndarray      # (n, 4) their phases [rad]
    breaks: np.ndarray     # (m,) the piecewise cubic's breakpoints [s] (m = 0: none)
    coeffs: np.ndarray     # (m - 1, 4, 4) per interval and axis: c0 + c1 s + c2 s^2 + c3 s^3, s = t - breaks[k]

    def sample(self, t: float) -> np.ndarray:
        out = np.empty(12)
        reference_at(self, t, out)
        return out


@kernel
def reference_at(ref, t, out):
    """Sample the reference at time t [s] into out[0:12]."""
    for i in range(12):
        out[i] = 0.0
    for i in range(4):
        out[i] = ref.origin[i]
    for k in range(ref.amplitude.shape[0]):
        for i in range(4):
            a, w = ref.amplitude[k, i], ref.omega[k, i]
            if a == 0.0:
                continue
            arg = w * t + ref.phase[k, i]
            s, c = math.sin(arg), math.cos(arg)
            out[i] += a * s
            out[4 + i] += a * w * c
            out[8 + i] -= a * w * w * s
    m = ref.breaks.shape[0]
    if m >= 2:
        if t <= ref.breaks[0]:
            k, s, moving = 0, 0.0, False
        elif t >= ref.breaks[m - 1]:
            k, s, moving = m - 2, ref.breaks[m - 1] - ref.breaks[m - 2], False
        else:
            k = min(m - 2, max(0, np.searchsorted(ref.breaks, t, side="right") - 1))
            s, moving = t - ref.breaks[k], True
        for i in range(4):
            c0, c1, c2, c3 = ref.coeffs[k, i, 0], ref.coeffs[k, i, 1], ref.coeffs[k, i, 2], ref.coeffs[k, i, 3]
            out[i] += c0 + s * (c1 + s * (c2 + s * c3))
            if moving:
                out[4 + i] += c1 + s * (2.0 * c2 + 3.0 * s * c3)
                out[8 + i] += 2.0 * c2 + 6.0 * s * c3


def _none_3d() -> np.ndarray:
    return np.zeros((0, 4, 4))


def harmonic(name: str, origin, terms=()) -> Reference:
    """origin plus harmonics given as (axis index, amplitude, omega rad/s, phase rad)."""
    n = max(1, len(terms))
    amp, om, ph = np.zeros((n, 4)), np.zeros((n, 4)), np.zeros((n, 4))
    for k, (i, a, w, p) in enumerate(terms):
        amp[k, i], om[k, i], ph[k, i] = a, w, p
    return Reference(name, np.asarray(origin, dtype=float), amp, om, ph, np.zeros(0), _none_3d())


def lemniscate() -> Reference:
    """Experiment 1, (75)-(76)."""
    return harmonic("lemniscate", [0.0, 0.0, 1.0, 0.0],
                    [(0, 0.5, 2 * math.pi / 4, 0.0), (1, 1.0, 2 * math.pi / 8, math.pi / 2)])


def circle() -> Reference:
    """Experiment 2, (77)-(78)."""
    w = 2 * math.pi / 5
    return harmonic("circle", [0.0, 0.0, 1.0, 0.0], [(0, 0.75, w, 0.0), (1, 0.75, w, math.pi / 2)])


def hover(x: float = 0.0, y: float = 0.0, z: float = 1.0, yaw: float = 0.0) -> Reference:
    return harmonic("hover", [x, y, z, yaw])


def slow_circle(radius: float = 0.5, period_s: float = 20.0, z: float = 1.0) -> Reference:
    """A gentle circle for checking that a law tracks at all."""
    w = 2 * math.pi / period_s
    return harmonic("slow_circle", [0.0, 0.0, z, 0.0], [(0, radius, w, 0.0), (1, radius, w, math.pi / 2)])


REFERENCES = {"lemniscate": lemniscate, "circle": circle, "hover": hover, "slow_circle": slow_circle}


class TrajectoryError(ValueError):
    """A trajectory file that cannot be flown as written (the message names the file and the field)."""


SPEED_MAX = 4.0   # of a path's own speed: beyond, a typo rather than a study


def faster(ref: Reference, factor: float) -> Reference:
    """The same path flown `factor` times as fast (time t of the new one is factor t of the old): harmonic
    frequencies times factor, the spline's breakpoints divided by it and its coefficients rescaled
    (c_k s^k with s = factor s_new). Named `<name>@<factor>x`."""
    if not math.isfinite(factor) or not 0.0 < factor <= SPEED_MAX:
        raise ValueError(f"speed factor {factor!r}: expected 0 < factor <= {SPEED_MAX:g}")
    powers = factor ** np.arange(4)
    return ref._replace(name=f"{ref.name}@{factor:g}x", omega=ref.omega * factor, breaks=ref.breaks / factor,
                        coeffs=ref.coeffs * powers)


def by_name(name: str) -> Reference:
    """A named preset, or a trajectory file (a path: .toml or .csv); `<either>@<k>x` flies it k times as fast
    (faster)."""
    base, at, speed = name.rpartition("@")
    if at and speed.endswith("x") and base:
        try:
            factor = float(speed[:-1])
        except ValueError:
            raise ValueError(f"trajectory {name!r}: {speed!r} is not a speed factor such as 1.5x") from None
        return faster(by_name(base), factor)
    if name in REFERENCES:
        return REFERENCES[name]()
    if name.endswith((".toml", ".csv")) or "/" in name:
        return load_trajectory(name)
    raise ValueError(f"unknown trajectory {name!r}; known: {sorted(REFERENCES)}, or a .toml / .csv file")


def _number(v, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise TrajectoryError(f"{where}: expected a finite number, got {v!r}")
    return float(v)


def _vector(v, n: int, where: str) -> np.ndarray:
    if not isinstance(v, list) or len(v) != n:
        raise TrajectoryError(f"{where}: expected {n} numbers, got {v!r}")
    return np.array([_number(x, f"{where}[{i}]") for i, x in enumerate(v)])


def _spline(name: str, t: np.ndarray, p: np.ndarray, v: np.ndarray | None, where: str):
    """(breaks, coeffs) of a C2 spline through (t, p) with zero end velocity, or of the cubic Hermite through
    (t, p, v)."""
    from scipy.interpolate import CubicHermiteSpline, CubicSpline

    if len(t) < 2:
        raise TrajectoryError(f"{where}: at least two points are needed, got {len(t)}")
    if not np.all(np.diff(t) > 0):
        k = int(np.argmax(np.diff(t) <= 0))
        raise TrajectoryError(f"{where}: times must increase (point {k + 1} at {t[k + 1]:g} s follows {t[k]:g} s)")
    s = CubicSpline(t, p, axis=0, bc_type="clamped") if v is None else CubicHermiteSpline(t, p, v, axis=0)
    # scipy's c[j, k, i] multiplies (t - x_k)^(3 - j) on axis i
    coeffs = np.ascontiguousarray(np.transpose(s.c[::-1], (1, 2, 0)))
    return np.asarray(s.x, dtype=float), coeffs


def _spline_with_rests(name: str, t: np.ndarray, p: np.ndarray, holds: np.ndarray, where: str):
    """(breaks, coeffs) through waypoints (t, p), resting holds[k] s at waypoint k: the vehicle reaches it at
    t[k], stays there, still, until t[k] + holds[k], then moves on. Between rests a clamped C2 spline (at rest
    at both its ends); a rest is a constant piece. Without a rest this is the one spline through every point."""
    n = len(t)
    for k in range(n - 1):
        if holds[k] > 0.0 and t[k] + holds[k] >= t[k + 1]:   # (times that do not increase: _spline says so)
            raise TrajectoryError(f"{where}[{k}].hold_s: the rest ({holds[k]:g} s from {t[k]:g} s) runs into "
                                  f"waypoint {k + 1} at {t[k + 1]:g} s")
    breaks: list = []
    coeffs: list = []

    def rest(k):
        breaks.append(t[k])
        piece = np.zeros((1, p.shape[1], 4))
        piece[0, :, 0] = p[k]
        coeffs.append(piece)

    if holds[0] > 0.0:
        rest(0)
    seg_t, seg_p = [t[0] + holds[0]], [p[0]]
    for k in range(1, n):
        seg_t.append(t[k])
        seg_p.append(p[k])
        if holds[k] > 0.0 or k == n - 1:
            b, c = _spline(name, np.array(seg_t), np.array(seg_p), None, where)
            breaks.extend(b[:-1])
            coeffs.append(c)
            if holds[k] > 0.0:
                rest(k)
            seg_t, seg_p = [t[k] + holds[k]], [p[k]]
    breaks.append(t[-1] + holds[-1])
    return np.asarray(breaks, dtype=float), np.ascontiguousarray(np.concatenate(coeffs))


def _read_csv(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """t_s, x_m, y_m, z_m, psi_rad columns, and optionally vx_m_s, vy_m_s, vz_m_s, psidot_rad_s."""
    pos_cols = ("t_s", "x_m", "y_m", "z_m", "psi_rad")
    vel_cols = ("vx_m_s", "vy_m_s", "vz_m_s", "psidot_rad_s")
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
    except OSError as e:
        raise TrajectoryError(f"{path}: {e.strerror or e}") from None
    if not rows:
        raise TrajectoryError(f"{path}: no rows (a header {','.join(pos_cols)} and one row per point)")
    header = set(rows[0])
    missing = [c for c in pos_cols if c not in header]
    if missing:
        raise TrajectoryError(f"{path}: missing column(s) {missing}; expected {','.join(pos_cols)}"
                              f"[,{','.join(vel_cols)}]")
    with_v = all(c in header for c in vel_cols)

    def col(name: str) -> np.ndarray:
        out = np.empty(len(rows))
        for i, r in enumerate(rows):
            try:
                out[i] = float(r[name])
            except (TypeError, ValueError):
                raise TrajectoryError(f"{path}: row {i + 2}, {name}: not a number: {r[name]!r}") from None
            if not math.isfinite(out[i]):
                raise TrajectoryError(f"{path}: row {i + 2}, {name}: not finite")
        return out
    t = col("t_s")
    p = np.stack([col(c) for c in pos_cols[1:]], axis=1)
    v = np.stack([col(c) for c in vel_cols], axis=1) if with_v else None
    return t, p, v


def load_trajectory(path_text: str | Path) -> Reference:
    """A trajectory file: TOML (origin, harmonics, waypoints or a CSV) or a bare CSV; TrajectoryError if it is
    not one (see docs/MODEL.md for the format)."""
    import tomllib

    path = Path(path_text)
    if path.suffix == ".csv":
        t, p, v = _read_csv(path)
        breaks, coeffs = _spline(path.stem, t, p, v, str(path))
        ref = Reference(path.stem, np.zeros(4), np.zeros((1, 4)), np.zeros((1, 4)), np.zeros((1, 4)), breaks, coeffs)
        return _checked(ref, str(path))
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise TrajectoryError(f"{path}: {e.strerror or e}") from None
    except tomllib.TOMLDecodeError as e:
        raise TrajectoryError(f"{path}: not TOML: {e}") from None
    known = {"name", "description", "origin", "harmonic", "waypoint", "csv"}
    unknown = sorted(set(raw) - known)
    if unknown:
        raise TrajectoryError(f"{path}: unknown key {unknown[0]!r}; known: {sorted(known)}")
    name = raw.get("name", path.stem)
    if not isinstance(name, str) or not name:
        raise TrajectoryError(f"{path}: name: expected a string")
    origin = _vector(raw.get("origin", [0.0, 0.0, 0.0, 0.0]), 4, f"{path}: origin")   # optional: the lab's
    terms = []
    for k, h in enumerate(raw.get("harmonic", [])):
        where = f"{path}: harmonic[{k}]"
        if not isinstance(h, dict) or set(h) - {"axis", "amplitude", "period_s", "phase_rad"}:
            raise TrajectoryError(f"{where}: expected axis, amplitude, period_s and phase_rad")
        if h.get("axis") not in AXES:
            raise TrajectoryError(f"{where}.axis: one of {AXES}, got {h.get('axis')!r}")
        period = _number(h.get("period_s"), f"{where}.period_s")
        if period <= 0:
            raise TrajectoryError(f"{where}.period_s: must be positive, got {period:g}")
        terms.append((AXES.index(h["axis"]), _number(h.get("amplitude"), f"{where}.amplitude"),
                      2 * math.pi / period, _number(h.get("phase_rad", 0.0), f"{where}.phase_rad")))
    ref = harmonic(name, origin, terms)
    if "waypoint" in raw and "csv" in raw:
        raise TrajectoryError(f"{path}: give waypoints or a csv, not both")
    if "waypoint" in raw:
        wps = raw["waypoint"]
        if not isinstance(wps, list):
            raise TrajectoryError(f"{path}: waypoint: expected [[waypoint]] tables")
        t = np.array([_number(w.get("t_s") if isinstance(w, dict) else None, f"{path}: waypoint[{k}].t_s")
                      for k, w in enumerate(wps)])
        p = np.stack([_vector(w.get("position"), 4, f"{path}: waypoint[{k}].position") for k, w in enumerate(wps)]) \
            if len(wps) else np.zeros((0, 4))
        for k, w in enumerate(wps):
            unknown = sorted(set(w) - {"t_s", "position", "hold_s"})
            if unknown:
                raise TrajectoryError(f"{path}: waypoint[{k}]: unknown key {unknown[0]} (t_s, position, hold_s)")
        holds = np.array([_number(w.get("hold_s", 0.0), f"{path}: waypoint[{k}].hold_s") for k, w in enumerate(wps)])
        if np.any(holds < 0.0):
            raise TrajectoryError(f"{path}: waypoint[{int(np.argmax(holds < 0))}].hold_s: must not be negative")
        if len(t) < 2:
            raise TrajectoryError(f"{path}: waypoint: at least two points are needed, got {len(t)}")
        breaks, coeffs = _spline_with_rests(name, t, p, holds, f"{path}: waypoint")
        ref = ref._replace(breaks=breaks, coeffs=coeffs)
    elif "csv" in raw:
        if not isinstance(raw["csv"], str):
            raise TrajectoryError(f"{path}: csv: expected a file name")
        t, p, v = _read_csv(path.parent / raw["csv"])
        breaks, coeffs = _spline(name, t, p, v, f"{path}: csv")
        ref = ref._replace(breaks=breaks, coeffs=coeffs)
    return _checked(ref, str(path))


def _checked(ref: Reference, where: str) -> Reference:
    """Finite everywhere and within MAX_OFFSET_M of the origin over its span (and 60 s of harmonics)."""
    span = max(60.0, float(ref.breaks[-1]) if len(ref.breaks) else 0.0)
    for t in np.arange(0.0, span + 1e-9, 0.05):
        r = ref.sample(float(t))
        if not np.all(np.isfinite(r)):
            raise TrajectoryError(f"{where}: not finite at t = {t:.2f} s")
        if float(np.max(np.abs(r[0:3]))) > MAX_OFFSET_M:
            raise TrajectoryError(f"{where}: {float(np.max(np.abs(r[0:3]))):.1f} m from the origin at t = {t:.2f} s "
                                  f"(at most {MAX_OFFSET_M:g} m)")
    return ref


def check_feasible(ref: Reference, limits: dict, duration_s: float, gravity_m_s2: float = 9.81) -> None:
    """TrajectoryError if flying ref for duration_s needs more than FEASIBLE_FRACTION of the vehicle's limits
    (a profile's [limits]: tilt_max_rad, climb_up_max_m_s, climb_down_max_m_s, yaw_rate_max_rad_s): the tilt its
    horizontal acceleration needs (atan(|a_xy| / (g + a_z))), its climb and descent rates, its yaw rate."""
    f = FEASIBLE_FRACTION
    bounds = (("tilt", limits["tilt_max_rad"], "deg", math.degrees),
              ("climb rate", limits["climb_up_max_m_s"], "m/s", float),
              ("descent rate", limits["climb_down_max_m_s"], "m/s", float),
              ("yaw rate", limits["yaw_rate_max_rad_s"], "deg/s", math.degrees))
    worst = [(0.0, 0.0)] * 4   # (value, t)
    for t in np.arange(0.0, duration_s + 1e-9, 1.0 / FEASIBILITY_RATE_HZ):
        r = ref.sample(float(t))
        need = (math.atan2(math.hypot(r[8], r[9]), max(1e-6, gravity_m_s2 + r[10])), r[6], -r[6], abs(r[7]))
        worst = [(v, float(t)) if v > w[0] else w for v, w in zip(need, worst, strict=True)]
    for (what, limit, unit, conv), (value, t) in zip(bounds, worst, strict=True):
        if value > f * limit:
            raise TrajectoryError(
                f"trajectory {ref.name!r} is not feasible: it needs a {what} of {conv(value):.3g} {unit} at t = {t:.2f} s;"
                f" the vehicle's limit is {conv(limit):.3g} {unit}, of which at most {f:.0%} is planned (the rest "
                f"is the feedback's)")


def check_trajectories(names, limits: dict, duration_s: float) -> None:
    """check_feasible for each named trajectory (preset or file): the first that cannot be flown raises."""
    for name in names:
        check_feasible(by_name(name), limits, duration_s)
