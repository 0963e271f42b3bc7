"""tools.study.claims: each verdict from per-draw rows built by hand, where the right answer is known."""
from __future__ import annotations

import math

import numpy as np

from tools.study import claims
from tools.study.claims import FAILS, HOLDS, INCONCLUSIVE, Evidence, Family

FAM = Family("f", {r: r.upper() for r in claims.ROLES})
KEYS = ("x", "y", "z", "psi_deg", "pos")
DRAWS = 20


def _rows(scale: dict | None = None, failed: dict | None = None, noise: float = 0.02, seed: int = 0):
    """Twenty draws whose base errors vary a lot from draw to draw (as the ensemble's do); each role's error on a
    key is the base times scale[role][key] (default 1) times a little per-draw noise; failed[role] = the number
    of its draws that diverged (the first ones)."""
    rng = np.random.default_rng(seed)
    base = {k: rng.uniform(0.01, 0.05, DRAWS) for k in KEYS}
    rows = []
    for role in (*claims.ROLES, "off"):
        for i in range(DRAWS):
            row = {"experiment": "lemniscate", "scheme": role.upper(), "seed": 100 + i, "diverged": False,
                   "pose_lost": False, "takeoff_failed": False, "touched_floor": False, "lost_track": False,
                   "adapted_norm_peak": 2.0, "adapted_norm_growth": -0.01}
            for k in KEYS:
                row[k] = float(base[k][i] * (scale or {}).get(role, {}).get(k, 1.0) * math.exp(rng.normal(0, noise)))
            if i < (failed or {}).get(role, 0):
                row |= {"diverged": True} | {k: math.inf for k in KEYS}
            rows.append(row)
    return rows


def _verdict(rows, fn):
    """The claim as the report computes it: once to collect, the family corrected, once more."""
    ev = Evidence(rows)
    fn(ev)
    ev.close_family()
    return fn(ev)


def _all(v: float) -> dict:
    return {k: v for k in KEYS}


def test_grnn_clearly_first_everywhere_holds_one_rival_clearly_better_on_an_axis_does_not():
    assert _verdict(_rows({"grnn": _all(0.8)}),
                    lambda ev: claims.grnn_best_on_every_axis(ev, "lemniscate", FAM)).word == HOLDS
    v = _verdict(_rows({"grnn": _all(0.8), "annc": {"z": 0.5}}),
                 lambda ev: claims.grnn_best_on_every_axis(ev, "lemniscate", FAM))
    assert v.word == FAILS and "z~ against: vs ANNC" in v.evidence and "x~ clearly below all three" in v.evidence


def test_a_lead_too_small_for_the_draws_is_inconclusive_not_a_partial_hold():
    v = _verdict(_rows({"grnn": _all(0.8), "amrc": {"y": 0.8}}, noise=0.05),   # AMRC level with GRNN on y
                 lambda ev: claims.grnn_best_on_every_axis(ev, "lemniscate", FAM))
    assert v.word == INCONCLUSIVE and "y~ not clear: vs AMRC" in v.evidence


def test_ecpd_clearly_last_on_position_holds_and_clearly_ahead_of_one_does_not():
    ecpd_worst = _rows({"ecpd": {"pos": 1.5}})
    assert _verdict(ecpd_worst, lambda ev: claims.ecpd_worst_on_position(ev, "lemniscate", FAM)).word == HOLDS
    v = _verdict(_rows({"ecpd": {"pos": 1.5}, "amrc": {"pos": 2.0}}),
                 lambda ev: claims.ecpd_worst_on_position(ev, "lemniscate", FAM))
    assert v.word == FAILS and "vs AMRC ECPD/AMRC 0.7" in v.evidence and "20:0 draws" in v.evidence
    tie = _rows({"ecpd": {"pos": 1.0}}, noise=0.05)
    assert _verdict(tie, lambda ev: claims.ecpd_worst_on_position(ev, "lemniscate", FAM)).word == INCONCLUSIVE


def test_p_imp_is_judged_by_its_paired_interval_against_the_paper_band():
    paper = {"ecpd": {"x": 1.0, "y": 1.0, "z": 1.0, "psi_deg": 1.0},
             "grnn": {"x": 0.5, "y": 0.5, "z": 0.5, "psi_deg": 0.5}}             # 50 % on every axis
    same = _rows({"grnn": {"x": 0.55, "y": 0.45, "z": 0.6, "psi_deg": 0.4}})   # 45, 55, 40, 60 %
    assert _verdict(same, lambda ev: claims.p_imp_as_printed(ev, "lemniscate", FAM, paper)).word == HOLDS
    off = _rows({"grnn": {"x": 0.55, "y": 0.45, "z": 0.95, "psi_deg": 0.4}})    # z 5 %: 45 pp off
    v = _verdict(off, lambda ev: claims.p_imp_as_printed(ev, "lemniscate", FAM, paper))
    assert v.word == FAILS and v.evidence.startswith("outside on z~:") and "(paper 50.0)" in v.evidence


