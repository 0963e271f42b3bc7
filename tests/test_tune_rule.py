"""The one tuning rule (tools.study.tune_rule): the same budget and box semantics for every scheme, the training
split only, feasibility by delay margin then flights, and a cache a stopped run resumes from."""
from __future__ import annotations

import copy
import itertools
import json
import math

import numpy as np

from tools.study.tune_rule import REFINE_STEP, _Compass, candidates, evaluate, gains_at, load_rule, space_of, tune
from bridge.config import load_toml
from outer_loop.laws import LAWS, gains_path


def test_every_scheme_gets_its_base_then_the_same_number_of_candidates_inside_its_box():
    rule = load_rule()
    for scheme in LAWS:
        base = load_toml(gains_path(rule[scheme]["base"]))
        cands = candidates(rule, scheme, 16)
        assert len(cands) == 17 and cands[0] == base
        assert cands[1:] == candidates(rule, scheme, 16)[1:]            # seeded
        space = space_of(rule, scheme, base)
        searched: dict[str, set] = {}
        for key, idx, _, _ in space:
            searched.setdefault(key, set()).update(idx or range(len(np.atleast_1d(base[key]))))
        for c in cands[1:]:
            for key, idx, low, high in space:
                v = np.atleast_1d(c[key])[list(idx) if idx else slice(None)]
                assert np.all((low <= v) & (v <= high)) and np.ptp(v) == 0.0   # components move together
            for key, value in base.items():   # what no box names stays the base's
                if key not in searched:
                    assert c[key] == value, key
                elif isinstance(value, list):
                    assert [c[key][i] for i in range(len(value)) if i not in searched[key]] == \
                        [value[i] for i in range(len(value)) if i not in searched[key]]


def _small(rule, **head):
    r = copy.deepcopy(rule)
    r["rule"] |= {"draws": 1, "experiments": ["lemniscate"]} | head
    return r


def test_a_run_resumes_from_its_cache_and_only_feasible_candidates_have_an_objective(tmp_path):
    rule, cache = _small(load_rule()), tmp_path / "cache.jsonl"
    first = tune(rule, ["ecpd"], 2, cache, workers=1, progress=lambda m: None, refine=0)["ecpd"]
    assert len(first) == 3 and len(cache.read_text().splitlines()) == 3
    for e in first:
        assert e["feasible"] == math.isfinite(e["objective"])
        assert e["feasible"] or e["why"]
    said = []
    again = tune(rule, ["ecpd"], 2, cache, workers=1, progress=said.append, refine=0)["ecpd"]
    assert "0 to evaluate" in said[0]
    assert [e["objective"] for e in again] == [e["objective"] for e in first]
    rows = [json.loads(line) for line in cache.read_text().splitlines()]
    assert {r["scheme"] for r in rows} == {"ecpd"}


def test_the_delay_margin_floor_keeps_a_candidate_off_the_ensemble(tmp_path):
    rule = _small(load_rule(), min_delay_margin_ms=1e5)
    (base,) = tune(rule, ["ecpd"], 0, None, workers=1, progress=lambda m: None)["ecpd"]
    assert not base["feasible"] and base["why"] == "delay margin" and base["flights"] == 0


def test_a_set_stable_on_the_base_plant_but_not_at_the_ensembles_worst_corner_is_not_flown():
    # ECPD with k_p,z = 40: 37.7 ms of margin on the base lab, unstable with the slowest rotors at 40 ms latency
    # (the previous rule's winner, which held a bounded limit cycle on one test draw)
    rule = _small(load_rule())
    values = load_toml(gains_path("ecpd_paper")) | {"k_p": [8.27, 8.27, 40.0, 3.0], "k_d": [2.77, 2.77, 5.54, 1.5]}
    e = evaluate(("ecpd", values, rule["rule"], "qball2"))
    assert e["delay_margin_s"] * 1e3 >= rule["rule"]["min_delay_margin_ms"]
    assert e["corner_margin_s"] * 1e3 < rule["rule"]["corner_min_delay_margin_ms"]
    assert not e["feasible"] and e["why"] == "corner delay margin" and e["flights"] == 0



def test_every_shipped_rule_set_is_the_point_its_source_names():
    """outer_loop/gains/*_rule.toml: the values are the gains at the point of the scheme's box the source
    names (flying the whole rule again is `pytest -m slow`)."""
    import ast
    import re

    from outer_loop.laws import GAINS_DIR

    rule = load_rule()
    shipped = sorted(GAINS_DIR.glob("*_rule.toml"))
    assert {p.stem for p in shipped} == {f"{s}_rule" for s in rule if s != "rule"}   # every law's, and grnn_51
    for path in shipped:
        values = load_toml(path)
        m = re.search(r"the point u = (\[[^]]*\]) of its box \(tools\.study\.tune_rule\.gains_at\(rule, '(\w+)', u\)\)",
                      values["source"])
        assert m, values["source"]
        expected = gains_at(rule, m.group(2), ast.literal_eval(m.group(1)))
        assert {k: v for k, v in values.items() if k not in ("name", "source")} == \
            {k: v for k, v in expected.items() if k not in ("name", "source")}, path


def test_the_compass_search_spends_exactly_its_budget_and_walks_downhill():
    """On a bowl from a corner of the box: every poll point is new and inside the box, the budget is spent to
    the evaluation, the current point is the best seen, and it ends near the bottom."""
    c = np.array([0.3, 0.7, 0.55])
    f = lambda u: float(np.sum((u - c) ** 2))   # noqa: E731
    start = np.array([1.0, 0.0, 1.0])
    search = _Compass(start, f(start), 120)
    spent, seen = 0, [f(start)]
    while points := search.poll():
        assert all(np.all((0 <= p) & (p <= 1)) for p in points)
        spent += len(points)
        seen += [f(p) for p in points]
        search.take(points, seen[-len(points):])
        assert search.best == min(seen) == f(search.u)
    assert spent == 120 and len({tuple(p) for p in search.path}) == 120
    assert np.abs(search.u - c).max() < 0.01, search.u   # from 0.7 off


