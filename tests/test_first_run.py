"""The README's first command on a machine whose numba cache is empty: it prints its table the first time.
Slow (every kernel compiles: a minute or two of two cores, beside a 55 s flight): run by hand,
`pytest -m slow tests/test_first_run.py`."""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import pytest

from tests.sitl_harness import ROOT


@pytest.mark.slow
def test_the_readme_first_command_prints_its_table_from_an_empty_numba_cache(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba-cache"))
    p = subprocess.run([sys.executable, "-m", "tools.flights.live_experiment", "--scheme", "grnn", "--trajectory",
                        "lemniscate", "--out", str(tmp_path / "live")], cwd=ROOT, env=env, capture_output=True,
                       text=True, timeout=900)
    assert p.returncode == 0, p.stdout + p.stderr
    rows = dict(re.findall(r"^(x~|y~|z~|psi~|pos~) \[\w+\]\s+\S+\s+\S+\s+(\S+)$", p.stdout, re.M))
    assert set(rows) == {"x~", "y~", "z~", "psi~", "pos~"}, p.stdout
    assert all(0.9 < float(v) < 1.1 for v in rows.values()), rows   # live/batch
    assert any((tmp_path / "numba-cache").rglob("*.nbi"))   # it really compiled into the empty cache
    for report in ("sitl-grnn-lemniscate.json", "outer-grnn-lemniscate.json"):   # and never inside a loop
        timing = json.loads((tmp_path / "live" / report).read_text())["timing"]
        assert timing["compiled_in_loop"] == [], (report, timing)
