"""The paper's claims, each with its measured verdict and the numbers behind it (tools.study.report's first section).

The claims are the paper's own (its Section 4 tables and Section 5): GRNN tracks
with smaller errors of position and yaw than ECPD, AMRC and ANNC on both
experiments; ECPD is the worst on position; GRNN's improvement over ECPD is
the P_imp% its tables print; the adaptation stays bounded (Proposition 1, under
condition (51)); the scheme rejects disturbances. A verdict is measured on a
plant ensemble's test draws (sitl.ensemble: draws the tuner never saw), for
a family of gain sets: as printed, tuned by one rule (tools.study.tune_rule), and
like for like (every position law through the same embedded attitude loop).

Every scheme flies the same draws with the same seeds, so every comparison is
paired, draw by draw (tools.study.paired): the geometric mean of the per-draw
ratios with its interval, how many draws favour each side, Wilcoxon's
signed-rank test, and Holm's correction over the whole family of comparisons
the table reads (`Evidence`: the claims are computed once to collect the
family, then again with the adjusted p-values). "Clearly better" is an
adjusted p below paired.ALPHA in that direction. The words:

- holds: every part of the claim (every axis, every rival) clearly as the paper says;
- does not hold: some part clearly against it;
- inconclusive: neither (the differences are not clear, or the claim's
  condition is not met and so it was not tested).

Pure: rows of experiment.run_jobs in, verdicts out; nothing is flown here.
"""
from __future__ import annotations

import math
import zlib
from dataclasses import dataclass

import numpy as np

from tools.flights.metrics import ADAPTATION_GROWTH_MAX, improvement_percent
from tools.study.paired import ALPHA, Paired, adjusted, compare, p90_difference

AXES = (("x", "x~"), ("y", "y~"), ("z", "z~"), ("psi_deg", "psi~"))
TORQUES = (("tau_x", "tau_phi"), ("tau_y", "tau_theta"))   # Fig. 6's claim: the roll and pitch torques
ROLES = ("ecpd", "amrc", "annc", "grnn")
P_IMP_TOLERANCE_PP = 20.0
HOLDS, FAILS, INCONCLUSIVE = "holds", "does not hold", "inconclusive"
RULE = ("*holds*: every part of the claim (each axis, each rival) clearly as the paper says; *does not hold*: "
        "some part clearly against it; *inconclusive*: neither. \"Clearly\": paired by draw (the same draws and "
        "seeds for every scheme), Wilcoxon's signed-rank test on the per-draw log ratio (a failed run loses its "
        f"draw), Holm-corrected over every comparison in the table, adjusted p < {ALPHA:g}; effects are the "
        "geometric mean of the per-draw ratios [95 % interval], then the draws each side wins.")
_FAILED_FLAGS = ("diverged", "pose_lost", "takeoff_failed", "touched_floor")


@dataclass(frozen=True)
class Family:
    """Gain sets standing for the paper's four schemes: role (ecpd, amrc, annc, grnn) -> table label."""
    name: str
    labels: dict[str, str]


@dataclass(frozen=True)
class Verdict:
    word: str        # HOLDS, FAILS or INCONCLUSIVE
    evidence: str

    def cell(self) -> str:
        return f"**{self.word}**: {self.evidence}"


class Evidence:
    """Per-draw scores of every (experiment, scheme), and the paired comparisons the claims make of them.

    Collecting: `pair` compares and remembers. `close_family()` then adjusts every remembered comparison
    (Holm), and from then on `pair` returns the adjusted one; a comparison outside the family is an error
    (the correction would not cover it)."""

    def __init__(self, rows: list[dict]):
        groups: dict[tuple[str, str], list[dict]] = {}
        for row in rows:
            groups.setdefault((row["experiment"], row["scheme"]), []).append(row)
        self._rows = {k: sorted(rs, key=lambda r: r["seed"]) for k, rs in groups.items()}
        self._raw: dict[tuple, Paired] = {}
        self._adjusted: dict[tuple, Paired] | None = None
        self._p90: dict[tuple, tuple[float, float, float]] = {}

    def values(self, exp: str, label: str, key: str) -> np.ndarray:
        """A row field in draw (seed) order: a score is inf where the run failed (metrics.tracking_rms)."""
        return np.array([float(r[key]) for r in self._rows[(exp, label)]])

    def draws(self, exp: str, label: str) -> int:
        return len(self._rows[(exp, label)])

    def failed(self, exp: str, label: str) -> dict[str, int]:
        rs = self._rows[(exp, label)]
        return {f: sum(bool(r.get(f)) for r in rs) for f in (*_FAILED_FLAGS, "lost_track")}

    def pair(self, exp: str, a: str, b: str, key: str) -> Paired:
        k = (exp, a, b, key)
        if self._adjusted is not None:
            if k not in self._adjusted:
                raise KeyError(f"{k}: not among the {len(self._adjusted)} comparisons the correction covers")
            return self._adjusted[k]
        if k not in self._raw:
            sa, sb = (self._rows[(exp, lab)] for lab in (a, b))
            if [r["seed"] for r in sa] != [r["seed"] for r in sb]:
                raise ValueError(f"{a} and {b} did not fly the same draws on {exp}: no paired comparison")
            self._raw[k] = compare(self.values(exp, a, key), self.values(exp, b, key))
        return self._raw[k]

    def p90_difference(self, exp: str, a: str, b: str, confidence: float) -> tuple[float, float, float]:
        """paired.p90_difference of pos~, a against b, its bootstrap seeded by the pair (so the report repeats)
        and kept: the claims are computed twice (`close_family`)."""
        k = (exp, a, b, confidence)
        if k not in self._p90:
            seed = zlib.crc32(f"{exp} {a} {b}".encode())
            self._p90[k] = p90_difference(self.values(exp, a, "pos"), self.values(exp, b, "pos"), confidence, seed)
        return self._p90[k]

    def close_family(self) -> int:
        self._adjusted = adjusted(self._raw)
        return len(self._adjusted)


