"""The one tuning rule (tools/tuning.toml) for all four schemes: equal budget, seeded, on the training ensemble.

    python -m tools.tune_rule [--schemes ecpd,grnn,amrc,annc] [--budget N] [--cache results/tune_rule.jsonl]
                              [--out-dir DIR]

For each scheme, its base gain set and `budget` candidates from a scrambled
Sobol sequence (seeded) over its search box, log-uniform in every gain; a
component list (`k_p[0,1]`) sets those components together. A candidate is
feasible when
1. tools.stability's mocap-path delay margin is at least the rule's floor on
   every axis, and a direct law's own roll and pitch loops keep at least the
   delay margin of the embedded attitude loop it replaces (on the IMU:
   tools.stability.attitude_margins); it is not flown otherwise; and
2. it flies every training draw of the ensemble (sitl.ensemble) on every
   experiment without diverging, a LAND failsafe or a failed take-off (it is
   dropped at its first failure).
Objective: the rule's percentile of pos~ over all those flights; the feasible
candidate with the lowest wins (ties: the earlier). Every evaluation is
appended to the cache (one JSON line: scheme, values, margin, objective), so a
stopped run resumes where it was; the winners are written as gain files whose
`source` records the command and the rule.
"""
from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import math
import multiprocessing
import os
import shlex
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from scipy.stats import qmc

from bridge.config import ConfigError, load_toml
from outer_loop.laws import LAWS, Law, gains_path
from outer_loop.references import by_name
from sitl.ensemble import load_ensemble
from sitl.vehicle_profile import load_profile
from tools.batch_flight import FlightSetup, fly
from tools.metrics import position_error_rms, tracking_rms
from tools.stability import attitude_margins
from tools.tune import apply, dump_gains, parse_grid, robust_margin

RULE_PATH = Path(__file__).resolve().parent / "tuning.toml"


def load_rule(path: Path = RULE_PATH) -> dict:
    rule = load_toml(path)
    if "rule" not in rule:
        raise ConfigError(f"{path}: no [rule] table")
    for name in LAWS:
        if name not in rule or "base" not in rule[name] or "space" not in rule[name]:
            raise ConfigError(f"{path}: [{name}] needs base and space")
    return rule


def space_of(rule: dict, scheme: str, base: dict) -> list[tuple[str, tuple[int, ...] | None, float, float]]:
    """[(key, components or None, low, high)] of a scheme's search box, checked against its base gains."""
    out = []
    for item, low, high in rule[scheme]["space"]:
        (key, idx, _), = parse_grid([f"{item}={low}"], base)
        if not 0 < low < high:
            raise ConfigError(f"tuning rule [{scheme}] {item}: needs 0 < low < high")
        out.append((key, idx, float(low), float(high)))
    return out


def candidates(rule: dict, scheme: str, budget: int) -> list[dict]:
    """The base set, then `budget` Sobol points of the box (log-uniform), each a complete gain table."""
    base = load_toml(gains_path(rule[scheme]["base"]))
    space = space_of(rule, scheme, base)
    sobol = qmc.Sobol(len(space), scramble=True, seed=int(rule["rule"]["seed"]))
    if budget > 0 and budget & (budget - 1) == 0:   # a power of two keeps Sobol's balance
        points = sobol.random_base2(int(math.log2(budget)))
    else:
        points = sobol.random(budget) if budget > 0 else np.zeros((0, len(space)))
    grid = [(key, idx, None) for key, idx, _, _ in space]
    lows, highs = np.log([s[2] for s in space]), np.log([s[3] for s in space])
    return [base] + [apply(base, grid, [float(g) for g in np.exp(lows + u * (highs - lows))]) for u in points]


# Bump when what an evaluation means changes (feasibility, objective): older cache lines stop matching.
RULE_VERSION = 2


