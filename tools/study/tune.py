"""Tune any law's gains by a reproducible grid search; write the winner as a gain file that records how.

Procedure:
1. Start from a base gain file; a grid names the gains that vary, whole
   (`k_v=1,2`) or by component (`k_s[0,1]=0.4,0.8` sets roll and pitch
   together); every other gain stays as in the base.
2. Fly every candidate on the experiments under the scenario for each seed
   (candidates spread over every core).
3. Feasible: the linear analysis (tools.study.stability) calls the set stable with
   a delay margin of at least `--min-delay-margin` on every axis (default
   35 ms: one more 30 Hz mocap frame of age), no flight diverges, and - if
   `--margin-key` is given - none diverges either with that gain multiplied
   by `--margin` (a gain margin). The same rule for every law keeps the
   comparison fair: without a robustness floor the tuner just stiffens every
   loop until the simulation's idealizations stop it.
4. Objective: the mean over experiments and seeds of the mean x/y/z RMS over
   10-35 s (tools.flights.metrics.position_rms). The feasible candidate with the
   lowest objective wins; ties go to the earlier grid point.

    python -m tools.study.tune --base annc_paper --grid k_v=1.257,2.5,4 --grid lambda[0,1]=2.55,4 --out annc_try.toml
"""
from __future__ import annotations

import argparse
import itertools
import math
import re
import shlex
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from bridge.config import load_toml
from outer_loop.laws import Law, gains_path
from outer_loop.references import by_name, check_trajectories
from sitl.scenario import load_scenario
from sitl.vehicle_profile import load_profile
from tools.flights.batch_flight import FlightSetup, fly
from tools.study.executor import add_executor_args, flight_pool, run_map, workers_of
from tools.flights.metrics import position_rms, tracking_rms

_ITEM = re.compile(r"^([a-z_0-9]+)(?:\[([0-9,]+)\])?=(.+)$")


def dump_gains(values: dict, order: list[str]) -> str:
    """A gain file's text (flat keys: strings, numbers, lists of numbers), keys in `order`."""
    lines = []
    for key in order:
        v = values[key]
        if isinstance(v, str):
            text = v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")
            lines.append(f'{key} = "{text}"')
        elif isinstance(v, (list, tuple)):
            lines.append(f"{key} = [{', '.join(repr(float(x)) for x in v)}]")
        else:
            lines.append(f"{key} = {v!r}")
    return "\n".join(lines) + "\n"


def parse_grid(items: list[str], base: dict) -> list[tuple[str, tuple[int, ...] | None, list[float]]]:
    """[(key, component indices or None, values)] from KEY=v1,v2 / KEY[i,j]=v1,v2 items."""
    grid = []
    for item in items:
        m = _ITEM.match(item.replace(" ", ""))
        if not m or m.group(1) not in base or m.group(1) in ("law", "name", "source"):
            raise SystemExit(f"--grid {item!r}: expected KEY=v1,v2 or KEY[i,j]=v1,v2 with KEY a gain of the base")
        key, idx, vals = m.group(1), m.group(2), m.group(3)
        indices = tuple(int(i) for i in idx.split(",")) if idx else None
        if indices is not None and (not isinstance(base[key], list) or max(indices) >= len(base[key])):
            raise SystemExit(f"--grid {item!r}: {key} has no such component")
        grid.append((key, indices, [float(v) for v in vals.split(",")]))
    return grid


def _typed(old, value: float):
    """value in the base's type: a whole number stays an integer where the base has one (neurons = 5), anything
    else is a float (a base's k_v = 2 must not turn 2.7 into 2)."""
    if isinstance(old, int) and not isinstance(old, bool) and float(value).is_integer():
        return int(value)
    return float(value)


def apply(base: dict, grid, combo) -> dict:
    values = {k: (list(v) if isinstance(v, list) else v) for k, v in base.items()}
    for (key, indices, _), value in zip(grid, combo, strict=True):
        if indices is None:
            values[key] = _typed(base[key], value) if not isinstance(base[key], list) else [value] * len(base[key])
        else:
            for i in indices:
                values[key][i] = value
    return values


def _score(job) -> tuple[float, bool]:
    """(objective, any divergence) of one candidate, given as its gain table (checked as a file would be)."""
    values, vehicle, scenario_name, experiments, seeds, rate = job
    profile, scenario = load_profile(vehicle), load_scenario(scenario_name)
    scores, diverged = [], False
    for exp in experiments:
        for seed in seeds:
            r = fly(FlightSetup(profile, scenario, values, by_name(exp), seed=seed, control_rate_hz=rate))
            diverged |= r.diverged
            scores.append(position_rms(tracking_rms(r)))
    return (math.inf if diverged else float(np.mean(scores))), diverged


def score_all(candidates: list[dict], vehicle, scenario, experiments, seeds, workers=None, desc="candidates",
              control_rate_hz: float | None = None):
    jobs = [(c, vehicle, scenario, experiments, seeds, control_rate_hz) for c in candidates]
    with flight_pool(workers) as pool:
        return list(tqdm(run_map(pool, _score, jobs), total=len(jobs), desc=desc, file=sys.stderr))


