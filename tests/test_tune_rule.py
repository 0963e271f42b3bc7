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


def test_the_command_in_a_tuned_files_source_writes_the_same_file_again(tmp_path):
    """End to end on a small rule (one training draw, one experiment, a budget of 4): the file tools.tune_rule
    writes names the command that made it, and that command makes it again, byte for byte."""
    import re
    import shlex
    import subprocess
    import sys

    from tests.sitl_harness import ROOT

    rule = (ROOT / "tools" / "tuning.toml").read_text()
    rule = re.sub(r"^draws = .*$", "draws = 1", rule, flags=re.M)
    rule = re.sub(r'^experiments = .*$', 'experiments = ["lemniscate"]', rule, flags=re.M)
    (tmp_path / "small.toml").write_text(rule)

    def run(args):
        p = subprocess.run([sys.executable, "-m", "tools.tune_rule", *args], cwd=ROOT, capture_output=True,
                           text=True, timeout=300)
        assert p.returncode == 0, p.stderr
        return p.stdout

    run(["--rule", str(tmp_path / "small.toml"), "--schemes", "ecpd", "--budget", "4", "--cache", "",
         "--workers", "1", "--out-dir", str(tmp_path / "a")])
    first = (tmp_path / "a" / "ecpd_rule.toml").read_text()
    command = re.search(r"Found by `python -m tools\.tune_rule ([^`]*)`", first).group(1)
    again = [str(tmp_path / "b") if a == str(tmp_path / "a") else a for a in shlex.split(command)]
    run(again)
    assert (tmp_path / "b" / "ecpd_rule.toml").read_text() == first.replace(str(tmp_path / "a"), str(tmp_path / "b"))


def test_every_shipped_rule_set_is_the_candidate_its_source_names():
    """outer_loop/gains/*_rule.toml: the values are candidate N of the rule's sequence for that scheme and
    budget, as the source says (flying the whole rule again is `pytest -m slow`)."""
    import re

    from outer_loop.laws import GAINS_DIR

    rule = load_rule()
    shipped = sorted(GAINS_DIR.glob("*_rule.toml"))
    assert {p.stem for p in shipped} == {f"{s}_rule" for s in LAWS}
    for path in shipped:
        values = load_toml(path)
        m = re.search(r"candidate (\d+) of tools\.tune_rule\.candidates\(rule, '(\w+)', (\d+)\)", values["source"])
        index, scheme, budget = int(m.group(1)), m.group(2), int(m.group(3))
        expected = candidates(rule, scheme, budget)[index]
        assert {k: v for k, v in values.items() if k not in ("name", "source")} == \
            {k: v for k, v in expected.items() if k not in ("name", "source")}, path
