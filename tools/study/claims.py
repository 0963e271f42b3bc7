"""The paper's claims, each with its measured verdict and the numbers behind it (tools.study.report's first section).

The claims are the paper's own (its Section 4 tables and Section 5): GRNN tracks
with smaller errors of position and yaw than ECPD, AMRC and ANNC on both
experiments; ECPD is the worst on position; GRNN's improvement over ECPD is
the P_imp% its tables print; the adaptation stays bounded (Proposition 1, under
condition (51)); the scheme rejects disturbances. A verdict is measured on a
plant ensemble's test draws (sitl.ensemble: draws the tuner never saw), for
a family of gain sets: as printed, tuned by one rule (tools.study.tune_rule), and
like for like (every position law through the same embedded attitude loop).

Pure: every function reads experiment.summarize's cells
(key -> (mean, 95 % half-width, n)), nothing is flown here.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from tools.flights.metrics import improvement_percent

AXES = (("x", "x~"), ("y", "y~"), ("z", "z~"), ("psi_deg", "psi~"))
ROLES = ("ecpd", "amrc", "annc", "grnn")
P_IMP_TOLERANCE_PP = 20.0
HOLDS, FAILS, PARTLY = "holds", "does not hold", "holds only"


@dataclass(frozen=True)
class Family:
    """Gain sets standing for the paper's four schemes: role (ecpd, amrc, annc, grnn) -> table label."""
    name: str
    labels: dict[str, str]


@dataclass(frozen=True)
class Verdict:
    word: str        # HOLDS, FAILS or PARTLY (then `evidence` says when)
    evidence: str

    def cell(self) -> str:
        return f"**{self.word}**: {self.evidence}"


def _fmt(c) -> str:
    mean, half, n = c
    if not math.isfinite(mean):
        return "failed"
    return f"{mean:.4f} ± {half:.4f}" if n > 1 else f"{mean:.4f}"


def _short(label: str) -> str:
    return label.split(":", 1)[1] if ":" in label else label


def _sorted(summary, exp: str, fam: Family, key: str) -> list[tuple[str, tuple]]:
    return sorted(((role, summary[(exp, fam.labels[role])][key]) for role in ROLES),
                  key=lambda rc: rc[1][0])


def _disjoint(a, b) -> bool:
    return a[0] + a[1] < b[0] - b[1]


def grnn_best_on_every_axis(summary, exp: str, fam: Family) -> Verdict:
    """GRNN's mean error is the smallest of the four on x, y, z and psi; 'holds' needs its 95 % interval clear
    of the runner-up's on every axis."""
    first, clear, notes = [], [], []
    for key, name in AXES:
        order = _sorted(summary, exp, fam, key)
        (best, bc), (second, sc) = order[0], order[1]
        if best == "grnn":
            first.append(name)
            if _disjoint(bc, sc):
                clear.append(name)
            else:
                notes.append(f"{name} GRNN {_fmt(bc)} vs {second.upper()} {_fmt(sc)} overlap")
        else:
            g = summary[(exp, fam.labels["grnn"])][key]
            notes.append(f"{name} {best.upper()} {_fmt(bc)} < GRNN {_fmt(g)}")
    if len(clear) == len(AXES):
        return Verdict(HOLDS, "GRNN first on every axis, intervals clear of the runner-up")
    if not first:
        return Verdict(FAILS, "; ".join(notes))
    clear_text = "" if clear == first else (f" (clear of the runner-up: {', '.join(clear)})" if clear else
                                            " (no interval clear of the runner-up)")
    return Verdict(PARTLY, f"on {', '.join(first)}{clear_text}; " + "; ".join(notes))