def main(argv: list[str] | None = None, default_grid: list[str] | None = None,
         default_margin_key: str | None = None, report=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--base", required=default_grid is None, default="grnn_paper", help="gain file to start from")
    ap.add_argument("--scenario", default="lab")
    ap.add_argument("--vehicle", default="qball2")
    ap.add_argument("--experiments", default="lemniscate,circle")
    ap.add_argument("--seeds", type=int, default=3, help="seeds 0..N-1")
    ap.add_argument("--grid", action="append", help="KEY=v1,v2 or KEY[i,j]=v1,v2 (repeatable)")
    ap.add_argument("--margin-key", default=default_margin_key, help="a gain that must also be stable at --margin x")
    ap.add_argument("--margin", type=float, default=2.0)
    ap.add_argument("--min-delay-margin", type=float, default=35.0, help="ms, every axis (tools.study.stability)")
    ap.add_argument("--control-rate", type=float,
                    help="outer-loop rate [Hz] of the batch flights and the analysis; must divide the vehicle's rate "
                         "(default: the vehicle profile's)")
    add_executor_args(ap)
    ap.add_argument("--out", required=True)
    ap.add_argument("--name", default=None, help="gain-set name (default: the output file's stem)")
    args = ap.parse_args(argv)
    if args.control_rate is None:   # the rate the vehicle is flown at (its profile's outer_loop.rate_hz)
        args.control_rate = load_profile(args.vehicle).outer_rate_hz

    base_path = gains_path(args.base)
    base = load_toml(base_path)
    order = list(base)
    grid = parse_grid(args.grid or default_grid or [], base)
    if not grid:
        raise SystemExit("tune: give at least one --grid")
    experiments, seeds = args.experiments.split(","), list(range(args.seeds))
    try:
        check_trajectories(experiments, load_profile(args.vehicle).values["limits"], 35.0)
    except ValueError as e:
        raise SystemExit(f"tune: {e}") from None
    combos = list(itertools.product(*(g[2] for g in grid)))
    candidates = [apply(base, grid, c) for c in combos]
    tables = list(candidates)
    if args.margin_key:
        tables += [dict(v, **{args.margin_key: _scaled(v[args.margin_key], args.margin)}) for v in candidates]
    margins = [robust_margin(t, args.scenario, args.vehicle, args.control_rate) for t in tables[:len(combos)]]
    robust = [m >= args.min_delay_margin / 1e3 for m in margins]
    todo = [t for i, t in enumerate(tables) if robust[i % len(combos)]]
    flown = iter(score_all(todo, args.vehicle, args.scenario, experiments, seeds, workers_of(args),
                           control_rate_hz=args.control_rate) if todo else [])
    scores = [next(flown) if robust[i % len(combos)] else (math.inf, True) for i in range(len(tables))]
    plain = scores[:len(combos)]
    stressed = scores[len(combos):] if args.margin_key else [(0.0, False)] * len(combos)

    names = [k + (f"[{','.join(map(str, i))}]" if i else "") for k, i, _ in grid]
    print("  ".join(f"{n:>12}" for n in names) + f"  {'delay margin':>12}  {'objective [m]':>13}  diverged"
          + (f"  at {args.margin:g}x {args.margin_key}" if args.margin_key else ""))
    for combo, dm, (j, div), (_, sdiv) in zip(combos, margins, plain, stressed, strict=True):
        print("  ".join(f"{v:12.4g}" for v in combo) + f"  {dm * 1e3:9.1f} ms  {j:13.5f}  {str(div):>8}"
              + (f"  {str(sdiv):>8}" if args.margin_key else ""))
    feasible = [i for i, ((_, d), (_, sd)) in enumerate(zip(plain, stressed, strict=True)) if not d and not sd]
    if not feasible:
        print("no feasible candidate: widen the grid", file=sys.stderr)
        return 1
    best = min(feasible, key=lambda i: plain[i][0])
    chosen = dict(zip(names, combos[best], strict=True))
    out = Path(args.out)
    command = "python -m " + ("tools.study.tune" if default_grid is None else "tools.study.tune_grnn") + " " + " ".join(
        shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:]))
    values = dict(candidates[best], name=args.name or out.stem, vehicle=load_profile(args.vehicle).name)
    values["source"] = (
        f"Found by `{command.strip()}`: grid {dict(zip(names, (g[2] for g in grid), strict=True))} over {args.base}, "
        f"vehicle {args.vehicle}, scenario {args.scenario}, experiments {experiments}, seeds {seeds}, "
        f"outer loop at {args.control_rate:g} Hz; feasible = linear delay margin "
        f">= {args.min_delay_margin:g} ms on every axis (tools.study.stability), no divergence"
        + (f", also at {args.margin:g}x {args.margin_key}" if args.margin_key else "")
        + f"; objective (mean x/y/z RMS over 10-35 s) = {plain[best][0]:.5f} m. "
        f"Chosen {chosen}; every other gain as in {args.base}.")
    if report is not None:
        values["source"] += report(values, order, args, experiments, seeds, plain[best][0])
    out.write_text(dump_gains(values, order))
    Law(out, np.random.default_rng(0))   # the file it wrote must load
    print(f"chosen {chosen}, objective {plain[best][0]:.5f} m -> {out}")
    return 0


def robust_margin(values: dict, scenario: str, vehicle: str, control_rate_hz: float | None = None) -> float:
    """The smallest delay margin [s] over the axes (0 if any axis is unstable), by tools.study.stability."""
    from tools.study.stability import smallest_margin, verdicts

    _, vs, _ = verdicts(values, scenario, vehicle, control_rate_hz)
    return smallest_margin(vs)


def _scaled(v, k: float):
    return [x * k for x in v] if isinstance(v, list) else v * k


if __name__ == "__main__":
    sys.exit(main())
