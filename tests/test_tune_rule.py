"""The one tuning rule (tools.tune_rule): the same budget and box semantics for every scheme, the training
split only, feasibility by delay margin then flights, and a cache a stopped run resumes from."""
from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest

from tools.tune_rule import candidates, load_rule, space_of, tune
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
    first = tune(rule, ["ecpd"], 2, cache, workers=1, progress=lambda m: None)["ecpd"]
    assert len(first) == 3 and len(cache.read_text().splitlines()) == 3
    for e in first:
        assert e["feasible"] == math.isfinite(e["objective"])
        assert e["feasible"] or e["why"]
    said = []
    again = tune(rule, ["ecpd"], 2, cache, workers=1, progress=said.append)["ecpd"]
    assert "0 to evaluate" in said[0]
    assert [e["objective"] for e in again] == [e["objective"] for e in first]
    rows = [json.loads(line) for line in cache.read_text().splitlines()]
    assert {r["scheme"] for r in rows} == {"ecpd"}


def test_the_delay_margin_floor_keeps_a_candidate_off_the_ensemble(tmp_path):
    rule = _small(load_rule(), min_delay_margin_ms=1e5)
    (base,) = tune(rule, ["ecpd"], 0, None, workers=1, progress=lambda m: None)["ecpd"]
    assert not base["feasible"] and base["why"] == "delay margin" and base["flights"] == 0