def ecpd_worst_on_position(summary, exp: str, fam: Family) -> Verdict:
    """ECPD's pos~ (the x/y/z RMS combined) is the largest of the four."""
    order = _sorted(summary, exp, fam, "pos")
    text = " < ".join(f"{role.upper()} {_fmt(c)}" for role, c in order)
    if order[-1][0] != "ecpd":
        return Verdict(FAILS, text)
    return Verdict(HOLDS if _disjoint(order[-2][1], order[-1][1]) else PARTLY,
                   text + ("" if _disjoint(order[-2][1], order[-1][1]) else " (last two overlap)"))


def p_imp_as_printed(summary, exp: str, fam: Family, paper: dict) -> Verdict:
    """GRNN's P_imp% over ECPD per axis within P_IMP_TOLERANCE_PP of the paper's table."""
    inside, cells = [], []
    for key, name in AXES:
        sim = improvement_percent(summary[(exp, fam.labels["ecpd"])][key][0],
                                  summary[(exp, fam.labels["grnn"])][key][0])
        pap = improvement_percent(paper["ecpd"][key], paper["grnn"][key])
        ok = abs(sim - pap) <= P_IMP_TOLERANCE_PP
        inside += [name] if ok else []
        cells.append(f"{name} {sim:.1f} % (paper {pap:.1f})")
    word = HOLDS if len(inside) == len(AXES) else FAILS if not inside else PARTLY
    where = "" if word != PARTLY else f"on {', '.join(inside)}: "
    return Verdict(word, where + "; ".join(cells) + f" (tolerance {P_IMP_TOLERANCE_PP:g} pp)")


def adaptation_bounded(summary, exp: str, fam: Family, condition_51: list[bool]) -> Verdict:
    """Every test draw flown by GRNN without divergence or failsafe (the tracking error and the adaptation
    stayed bounded), and whether (51), the theorem's condition, holds for that set."""
    cell = summary[(exp, fam.labels["grnn"])]
    n = cell["x"][2]
    c51 = "holds" if all(condition_51) else "violated on " + ", ".join(
        name.rstrip("~") for (_, name), ok in zip(AXES, condition_51, strict=True) if not ok)
    text = f"{n - cell['failed']} of {n} draws flown to the end on track; (51) {c51}"
    if cell["failed"]:
        return Verdict(FAILS, text + f"; {cell['diverged']} diverged, {cell.get('touched_floor', 0)} came down on "
                                     f"the floor, {cell['lost_track']} lost the track")
    return Verdict(HOLDS if all(condition_51) else PARTLY, text + ("" if all(condition_51) else
                                                                  " (bounded in flight without the condition)"))


def most_robust(summary, exp: str, fam: Family) -> Verdict:
    """Disturbance rejection across plausible labs: GRNN's 90th percentile of pos~ over the ensemble's draws
    (mass, centre of mass, gusts, rotor lag, mocap noise and latency, IMU noise) is the smallest."""
    order = sorted(ROLES, key=lambda r: summary[(exp, fam.labels[r])]["pos_p90"])
    text = " < ".join(f"{r.upper()} {summary[(exp, fam.labels[r])]['pos_p90']:.4f}" for r in order)
    return Verdict(HOLDS if order[0] == "grnn" else FAILS, "p90 of pos~ " + text)


def network_helps(summary, exp: str, grnn_label: str, ablated_label: str) -> Verdict:
    """GRNN against the same law with its network off (its PD part alone): the improvement per axis."""
    cells, better = [], []
    for key, name in AXES:
        on, off = summary[(exp, grnn_label)][key], summary[(exp, ablated_label)][key]
        p = improvement_percent(off[0], on[0])
        cells.append(f"{name} {p:+.1f} %")
        better += [name] if _disjoint(on, off) else []
    pos = improvement_percent(summary[(exp, ablated_label)]["pos"][0], summary[(exp, grnn_label)]["pos"][0])
    word = HOLDS if pos > 0 and "x~" in better and "y~" in better else FAILS if pos <= 0 else PARTLY
    return Verdict(word, f"pos~ {pos:+.1f} % ({'; '.join(cells)}; interval clear of the PD's on "
                         f"{', '.join(better) or 'no axis'})")
