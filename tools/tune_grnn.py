"""Find a stable GRNN gain set by a reproducible grid search; write it as a gain file.

Procedure (the defaults reproduce outer_loop/gains/grnn_stable.toml):
1. Start from a base gain file (the paper's (66)) and keep every gain that is
   not on the grid. By default the adaptation rate b3, the initial width
   rho_hat(0) and the soft-saturation gain b1 vary. b1 also sets the law's
   PD-equivalent part (near r = 0 the law is ECPD with K_d = b1 b2 and
   K_p = b1 b2 alpha; the printed set makes it exactly ECPD's (68)), so the
   tuner also flies the winner with the network off (Phi_hat = 0,
   b3 = b4 = b5 = 0) and
   reports both: the difference is what the network itself contributes.
2. Fly every candidate on both experiments under the scenario for each seed.
   A candidate is feasible if no flight diverges, and none diverges either
   with b3 multiplied by `margin` (an adaptation-gain margin).
3. Objective: the mean over experiments and seeds of the mean x/y/z RMS over
   10-35 s. The feasible candidate with the lowest objective wins.

    python -m tools.tune_grnn --scenario lab --seeds 3 --out outer_loop/gains/grnn_stable.toml
"""
from __future__ import annotations

import argparse
import itertools
import math
import shlex
import sys
import tempfile
from pathlib import Path

import numpy as np
from tqdm import tqdm

from bridge.config import load_toml
from outer_loop.laws import gains_path
from outer_loop.references import by_name
from sitl.scenario import load_scenario
from sitl.vehicle_profile import load_profile
from tools.batch_flight import FlightSetup, fly
from tools.metrics import position_rms, tracking_rms

DEFAULT_GRID = {"b1": [1.5, 2.0, 2.5], "b3": [0.5, 1.0, 2.0], "init_rho": [1.0, 3.0]}
KEY_ORDER = ("law", "name", "source", "k_u", "alpha", "k_r", "b1", "b2", "b3", "b4", "b5",
             "neurons", "init_weight_range", "init_centre_range", "init_rho", "rho_floor")


def dump_gains(values: dict) -> str:
    """A GRNN gain file's text (flat keys: strings, numbers, lists of numbers)."""
    lines = []
    for key in KEY_ORDER:
        v = values[key]
        if isinstance(v, str):
            lines.append(f"{key} = {_toml_string(v)}")
        elif isinstance(v, (list, tuple)):
            lines.append(f"{key} = [{', '.join(repr(float(x)) for x in v)}]")
        else:
            lines.append(f"{key} = {v!r}")
    return "\n".join(lines) + "\n"


def _toml_string(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def evaluate(values: dict, workdir: Path, scenario, profile, experiments, seeds) -> tuple[float, bool]:
    """(objective, any divergence) of one candidate."""
    path = workdir / "candidate.toml"
    path.write_text(dump_gains(values))
    scores, diverged = [], False
    for exp in experiments:
        for seed in seeds:
            r = fly(FlightSetup(profile, scenario, str(path), by_name(exp), seed=seed))
            diverged |= r.diverged
            scores.append(position_rms(tracking_rms(r)))
    return (math.inf if diverged else float(np.mean(scores))), diverged


def parse_grid(items: list[str] | None) -> dict[str, list[float]]:
    if not items:
        return dict(DEFAULT_GRID)
    grid = {}
    for item in items:
        key, _, vals = item.partition("=")
        if key not in KEY_ORDER or not vals:
            raise SystemExit(f"--grid {item!r}: expected KEY=v1,v2,... with KEY a GRNN gain")
        grid[key] = [float(v) for v in vals.split(",")]
    return grid


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--base", default="grnn_paper", help="gain file to start from")
    ap.add_argument("--scenario", default="lab")
    ap.add_argument("--vehicle", default="qball2")
    ap.add_argument("--experiments", default="lemniscate,circle")
    ap.add_argument("--seeds", type=int, default=3, help="seeds 0..N-1")
    ap.add_argument("--margin", type=float, default=2.0, help="b3 multiplier that must also stay stable")
    ap.add_argument("--grid", action="append", help="KEY=v1,v2,... (repeatable)")
    ap.add_argument("--out", default="outer_loop/gains/grnn_stable.toml")
    ap.add_argument("--name", default=None, help="gain-set name (default: the output file's stem)")
    args = ap.parse_args(argv)

    base = load_toml(gains_path(args.base))
    grid = parse_grid(args.grid)
    profile, scenario = load_profile(args.vehicle), load_scenario(args.scenario)
    experiments = args.experiments.split(",")
    seeds = list(range(args.seeds))
    keys = list(grid)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        combos = list(itertools.product(*(grid[k] for k in keys)))
        for combo in tqdm(combos, desc="candidates", file=sys.stderr):
            values = dict(base, **dict(zip(keys, combo)))
            j, div = evaluate(values, work, scenario, profile, experiments, seeds)
            margin_div = None  # not tried: the candidate itself diverged
            if not div:
                stressed = dict(values, b3=values["b3"] * args.margin)
                _, margin_div = evaluate(stressed, work, scenario, profile, experiments, seeds)
            rows.append((combo, j, div, margin_div))

    print(f"{'  '.join(f'{k:>9}' for k in keys)}  {'objective [m]':>13}  diverged  at {args.margin:g}x b3")
    for combo, j, div, mdiv in rows:
        tried = "-" if mdiv is None else str(mdiv)
        print(f"{'  '.join(f'{v:9.3g}' for v in combo)}  {j:13.5f}  {str(div):>8}  {tried:>8}")
    feasible = [r for r in rows if not r[2] and r[3] is False]
    if not feasible:
        print("no feasible candidate: widen the grid", file=sys.stderr)
        return 1
    best = min(feasible, key=lambda r: r[1])
    chosen = dict(zip(keys, best[0]))
    out = Path(args.out)
    name = args.name or out.stem
    command = "python -m tools.tune_grnn " + " ".join(shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:]))
    values = dict(base, **chosen, name=name)
    values["source"] = (
        f"Found by `{command.strip()}`: grid {grid} over {args.base}, scenario {args.scenario}, "
        f"experiments {experiments}, seeds {seeds}; feasible = no divergence, also at {args.margin:g}x b3; "
        f"objective (mean x/y/z RMS over 10-35 s) = {best[1]:.5f} m. "
        f"Chosen {chosen}; every other gain as in {args.base}.")
    with tempfile.TemporaryDirectory() as tmp:
        frozen = dict(values, b3=0.0, b4=0.0, b5=0.0, init_weight_range=0.0)
        j_frozen, _ = evaluate(frozen, Path(tmp), scenario, profile, experiments, seeds)
    values["source"] += (f" The same set with the network off (Phi_hat = 0, b3 = b4 = b5 = 0) scores "
                         f"{j_frozen:.5f} m: the network's own share is {j_frozen - best[1]:.5f} m.")
    out.write_text(dump_gains(values))
    print(f"chosen {chosen}, objective {best[1]:.5f} m (network off: {j_frozen:.5f} m) -> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