def test_a_failed_draw_or_a_violated_condition_51_changes_the_bounded_adaptation_verdict():
    rows = _rows()
    assert _verdict(rows, lambda ev: claims.adaptation_bounded(ev, "lemniscate", FAM, [True] * 4)).word == HOLDS
    v = _verdict(rows, lambda ev: claims.adaptation_bounded(ev, "lemniscate", FAM, [True, False, True, True]))
    assert v.word == INCONCLUSIVE and "not a test of it" in v.evidence
    v = _verdict(_rows(failed={"grnn": 3}), lambda ev: claims.adaptation_bounded(ev, "lemniscate", FAM, [True] * 4))
    assert v.word == FAILS and "17 of 20" in v.evidence and "3 diverged" in v.evidence
    climbing = _rows()
    for r in climbing[60:62]:        # two of GRNN's draws: the norm 20 % above the rest in the last third
        assert r["scheme"] == "GRNN"
        r["adapted_norm_growth"] = 0.2
    v = _verdict(climbing, lambda ev: claims.adaptation_bounded(ev, "lemniscate", FAM, [True] * 4))
    assert v.word == INCONCLUSIVE and "on 2 of 20 draws the norm was still growing" in v.evidence and "+20.0 %" in v.evidence


def test_robustness_needs_a_p90_clearly_below_every_rival_and_a_failed_rival_counts_as_worst():
    better = _rows({"grnn": {"pos": 0.6}})
    assert _verdict(better, lambda ev: claims.most_robust(ev, "lemniscate", FAM)).word == HOLDS
    v = _verdict(_rows({"grnn": {"pos": 0.6}, "amrc": {"pos": 0.3}}), lambda ev: claims.most_robust(ev, "lemniscate", FAM))
    assert v.word == FAILS and "GRNN - AMRC +" in v.evidence
    tie = _rows({"grnn": {"pos": 0.99}}, noise=0.05)
    assert _verdict(tie, lambda ev: claims.most_robust(ev, "lemniscate", FAM)).word == INCONCLUSIVE
    rivals_fail = _rows({"grnn": {"pos": 0.6}}, failed={"ecpd": 5})
    assert _verdict(rivals_fail, lambda ev: claims.most_robust(ev, "lemniscate", FAM)).word == HOLDS


def test_the_network_helps_when_its_pos_is_clearly_better_than_its_pd_alone():
    helps = _rows({"grnn": _all(0.5)})
    v = _verdict(helps, lambda ev: claims.network_helps(ev, "lemniscate", "GRNN", "OFF"))
    assert v.word == HOLDS and "pos~ on/off 0.5" in v.evidence and v.evidence.count("(clear)") == 4
    hurts = _rows({"grnn": _all(2.0)})
    assert _verdict(hurts, lambda ev: claims.network_helps(ev, "lemniscate", "GRNN", "OFF")).word == FAILS


def test_a_comparison_outside_the_corrected_family_is_refused():
    ev = Evidence(_rows())
    claims.ecpd_worst_on_position(ev, "lemniscate", FAM)
    assert ev.close_family() == 3
    try:
        ev.pair("lemniscate", "GRNN", "ECPD", "x")
    except KeyError as e:
        assert "not among the 3 comparisons" in str(e)
    else:
        raise AssertionError("an uncorrected comparison was answered")


def test_the_torque_claim_of_fig_6_reads_the_roll_and_pitch_torques():
    rows = _rows()
    for r in rows:      # torques: GRNN 30 % below the others on tau_x, level on tau_y
        r["tau_x"] = r["x"] * (0.7 if r["scheme"] == "GRNN" else 1.0)
        r["tau_y"] = r["y"]
    v = _verdict(rows, lambda ev: claims.grnn_smallest_torques(ev, "lemniscate", FAM))
    assert v.word == INCONCLUSIVE and "tau_phi clearly below all three" in v.evidence
    assert "tau_theta not clear" in v.evidence


def test_the_report_ranking_says_which_neighbours_are_clearly_apart():
    from types import SimpleNamespace

    from tools.study.report import neighbours_text

    rows = _rows({"grnn": {"pos": 0.5}, "annc": {"pos": 0.5}, "ecpd": {"pos": 1.0}, "amrc": {"pos": 2.0}})
    order = [SimpleNamespace(label=r.upper(), gain_set=r) for r in ("grnn", "annc", "ecpd", "amrc")]
    text = neighbours_text(rows, "lemniscate", order)
    assert text.startswith("`grnn` ~ `annc` (") and ") < `ecpd` (20:0 draws" in text and ") < `amrc` (20:0" in text


def test_a_ranking_names_each_neighbour_clear_or_not_from_paired_draws():
    """claims.ranking_text: a beats b on every one of 12 draws (clear after Holm over the two neighbours), b and c
    alternate (not clear): 'a < b ~ c', with the draws each side won."""
    from types import SimpleNamespace

    from tools.study.claims import ranking_text

    b = np.linspace(1.0, 2.0, 12)
    scores = {"a": 0.5 * b, "b": b, "c": b * np.where(np.arange(12) % 2 == 0, 1.1, 1 / 1.1)}
    rows = [{"experiment": "lemniscate", "scheme": k, "seed": i, "pos": float(v[i])}
            for k, v in scores.items() for i in range(12)]
    order = [SimpleNamespace(label=k) for k in ("a", "b", "c")]
    text = ranking_text(rows, "lemniscate", order)
    assert text.startswith("a < b (12:0 draws") and " ~ c (6:6 draws" in text, text
