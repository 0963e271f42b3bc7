"""The mocap-only lab's autopilot parameters as data (bridge/lab/ardupilot_runbook.toml, px4_runbook.toml).

One table serves three readers, so the run-book cannot drift from what is checked
and flown: vision-forwarder compares the vehicle's parameters with it at start
(`check`), the tests marked `ardupilot` and `px4` fly the SITL binaries with its
values (`parm_text`, ArduPilot's defaults-file format; tools.flights.px4_flight sets
PX4's over MAVLink), and docs/HARDWARE.md shows each (`markdown`, between its
markers, rewritten by `python -m bridge.lab.runbook [--runbook FILE] --update DOC`).
"""
from __future__ import annotations

import argparse
import math
import re
import sys
from dataclasses import dataclass
from pathlib import Path

from bridge.config import ConfigError, load_toml

RUNBOOK = Path(__file__).with_name("ardupilot_runbook.toml")
PX4_RUNBOOK = Path(__file__).with_name("px4_runbook.toml")
_NAME = re.compile(r"^[A-Z][A-Z0-9_]{0,15}$")   # ArduPilot's and PX4's parameter names: 16 characters at most
BEGIN, END = "<!-- runbook-table:begin -->", "<!-- runbook-table:end -->"


@dataclass(frozen=True)
class Param:
    name: str
    value: float
    why: str
    accept: tuple[float, ...] = ()
    range: tuple[float, float] | None = None

    def accepts(self, v: float) -> bool:
        if not math.isfinite(v):
            return False
        if self.range is not None:
            return self.range[0] <= v <= self.range[1]
        return any(math.isclose(v, a, abs_tol=1e-6) for a in self.accept)

    def wanted(self) -> str:
        if self.range is not None:
            return f"{self.range[0]:g} to {self.range[1]:g}"
        return " or ".join(f"{a:g}" for a in self.accept)


def load_runbook(path: str | Path = RUNBOOK) -> list[Param]:
    raw = load_toml(path)
    if set(raw) != {"param"} or not isinstance(raw["param"], list):
        raise ConfigError(f"{path}: expected only [[param]] entries")
    out, seen = [], set()
    for i, entry in enumerate(raw["param"]):
        where = f"{path}: param[{i}]"
        if not isinstance(entry, dict) or not {"name", "value", "why"} <= set(entry) \
                or not set(entry) <= {"name", "value", "why", "accept", "range"}:
            raise ConfigError(f"{where}: needs name, value, why and one of accept / range, nothing else")
        name, value, why = entry["name"], entry["value"], entry["why"]
        if not isinstance(name, str) or not _NAME.match(name) or name in seen:
            raise ConfigError(f"{where}: name {name!r} is not a new parameter name (A-Z, 0-9, _; 16 at most)")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"{where} ({name}): value must be a finite number")
        if ("accept" in entry) == ("range" in entry):
            raise ConfigError(f"{where} ({name}): give exactly one of accept, range")
        if "accept" in entry:
            acc = entry["accept"]
            if not isinstance(acc, list) or not acc or not all(isinstance(a, (int, float)) for a in acc):
                raise ConfigError(f"{where} ({name}): accept must be a non-empty list of numbers")
            p = Param(name, float(value), str(why), accept=tuple(float(a) for a in acc))
        else:
            r = entry["range"]
            numbers = isinstance(r, list) and len(r) == 2 and all(isinstance(a, (int, float)) for a in r)
            if not (numbers and r[0] <= r[1]):
                raise ConfigError(f"{where} ({name}): range must be [lo, hi] with lo <= hi")
            p = Param(name, float(value), str(why), range=(float(r[0]), float(r[1])))
        if not p.accepts(p.value):
            raise ConfigError(f"{where} ({name}): value {value:g} is not accepted by its own check")
        seen.add(name)
        out.append(p)
    return out


def check(read: dict[str, float | None], params: list[Param] | None = None) -> list[str]:
    """One warning per run-book parameter the vehicle did not report or reports with a value not accepted."""
    out = []
    for p in params if params is not None else load_runbook():
        v = read.get(p.name)
        if v is None:
            out.append(f"{p.name}: not reported by the autopilot (wanted {p.wanted()}: {p.why})")
        elif not p.accepts(v):
            out.append(f"{p.name} = {v:g}, wanted {p.wanted()} ({p.why})")
    return out


def parm_text(params: list[Param] | None = None) -> str:
    """The table as an ArduPilot parameter file (NAME VALUE per line), e.g. for SITL's --defaults."""
    return "".join(f"{p.name} {p.value:g}\n" for p in (params if params is not None else load_runbook()))


def markdown(params: list[Param] | None = None) -> str:
    rows = ["| parameter | value | accepted | why |", "|---|---|---|---|"]
    for p in params if params is not None else load_runbook():
        rows.append(f"| {p.name} | {p.value:g} | {p.wanted()} | {p.why} |")
    return "\n".join(rows) + "\n"


def markers(runbook: Path = RUNBOOK) -> tuple[str, str]:
    """The comments a document's copy of this run-book's table sits between."""
    if Path(runbook).resolve() == RUNBOOK.resolve():
        return BEGIN, END
    stem = Path(runbook).stem.replace("_", "-")
    return f"<!-- {stem}-table:begin -->", f"<!-- {stem}-table:end -->"


def update_doc(path: Path, runbook: Path = RUNBOOK) -> bool:
    """Rewrite the run-book's table between its markers; True if the file changed."""
    begin, end = markers(runbook)
    text = path.read_text(encoding="utf-8")
    if begin not in text or end not in text:
        raise ConfigError(f"{path}: no {begin} ... {end} block to rewrite")
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    new = f"{head}{begin}\n{markdown(load_runbook(runbook))}{end}{tail}"
    if new != text:
        path.write_text(new, encoding="utf-8")
    return new != text


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bridge.lab.runbook", description=__doc__.splitlines()[0])
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--markdown", action="store_true", help="print the table")
    g.add_argument("--parm", action="store_true", help="print it as an ArduPilot parameter file")
    g.add_argument("--update", type=Path, metavar="FILE", help="rewrite the table block in FILE")
    ap.add_argument("--runbook", type=Path, default=RUNBOOK, help=f"the table (default {RUNBOOK.name}; PX4's: "
                    f"{PX4_RUNBOOK.name})")
    args = ap.parse_args(argv)
    if args.update:
        print(f"{args.update}: {'updated' if update_doc(args.update, args.runbook) else 'unchanged'}")
    else:
        params = load_runbook(args.runbook)
        sys.stdout.write(markdown(params) if args.markdown else parm_text(params))
    return 0


if __name__ == "__main__":
    sys.exit(main())