def _key(scheme: str, values: dict, head: dict) -> str:
    """A candidate under a rule: its gains, the rule's head (ensemble, draws, floors, objective), the version."""
    text = json.dumps([RULE_VERSION, head, values], sort_keys=True)
    return scheme + ":" + hashlib.sha256(text.encode()).hexdigest()[:20]


def evaluate(job) -> dict:
    """One candidate: its delay margin, then its training flights until the first failure; runs in a worker."""
    scheme, values, rule_head, vehicle = job
    ensemble = load_ensemble(rule_head["ensemble"])
    margin = robust_margin(values, ensemble.base.path, vehicle)
    entry = {"scheme": scheme, "key": _key(scheme, values, rule_head), "values": values, "delay_margin_s": margin}
    if margin < rule_head["min_delay_margin_ms"] / 1e3:
        return entry | {"feasible": False, "why": "delay margin", "objective": math.inf, "flights": 0}
    att = attitude_margins(values, ensemble.base.path, vehicle)
    if att:   # a direct law closes its own attitude loop: no less margin there than the embedded loop has
        entry["attitude_margin_s"] = min(att["roll"], att["pitch"])
        if entry["attitude_margin_s"] < att["embedded"]:
            return entry | {"feasible": False, "why": "attitude margin", "objective": math.inf, "flights": 0}
    profile = load_profile(vehicle)
    pos = []
    for draw in ensemble.draws(profile, rule_head["split"], int(rule_head["draws"])):
        for exp in rule_head["experiments"]:
            r = fly(FlightSetup(profile, draw.scenario, values, by_name(exp), seed=draw.seed))
            if r.diverged or r.pose_lost or r.takeoff_failed:
                why = "diverged" if r.diverged else "pose lost" if r.pose_lost else "no take-off"
                return entry | {"feasible": False, "why": f"{why}: {exp}, {draw.split} draw {draw.index}",
                                "objective": math.inf, "flights": len(pos) + 1}
            pos.append(position_error_rms(tracking_rms(r)))
    return entry | {"feasible": True, "why": "", "flights": len(pos),
                    "objective": float(np.percentile(pos, rule_head["objective_percentile"]))}


def _read_cache(path: Path | None) -> dict[str, dict]:
    if path is None or not path.exists():
        return {}
    out = {}
    for line in path.read_text().splitlines():
        try:
            e = json.loads(line)
            out[e["key"]] = e
        except (json.JSONDecodeError, KeyError):
            continue   # a torn last line from a run that was stopped: evaluated again
    return out


