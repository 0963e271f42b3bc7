"""numba's cache never serves a kernel compiled from other sources (bridge.kernel).

A caller carries its callees compiled into it, and numba checks a cached kernel
against its own file only: without the digest-named folder, editing a callee's
file left its callers flying the old callee. Here a copy of the packages is
edited between two processes that call a caller in another file than its callee.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys

from bridge.kernel import PACKAGES
from tests.sitl_harness import ROOT

# tracking_errors (outer_loop.laws.common) wraps the yaw error with bridge.frames.wrap_angle
CALL = ("import numpy as np; from outer_loop.laws.common import tracking_errors; e, d = np.zeros(4), np.zeros(4); "
        "tracking_errors(np.array([0, 0, 0, 4.0, 0, 0, 0, 0]), np.zeros(12), e, d); print(repr(float(e[3])))")


def _yaw_error(tree, cache) -> float:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), PYTHONPATH=str(tree))
    p = subprocess.run([sys.executable, "-c", CALL], cwd=tree, env=env, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    return float(p.stdout)


def test_an_edited_callee_is_compiled_again_into_its_callers(tmp_path):
    tree, cache = tmp_path / "tree", tmp_path / "cache"
    for package in PACKAGES:
        shutil.copytree(ROOT / package, tree / package, ignore=shutil.ignore_patterns("__pycache__"))
    before = _yaw_error(tree, cache)
    assert abs(before - (4.0 - 2.0 * 3.141592653589793)) < 1e-12
    frames = tree / "bridge" / "frames.py"
    text = frames.read_text()
    assert "    return s - math.pi\n" in text
    frames.write_text(text.replace("    return s - math.pi\n", "    return s - math.pi + 1.0\n"))
    assert _yaw_error(tree, cache) == before + 1.0   # the caller's own file did not change
    assert len([p for p in cache.iterdir() if p.name.startswith("qball-sitl-")]) == 2
