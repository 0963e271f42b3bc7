"""The README's examples work as written: every command line of its shell blocks that calls one of the
project's programs parses with that program's own parser (a wrong flag or value fails here, as it would for a
user: exit 2), its Python block runs and prints what it says, and a tool whose extra is missing names it."""
from __future__ import annotations

import argparse
import re
import shlex
import subprocess
import sys
import tomllib

import pytest

from tests.sitl_harness import ROOT

README = (ROOT / "README.md").read_text()
SCRIPTS = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]


def _blocks(lang: str) -> list[str]:
    return re.findall(rf"^```{lang}\n(.*?)^```", README, re.M | re.S)


def _program_lines() -> list[list[str]]:
    """Each call of a project program in the shell blocks (after `&&` too), as argv with the program first."""
    calls = []
    for block in _blocks(""):
        for line in block.splitlines():
            for part in re.split(r"&&|;", line.split(" #")[0]):
                words = shlex.split(part.strip().rstrip("&").strip())
                if words and words[0].startswith(".venv/bin/") and words[0][len(".venv/bin/"):] in SCRIPTS:
                    calls.append([words[0][len(".venv/bin/"):], *words[1:]])
    return calls


class _Parsed(Exception):
    pass


def test_the_readme_calls_the_main_programs():
    names = {c[0] for c in _program_lines()}
    assert {"live-experiment", "sitl", "outer-loop"} <= names


@pytest.mark.parametrize("argv", _program_lines(), ids=lambda a: " ".join(a)[:60])
def test_every_readme_command_line_parses(argv, monkeypatch):
    module, _, func = SCRIPTS[argv[0]].partition(":")
    real_parse = argparse.ArgumentParser.parse_args

    def parse_then_stop(self, args=None, namespace=None):
        real_parse(self, args, namespace)   # a bad flag or value exits 2 here, as for a user
        raise _Parsed

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", parse_then_stop)
    monkeypatch.setattr(sys, "argv", argv)
    main = getattr(__import__(module, fromlist=[func]), func)
    with pytest.raises(_Parsed):
        main(argv[1:])


def test_the_readme_python_example_flies_and_prints_its_status():
    (code,) = _blocks("python")
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    status, scores = p.stdout.strip().split(" ", 1)
    assert status == "flown"
    assert re.search(r"'pos': 0\.0[0-9]+", scores), scores


def test_a_tool_without_its_extra_says_which_to_install(monkeypatch, capsys):
    import importlib.util

    from tools import entry

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "tqdm" else real(name, *a))
    monkeypatch.setattr(sys, "argv", ["experiment"])
    assert entry.experiment() == 2
    err = capsys.readouterr().err
    assert "[tools] extra" in err and "tqdm" in err and "pip install" in err