def _vs(ev: Evidence, exp: str, fam: Family, role: str, rival: str, key: str) -> Paired:
    return ev.pair(exp, fam.labels[role], fam.labels[rival], key)


def grnn_best_on_every_axis(ev: Evidence, exp: str, fam: Family) -> Verdict:
    """GRNN's error is clearly below each of the other three's on x, y, z and psi."""
    return _grnn_smallest(ev, exp, fam, AXES)


def grnn_smallest_torques(ev: Evidence, exp: str, fam: Family) -> Verdict:
    """Fig. 6: the roll and pitch torques GRNN makes the rotors produce (RMS) are clearly below each of the
    other three's."""
    return _grnn_smallest(ev, exp, fam, TORQUES)


def _grnn_smallest(ev: Evidence, exp: str, fam: Family, keys) -> Verdict:
    parts, held, against = [], 0, 0
    for key, name in keys:
        rivals = [(r, _vs(ev, exp, fam, "grnn", r, key)) for r in ROLES if r != "grnn"]
        worse = [(r, c) for r, c in rivals if c.verdict() == 1]
        unclear = [(r, c) for r, c in rivals if c.verdict() == 0]
        if worse:
            against += 1
            parts.append(f"{name} against: " + "; ".join(f"vs {r.upper()} {c.text('GRNN', r.upper())}"
                                                         for r, c in worse))
        elif unclear:
            parts.append(f"{name} not clear: " + "; ".join(f"vs {r.upper()} {c.text('GRNN', r.upper())}"
                                                           for r, c in unclear))
        else:
            held += 1
            parts.append(f"{name} clearly below all three")
    word = HOLDS if held == len(keys) else FAILS if against else INCONCLUSIVE
    return Verdict(word, "; ".join(parts))


def ecpd_worst_on_position(ev: Evidence, exp: str, fam: Family) -> Verdict:
    """ECPD's pos~ (the x/y/z RMS combined) is clearly above each of the other three's."""
    rivals = [(r, _vs(ev, exp, fam, "ecpd", r, "pos")) for r in ROLES if r != "ecpd"]
    text = "; ".join(f"vs {r.upper()} {c.text('ECPD', r.upper())}" for r, c in rivals)
    if any(c.verdict() == -1 for _, c in rivals):
        return Verdict(FAILS, text)
    return Verdict(HOLDS if all(c.verdict() == 1 for _, c in rivals) else INCONCLUSIVE, text)


def p_imp_as_printed(ev: Evidence, exp: str, fam: Family, paper: dict) -> Verdict:
    """GRNN's P_imp% over ECPD per axis, (1 - the paired ratio) x 100 with its 95 % interval, against the
    paper's table +- P_IMP_TOLERANCE_PP: holds when every axis's interval reaches the tolerance band, does not
    hold when one lies outside it."""
    outside, cells = [], []
    for key, name in AXES:
        c = _vs(ev, exp, fam, "grnn", "ecpd", key)
        pap = improvement_percent(paper["ecpd"][key], paper["grnn"][key])
        if not math.isfinite(c.ratio):
            outside.append(name)
            cells.append(f"{name} no draw both flew (paper {pap:.1f})")
            continue
        lo, mid, hi = ((1.0 - c.hi) * 100.0, (1.0 - c.ratio) * 100.0, (1.0 - c.lo) * 100.0)
        if hi < pap - P_IMP_TOLERANCE_PP or lo > pap + P_IMP_TOLERANCE_PP:
            outside.append(name)
        cells.append(f"{name} {mid:.1f} % [{lo:.1f}, {hi:.1f}] (paper {pap:.1f})")
    word = FAILS if outside else HOLDS
    where = f"outside on {', '.join(outside)}: " if outside else ""
    return Verdict(word, where + "; ".join(cells) + f" (tolerance {P_IMP_TOLERANCE_PP:g} pp)")


