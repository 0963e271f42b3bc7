"""The tuning commands (tools.study.tune_grnn, tools.study.tune), run as a user runs them."""
from __future__ import annotations

import subprocess
import sys

import numpy as np

from bridge.config import load_toml
from outer_loop.laws import Law


def run(*args):
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, timeout=300)


def test_tuner_writes_a_loadable_gain_file_with_its_provenance(tmp_path):
    out = tmp_path / "grnn_try.toml"
    p = run("tools.study.tune_grnn", "--grid", "b1=2.5", "--grid", "b3=2", "--grid", "init_rho=3",
            "--seeds", "1", "--workers", "1", "--out", str(out))
    assert p.returncode == 0, p.stderr
    values = load_toml(out)
    assert values["name"] == "grnn_try" and values["b1"] == [2.5] * 4 and values["b3"] == 2.0
    assert "tools.study.tune_grnn --grid b1=2.5" in values["source"]
    assert "network off" in values["source"]
    Law(out, np.random.default_rng(0))  # valid


def test_generic_tuner_applies_its_robustness_rule_and_records_it(tmp_path):
    out = tmp_path / "annc_try.toml"
    p = run("tools.study.tune", "--base", "annc_paper", "--grid", "k_v=1.257,8", "--seeds", "1",
            "--experiments", "hover", "--workers", "1", "--out", str(out))
    assert p.returncode == 0, p.stderr
    values = load_toml(out)
    # k_v = 8 is unstable by the linear analysis (and in simulation): never chosen
    assert values["k_v"] == 1.257 and values["name"] == "annc_try"
    assert "delay margin >= 35 ms" in values["source"] and "tools.study.tune --base annc_paper" in values["source"]
    lines = [line for line in p.stdout.splitlines() if line.strip().startswith("8 ")]
    assert lines and "inf" in lines[0]
    Law(out, np.random.default_rng(0))
