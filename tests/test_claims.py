"""tools.study.claims: each verdict from a summary built by hand, where the right answer is known."""
from __future__ import annotations

from tools.study import claims
from tools.study.claims import FAILS, HOLDS, PARTLY, Family

FAM = Family("f", {r: r.upper() for r in claims.ROLES})
KEYS = ("x", "y", "z", "psi_deg", "pos", "F", "tau_x", "tau_y", "tau_z")


def _summary(errors: dict, half: float = 0.001, failed: dict | None = None, p90: dict | None = None):
    """errors: role -> {key: mean} (missing keys 1.0); every cell over 20 draws."""
    out = {}
    for role in claims.ROLES:
        cell = {k: (errors.get(role, {}).get(k, 1.0), half, 20) for k in KEYS}
        f = (failed or {}).get(role, 0)
        cell |= {"failed": f, "diverged": f, "pose_lost": 0, "takeoff_failed": 0, "lost_track": 0,
                 "pos_p90": (p90 or {}).get(role, cell["pos"][0])}
        out[("lemniscate", role.upper())] = cell
    return out


def test_grnn_first_everywhere_holds_and_a_runner_up_on_one_axis_makes_it_partial():
    clean = _summary({"grnn": {k: 0.1 for k in KEYS}})
    assert claims.grnn_best_on_every_axis(clean, "lemniscate", FAM).word == HOLDS
    z_lost = _summary({"grnn": {k: 0.1 for k in KEYS}, "annc": {"z": 0.05}})
    v = claims.grnn_best_on_every_axis(z_lost, "lemniscate", FAM)
    assert v.word == PARTLY and "on x~, y~, psi~" in v.evidence and "z~ ANNC 0.0500" in v.evidence
    overlap = _summary({"grnn": {k: 0.1 for k in KEYS}, "amrc": {k: 0.1005 for k in KEYS}})
    assert claims.grnn_best_on_every_axis(overlap, "lemniscate", FAM).word == PARTLY
    nowhere = _summary({r: {k: 0.1 for k in KEYS} for r in ("ecpd", "amrc", "annc")})
    assert claims.grnn_best_on_every_axis(nowhere, "lemniscate", FAM).word == FAILS


def test_ecpd_last_on_position():
    assert claims.ecpd_worst_on_position(_summary({"ecpd": {"pos": 2.0}}), "lemniscate", FAM).word == HOLDS
    v = claims.ecpd_worst_on_position(_summary({"ecpd": {"pos": 0.5}}), "lemniscate", FAM)
    assert v.word == FAILS and v.evidence.startswith("ECPD 0.5000")


def test_p_imp_is_compared_with_the_paper_axis_by_axis():
    paper = {"ecpd": {"x": 1.0, "y": 1.0, "z": 1.0, "psi_deg": 1.0},
             "grnn": {"x": 0.5, "y": 0.5, "z": 0.5, "psi_deg": 0.5}}         # 50 % on every axis
    same = _summary({"grnn": {"x": 0.55, "y": 0.45, "z": 0.6, "psi_deg": 0.4}})   # 45, 55, 40, 60 %
    assert claims.p_imp_as_printed(same, "lemniscate", FAM, paper).word == HOLDS
    off = _summary({"grnn": {"x": 0.55, "y": 0.45, "z": 0.95, "psi_deg": 0.4}})    # z 5 %: 45 pp off
    v = claims.p_imp_as_printed(off, "lemniscate", FAM, paper)
    assert v.word == PARTLY and "on x~, y~, psi~:" in v.evidence and "z~ 5.0 % (paper 50.0)" in v.evidence


def test_a_failed_draw_or_a_violated_condition_51_changes_the_bounded_adaptation_verdict():
    s = _summary({})
    assert claims.adaptation_bounded(s, "lemniscate", FAM, [True] * 4).word == HOLDS
    assert claims.adaptation_bounded(s, "lemniscate", FAM, [True, False, True, True]).word == PARTLY
    v = claims.adaptation_bounded(_summary({}, failed={"grnn": 3}), "lemniscate", FAM, [True] * 4)
    assert v.word == FAILS and "17 of 20" in v.evidence


def test_robustness_is_the_lowest_p90_and_the_ablation_needs_the_network_to_help():
    s = _summary({}, p90={"ecpd": 0.3, "amrc": 0.2, "annc": 0.25, "grnn": 0.1})
    assert claims.most_robust(s, "lemniscate", FAM).word == HOLDS
    s = _summary({}, p90={"ecpd": 0.3, "amrc": 0.05, "annc": 0.25, "grnn": 0.1})
    assert claims.most_robust(s, "lemniscate", FAM).word == FAILS
    helps = _summary({"grnn": {k: 0.5 for k in KEYS}})          # GRNN (on) 0.5 against ECPD's slot (off) 1.0
    v = claims.network_helps(helps, "lemniscate", "GRNN", "ECPD")
    assert v.word == HOLDS and "pos~ +50.0 %" in v.evidence
    hurts = _summary({"grnn": {k: 2.0 for k in KEYS}})
    assert claims.network_helps(hurts, "lemniscate", "GRNN", "ECPD").word == FAILS