def adaptation_bounded(ev: Evidence, exp: str, fam: Family, condition_51: list[bool]) -> Verdict:
    """Proposition 1 under (51): on every test draw GRNN flew to the end on track and its weights' norm
    (logged each flight) stayed finite and stopped growing (the peak of the trajectory's last third within
    ADAPTATION_GROWTH_MAX of the first two thirds'). A failed flight contradicts it; a norm still climbing at the
    end, or a set that violates (51), leaves it untested."""
    label = fam.labels["grnn"]
    n, f = ev.draws(exp, label), ev.failed(exp, label)
    failed = sum(f[k] for k in (*_FAILED_FLAGS, "lost_track"))
    c51 = "holds" if all(condition_51) else "violated on " + ", ".join(
        name.rstrip("~") for (_, name), ok in zip(AXES, condition_51, strict=True) if not ok)
    peak, growth = ev.values(exp, label, "adapted_norm_peak"), ev.values(exp, label, "adapted_norm_growth")
    flown = np.isfinite(growth)
    climbing = int(np.sum(~flown | (growth > ADAPTATION_GROWTH_MAX)))
    norms = (f"the norm of Phi peaks at {np.nanmax(np.where(np.isfinite(peak), peak, np.nan)):.3g}, its last "
             f"third's peak against the rest's {np.min(growth[flown]) * 100:+.1f} to "
             f"{np.max(growth[flown]) * 100:+.1f} %" if flown.any() else "the norm of Phi not finite on any draw")
    text = f"{n - failed} of {n} draws flown to the end on track; {norms}; (51) {c51}"
    if failed:
        return Verdict(FAILS, text + f"; {f['diverged']} diverged, {f['touched_floor']} came down on the floor, "
                                     f"{f['pose_lost']} lost the pose, {f['lost_track']} lost the track")
    if climbing:
        return Verdict(INCONCLUSIVE, text + f" (on {climbing} of {n} draws the norm was still growing at the end, "
                                            f"beyond {ADAPTATION_GROWTH_MAX * 100:g} %)")
    if not all(condition_51):
        return Verdict(INCONCLUSIVE, text + " (bounded in flight, but the proposition's condition is not met: "
                                            "not a test of it)")
    return Verdict(HOLDS, text)


def most_robust(ev: Evidence, exp: str, fam: Family) -> Verdict:
    """Disturbance rejection across plausible labs: GRNN's 90th percentile of pos~ over the ensemble's draws
    is clearly below each of the other three's (paired bootstrap intervals of the difference, Bonferroni over
    the three: each at 1 - ALPHA / 3)."""
    level = 1.0 - ALPHA / 3.0
    g = ev.values(exp, fam.labels["grnn"], "pos")
    cells, below, above = [], 0, 0
    for r in ROLES:
        if r == "grnn":
            continue
        d, lo, hi = ev.p90_difference(exp, fam.labels["grnn"], fam.labels[r], level)
        below += hi < 0
        above += lo > 0
        cells.append(f"GRNN - {r.upper()} {d * 1e3:+.1f} mm [{lo * 1e3:+.1f}, {hi * 1e3:+.1f}]")
    word = HOLDS if below == 3 else FAILS if above else INCONCLUSIVE
    return Verdict(word, f"p90 of pos~ (GRNN {np.percentile(np.where(np.isfinite(g), g, np.inf), 90):.4f} m): "
                         + "; ".join(cells) + f" ({level * 100:.1f} % intervals)")


def network_helps(ev: Evidence, exp: str, grnn_label: str, rival_label: str,
                  names: tuple[str, str] = ("on", "off")) -> Verdict:
    """GRNN against a rival that lacks its network: the same law with the network off (its PD part alone), or a
    PID (ECPD with integral action, what the network amounts to near zero error); pos~ clearly better with it."""
    pos = ev.pair(exp, grnn_label, rival_label, "pos")
    cells = [f"{name} {(1.0 - ev.pair(exp, grnn_label, rival_label, key).ratio) * 100.0:+.1f} %"
             + (" (clear)" if ev.pair(exp, grnn_label, rival_label, key).clear else "")
             for key, name in AXES]
    word = {-1: HOLDS, 1: FAILS, 0: INCONCLUSIVE}[pos.verdict()]
    return Verdict(word, f"pos~ {pos.text(*names)} (improvement per axis: {'; '.join(cells)})")


def ranking_text(rows: list[dict], exp: str, order: list, label=lambda s: s.label, name=lambda s: s.label) -> str:
    """A ranking (best first) with each neighbour compared to the next, paired by draw and Holm-corrected over
    the neighbours: `a < b` where a is clearly better, `a ~ b` where not, each with its draws won and p."""
    import itertools

    ev = Evidence(rows)
    pairs = list(itertools.pairwise(order))
    for a, b in pairs:
        ev.pair(exp, label(a), label(b), "pos")
    ev.close_family()
    text = f"{name(order[0])}" if order else ""
    for a, b in pairs:
        c = ev.pair(exp, label(a), label(b), "pos")
        text += (" < " if c.verdict() == -1 else " ~ ") + name(b) + \
            f" ({c.a_wins}:{c.b_wins} draws, p_Holm {c.p_adjusted:.2g})"
    return text

