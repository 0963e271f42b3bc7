"""Byte-compile a virtual environment and the project's own packages on every core, except what nothing imports.

    python -m tools.compile_venv [VENV] [--no-project]      (default: the running interpreter's prefix)

Why at all: where PYTHONDONTWRITEBYTECODE is set (as on the CI machine) Python never writes a .pyc, so
every process the suite starts (several hundred) would compile scipy, numba and pymavlink from source on
import. pip compiles one file at a time; compileall's workers use every core.

Why not everything: pymavlink ships every dialect pre-generated, 36 MB of source next to the two
`ardupilotmega` modules (v1, v2) the programs, MAVProxy and MAVSDK's tests import, and the v1 `all`
that mavutil imports unconditionally (for PyInstaller; 0.4 s per process from source); the packages' own test
suites and pip's and setuptools' sources are never imported by a run. Together they are about half of the
venv's Python source. A module left out still imports: it is compiled in memory when imported.

The project's packages (sitl, outer_loop, bridge, tools and the tests' helpers) are installed editable, so
they live in the checkout, not the venv: compiled here too (0.1 s of every process's start-up). Python reads
a .pyc only while it matches its source's size and mtime, so an edit after this costs speed, never
correctness. The test modules themselves are pytest's to compile (its assertion rewriting).
"""
from __future__ import annotations

import argparse
import compileall
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PROJECT_PACKAGES = ("sitl", "outer_loop", "bridge", "tools", "tests")

# Searched in each file's full path (compileall's rx).
SKIPPED = re.compile(
    r"/pymavlink/dialects/v10/(?!(ardupilotmega|common|minimal|all|__init__)\.py$)"
    r"|/pymavlink/dialects/v20/(?!(ardupilotmega|common|minimal|__init__)\.py$)"
    r"|/site-packages/[^/]+/(.+/)?tests/"
    r"|/site-packages/(pip|setuptools)/")
TEST_MODULES = re.compile(r"/tests/test_[^/]*\.py$")   # pytest rewrites and compiles these itself


def compile_venv(venv: Path, workers: int = 0, project: bool = True) -> bool:
    """compileall over the venv's lib directory (and the project's packages), quietly; False if a file failed
    to compile."""
    ok = bool(compileall.compile_dir(venv / "lib", quiet=1, workers=workers, rx=SKIPPED))
    for package in PROJECT_PACKAGES if project else ():
        ok &= bool(compileall.compile_dir(ROOT / package, quiet=1, workers=workers, rx=TEST_MODULES))
    return ok


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("venv", nargs="?", default=sys.prefix)
    ap.add_argument("--no-project", action="store_true", help="the venv only, not the project's packages")
    args = ap.parse_args(argv)
    venv = Path(args.venv)
    if not (venv / "lib").is_dir():
        print(f"compile_venv: {venv} has no lib directory: not a virtual environment", file=sys.stderr)
        return 2
    return 0 if compile_venv(venv, project=not args.no_project) else 1


if __name__ == "__main__":
    sys.exit(main())