def test_the_second_stage_refines_the_best_feasible_candidate_and_resumes_from_the_cache(tmp_path):
    # the mechanics on ECPD, the cheapest law to fly, with the corner floor off so that its first four Sobol
    # points hold a feasible one to refine
    rule, cache = _small(load_rule(), corner_min_delay_margin_ms=0.0), tmp_path / "cache.jsonl"
    first = tune(rule, ["ecpd"], 4, cache, workers=1, progress=lambda m: None, refine=3, starts=1)["ecpd"]
    sampled = [e for e in first[1:5] if e["feasible"]]
    assert sampled, "no feasible Sobol candidate on the small rule: nothing to refine"
    assert len(first) == 8
    start = np.array(min(sampled, key=lambda e: e["objective"])["u"])
    for e in first[5:]:   # the first poll: one axis moved by the first step
        moved = np.abs(np.array(e["u"]) - start)
        assert np.count_nonzero(moved) == 1 and moved.max() <= REFINE_STEP + 1e-12
        assert e["values"] == gains_at(rule, "ecpd", e["u"])
    said = []
    again = tune(rule, ["ecpd"], 4, cache, workers=1, progress=said.append, refine=3, starts=1)["ecpd"]
    assert "0 to evaluate" in said[0] and not any("evaluated" in m for m in said)
    assert [e["u"] for e in again] == [e["u"] for e in first]


def test_each_start_gets_its_own_compass_search_and_the_same_budget(monkeypatch):
    """The second stage's searches on an injected objective (no flights): one from each of the best feasible
    Sobol points, `refine` evaluations each, each first poll one step from its own start."""
    import tools.study.tune_rule as tr

    def fake(job):   # smallest at k_p,xy = 5, k_p,z = 20; infeasible above k_d,xy = 6
        scheme, values, head, _ = job
        obj = math.log(values["k_p"][0] / 5.0) ** 2 + math.log(values["k_p"][2] / 20.0) ** 2
        ok = values["k_d"][0] <= 6.0
        return {"scheme": scheme, "key": tr._key(scheme, values, head), "values": values, "delay_margin_s": 0.1,
                "feasible": ok, "why": "" if ok else "fake", "objective": obj if ok else math.inf, "flights": 0}
    monkeypatch.setattr(tr, "evaluate", fake)
    rule = load_rule()
    out = tune(rule, ["ecpd"], 8, None, workers=1, progress=lambda m: None, refine=5, starts=2)["ecpd"]
    assert len(out) == 1 + 8 + 2 * 5
    sampled = sorted((e for e in out[1:9] if e["feasible"]), key=lambda e: e["objective"])
    for start, polled in ((sampled[0], out[9:14]), (sampled[1], out[14:19])):   # the first round: 5 points each
        for e in polled:
            moved = np.abs(np.array(e["u"]) - np.array(start["u"]))
            assert np.count_nonzero(moved) == 1 and moved.max() <= REFINE_STEP + 1e-12
    assert min(e["objective"] for e in out[9:]) < sampled[0]["objective"]   # the searches found better


def test_a_section_that_requires_condition_51_refuses_a_set_that_violates_it_before_flying():
    """[grnn_51] (Proposition 1's test): (51) is feasibility; its box lies inside (51) everywhere."""
    from outer_loop.laws.grnn import condition_51

    rule = load_rule()
    head = rule["rule"] | {"requires": rule["grnn_51"]["requires"]}
    base = load_toml(gains_path(rule["grnn_51"]["base"]))
    assert not all(condition_51(base))
    e = evaluate(("grnn_51", base, head, "qball2"))
    assert not e["feasible"] and e["why"] == "(51) violated" and e["flights"] == 0
    corners = [np.array(c, dtype=float) for c in itertools.product((0.0, 1.0), repeat=len(rule["grnn_51"]["space"]))]
    assert all(all(condition_51(gains_at(rule, "grnn_51", u))) for u in corners)


def test_the_rules_budgets_are_per_dimension_of_each_box(monkeypatch):
    """tuning.toml's budget_per_dimension and refine_per_dimension: a 4-gain box gets 4 x each, a 7-gain box 7 x,
    and a run with no budget given spends exactly that per scheme (an injected objective: no flights)."""
    import tools.study.tune_rule as tr

    rule = load_rule()
    per_b, per_r = rule["rule"]["budget_per_dimension"], rule["rule"]["refine_per_dimension"]
    assert tr.budgets(rule, "ecpd") == (4 * per_b, 4 * per_r) and tr.budgets(rule, "amrc") == (7 * per_b, 7 * per_r)

    def fake(job):
        scheme, values, head, _ = job
        return {"scheme": scheme, "key": tr._key(scheme, values, head), "values": values, "delay_margin_s": 0.1,
                "feasible": True, "why": "", "objective": math.log(values["k_p"][0] / 5.0) ** 2, "flights": 0}
    monkeypatch.setattr(tr, "evaluate", fake)
    small = copy.deepcopy(rule)
    small["rule"] |= {"budget_per_dimension": 2, "refine_per_dimension": 1}
    out = tune(small, ["ecpd", "pid"], None, None, workers=1, progress=lambda m: None, starts=1)
    assert len(out["ecpd"]) == 1 + 2 * 4 + 1 * 4 and len(out["pid"]) == 1 + 2 * 6 + 1 * 6