def tune(rule: dict, schemes: list[str], budget: int, cache: Path | None, workers: int, vehicle: str = "qball2",
         progress=print) -> dict[str, list[dict]]:
    """scheme -> its evaluations in candidate order (the cache's where present)."""
    done = _read_cache(cache)
    head = rule["rule"]
    jobs, order = [], {}
    for scheme in schemes:
        order[scheme] = []
        for values in candidates(rule, scheme, budget):
            k = _key(scheme, values, head)
            order[scheme].append(k)
            if k not in done:
                jobs.append((scheme, values, head, vehicle))
    progress(f"tune_rule: {sum(len(v) for v in order.values())} candidates, {len(jobs)} to evaluate"
             + (f" ({len(done)} cached in {cache})" if done else ""))
    if jobs:
        with contextlib.ExitStack() as stack:
            if workers > 1:   # spawn, not fork: the parent may hold numba threads fork would copy half-alive
                pool = stack.enter_context(ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")))
                evaluated = pool.map(evaluate, jobs)
            else:
                evaluated = map(evaluate, jobs)
            out = cache.open("a") if cache is not None else None
            try:
                for n, entry in enumerate(evaluated, 1):
                    done[entry["key"]] = entry
                    if out is not None:
                        out.write(json.dumps({k: (None if isinstance(v, float) and math.isinf(v) else v)
                                              for k, v in entry.items()}) + "\n")
                        out.flush()
                    if n % 10 == 0 or n == len(jobs):
                        progress(f"tune_rule: {n}/{len(jobs)} evaluated")
            finally:
                if out is not None:
                    out.close()
    for e in done.values():
        if e.get("objective") is None:
            e["objective"] = math.inf
    return {s: [done[k] for k in order[s]] for s in schemes}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rule", default=str(RULE_PATH), help="the rule file (default: tools/tuning.toml)")
    ap.add_argument("--schemes", default=",".join(LAWS))
    ap.add_argument("--budget", type=int, help="candidates per scheme (default: the rule's)")
    ap.add_argument("--cache", default="results/tune_rule.jsonl", help="evaluations so far ('' for none)")
    ap.add_argument("--out-dir", help="write each scheme's winner here as <scheme>_rule.toml")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args(argv)
    try:
        rule = load_rule(Path(args.rule))
        schemes = args.schemes.split(",")
        unknown = [s for s in schemes if s not in LAWS]
        if unknown:
            raise ConfigError(f"unknown scheme {unknown[0]} (one of {', '.join(LAWS)})")
    except (ConfigError, OSError) as exc:
        print(f"tune_rule: {exc}", file=sys.stderr)
        return 2
    budget = int(rule["rule"]["budget"]) if args.budget is None else args.budget
    cache = Path(args.cache) if args.cache else None
    if cache is not None:
        cache.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    results = tune(rule, schemes, budget, cache, args.workers,
                   progress=lambda m: print(m, file=sys.stderr, flush=True))
    head = rule["rule"]
    print(f"rule: {head['ensemble']} {head['split']} draws 0-{head['draws'] - 1}, {', '.join(head['experiments'])}; "
          f"{budget} candidates + the base per scheme; feasible: delay margin >= {head['min_delay_margin_ms']:g} ms "
          f"and no failed flight; objective: p{head['objective_percentile']} of pos~  "
          f"({time.perf_counter() - t0:.0f} s)")
    print(f"{'scheme':8}{'feasible':>10}{'base objective':>16}{'best objective':>16}{'its margin':>12}  why the base "
          "is out (if it is)")
    command = "python -m tools.tune_rule " + " ".join(shlex.quote(a) for a in (argv if argv is not None
                                                                                 else sys.argv[1:]))
    for scheme, entries in results.items():
        feasible = [e for e in entries if e["feasible"]]
        base = entries[0]
        best = min(feasible, key=lambda e: e["objective"]) if feasible else None
        best_index = entries.index(best) if best is not None else -1
        print(f"{scheme:8}{len(feasible):>5}/{len(entries):<4}{base['objective']:>16.5f}"
              f"{(best['objective'] if best else math.inf):>16.5f}"
              f"{(best['delay_margin_s'] * 1e3 if best else 0.0):>9.1f} ms  {base['why']}")
        if best is not None and args.out_dir:
            out = Path(args.out_dir) / f"{scheme}_rule.toml"
            out.parent.mkdir(parents=True, exist_ok=True)
            values = dict(best["values"], name=out.stem)
            rule_name = "tools/tuning.toml" if Path(args.rule).resolve() == RULE_PATH else args.rule
            values["source"] = (f"Found by `{command.strip()}` under {rule_name}'s rule (ensemble "
                                f"{head['ensemble']}, {head['split']} draws 0-{head['draws'] - 1}, "
                                f"{head['experiments']}, {budget} Sobol candidates seeded {head['seed']} + "
                                f"{rule[scheme]['base']}): candidate {best_index} of "
                                f"tools.tune_rule.candidates(rule, {scheme!r}, {budget}) (0: the base), "
                                f"{len(feasible)} of {len(entries)} feasible; p{head['objective_percentile']} pos~ "
                                f"{best['objective']:.5f} m, delay margin {best['delay_margin_s'] * 1e3:.1f} ms.")
            out.write_text(dump_gains(values, list(load_toml(gains_path(rule[scheme]["base"])))))
            Law(out, np.random.default_rng(0))   # what it wrote must load
            print(f"  -> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
