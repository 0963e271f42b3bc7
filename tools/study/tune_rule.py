"""The one tuning rule (tools/study/tuning.toml): the same budget per dimension searched, seeded, training draws.

    python -m tools.study.tune_rule [--schemes ecpd,grnn,amrc,annc] [--budget N] [--refine N] [--starts N]
                              [--cache results/tune_rule.jsonl] [--out-dir DIR]

Two stages, the same number of evaluations per dimension searched for every
scheme (budgets). First, its base gain set and `budget` candidates from a
scrambled Sobol sequence (seeded) over its search box, log-uniform in every
gain; a component list (`k_p[0,1]`) sets those components together. Then `refine` more from each of `starts` compass
searches, started at the best feasible Sobol points (a global sample alone
left sets 30 % better than its winner unfound; one search alone hung on where
the best Sobol point lay: a GRNN set 18 % better than its winner was left). A candidate is feasible when
1. every loop is stable, tools.study.stability's delay margin of the loops closed
   through the mocap is at least the rule's floor on every axis of the base
   plant (for GRNN at every activation it reads: typical, |H|^2 = 1/m and 1),
   and at least the rule's corner floor at every corner of the
   ensemble's ranges that the linear model reads (Ensemble.corners: the
   highest latency, both ends of rotor bandwidth and mass); and a direct
   law's own roll and pitch loops keep at least the delay margin of the
   embedded attitude loop it replaces, on the base plant and at every corner
   (on the IMU: tools.study.stability.attitude_margins); it is not flown otherwise;
2. it flies every training draw of the ensemble (sitl.ensemble) on every
   experiment without diverging, a LAND failsafe, a failed take-off or losing
   the track (pos~ above tools.flights.metrics.LOST_TRACK_POS_RMS_M: a bounded limit
   cycle); it is dropped at its first failure.
Objective: the rule's percentile of pos~ over all those flights; the feasible
candidate with the lowest wins (ties: the earlier). Every evaluation is
appended to the cache (one JSON line: scheme, values, margin, objective), so a
stopped run resumes where it was (the search retraces its steps from the
cache); the winners are written as gain files whose `source` records the
command, the rule and the winner's point in its box.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import shlex
import sys
import time
import warnings
from pathlib import Path

import numpy as np
from scipy.stats import qmc

from bridge.config import ConfigError, load_toml
from outer_loop.laws import LAWS, Law, gains_path
from outer_loop.references import by_name
from sitl.ensemble import load_ensemble
from sitl.vehicle_profile import load_profile
from tools.flights.batch_flight import FlightSetup, fly
from outer_loop.laws.grnn import condition_51
from tools.flights.metrics import lost_track, position_error_rms, tracking_rms
from tools.study.executor import add_executor_args, flight_pool, run_map, workers_of
from tools.study.stability import attitude_margins, corner_margin, ensemble_corners, mocap_path_margin, verdicts
from tools.study.tune import apply, dump_gains, parse_grid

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


def gains_at(rule: dict, scheme: str, u) -> dict:
    """The complete gain table at the point u of the scheme's box, in unit coordinates (0: a gain's low end,
    1: its high end, log-uniform in between)."""
    base = load_toml(gains_path(rule[scheme]["base"]))
    space = space_of(rule, scheme, base)
    grid = [(key, idx, None) for key, idx, _, _ in space]
    lows, highs = np.log([s[2] for s in space]), np.log([s[3] for s in space])
    return apply(base, grid, [float(g) for g in np.exp(lows + np.asarray(u, dtype=float) * (highs - lows))])


def sobol_points(rule: dict, scheme: str, budget: int) -> np.ndarray:
    """(budget, dims) unit coordinates of the first stage: a scrambled Sobol sequence, seeded; the first 2^k
    points of a longer run are a shorter run's."""
    dims = len(rule[scheme]["space"])
    sobol = qmc.Sobol(dims, scramble=True, seed=int(rule["rule"]["seed"]))
    if budget > 0 and budget & (budget - 1) == 0:   # a power of two keeps Sobol's balance
        return sobol.random_base2(int(math.log2(budget)))
    if budget <= 0:
        return np.zeros((0, dims))
    with warnings.catch_warnings():   # budgets per dimension are not powers of two: the first n points, knowingly
        warnings.filterwarnings("ignore", message="The balance properties of Sobol")
        return sobol.random(budget)


def candidates(rule: dict, scheme: str, budget: int) -> list[dict]:
    """The base set, then `budget` Sobol points of the box (log-uniform), each a complete gain table."""
    base = load_toml(gains_path(rule[scheme]["base"]))
    space_of(rule, scheme, base)    # the box is checked against the base before anything is drawn
    return [base] + [gains_at(rule, scheme, u) for u in sobol_points(rule, scheme, budget)]


# Bump when what an evaluation means changes (feasibility, objective): older cache lines stop matching.
# 4: the delay-margin floor is the mocap path's only; a direct law's attitude loops, yaw included, are held
# to the embedded loop's margin (version 3 counted the yaw attitude loop against the mocap floor).
# 5: the margins are also held at the ensemble's corners, and a flight that loses the track fails.
# 6: the direct laws close yaw on the mocap's (their yaw loop is a mocap loop, under the mocap floor); the
# base plant's margin is every case's (GRNN's at |H|^2 = 1 and 1/m as well as its typical one).
RULE_VERSION = 6
# What of the rule's head an evaluation depends on (not the budget, the seed or the search).
EVALUATION_KEYS = ("ensemble", "split", "draws", "experiments", "min_delay_margin_ms",
                   "corner_min_delay_margin_ms", "objective_percentile")


def _key(scheme: str, values: dict, head: dict) -> str:
    """A candidate under a rule: its gains, what of the rule's head an evaluation depends on, the version."""
    text = json.dumps([RULE_VERSION, {k: head[k] for k in EVALUATION_KEYS}, values], sort_keys=True)
    return scheme + ":" + hashlib.sha256(text.encode()).hexdigest()[:20]


def evaluate(job) -> dict:
    """One candidate: its delay margin, then its training flights until the first failure; runs in a worker."""
    scheme, values, rule_head, vehicle = job
    ensemble = load_ensemble(rule_head["ensemble"])
    # every case: GRNN's margin at its worst activation (|H|^2 = 1) as well as its typical one
    margin = mocap_path_margin(verdicts(values, ensemble.base, vehicle)[1], every_case=True)
    entry = {"scheme": scheme, "key": _key(scheme, values, rule_head), "values": values, "delay_margin_s": margin}

    def infeasible(why: str, flights: int = 0) -> dict:
        return entry | {"feasible": False, "why": why, "objective": math.inf, "flights": flights}

    if "condition_51" in rule_head.get("requires", ()) and not all(condition_51(values)):
        return infeasible("(51) violated")
    if margin < rule_head["min_delay_margin_ms"] / 1e3:
        return infeasible("delay margin")
    corners = ensemble_corners(ensemble)
    entry["corner_margin_s"] = corner_margin(values, corners, vehicle)
    if entry["corner_margin_s"] < rule_head["corner_min_delay_margin_ms"] / 1e3:
        return infeasible("corner delay margin")
    for k, plant in enumerate([ensemble.base] + corners):
        att = attitude_margins(values, plant, vehicle)
        if not att:
            break   # a normalized law: the vehicle's embedded loop closes the attitude
        # a direct law closes its own attitude loops: no less margin there than the embedded loop has
        own = min(att["roll"], att["pitch"])
        if k == 0:
            entry["attitude_margin_s"] = own
        if own < att["embedded"]:
            return infeasible("attitude margin" + ("" if k == 0 else " (corner)"))
    profile = load_profile(vehicle)
    pos = []
    for draw in ensemble.draws(profile, rule_head["split"], int(rule_head["draws"])):
        for exp in rule_head["experiments"]:
            r = fly(FlightSetup(profile, draw.scenario, values, by_name(exp), seed=draw.seed))
            p = position_error_rms(tracking_rms(r))
            if r.diverged or r.pose_lost or r.takeoff_failed or r.touched_floor or lost_track(p):
                why = ("diverged" if r.diverged else "pose lost" if r.pose_lost else "no take-off"
                       if r.takeoff_failed else "touched the floor" if r.touched_floor else "lost the track")
                return infeasible(f"{why}: {exp}, {draw.split} draw {draw.index}", len(pos) + 1)
            pos.append(p)
    return entry | {"feasible": True, "why": "", "flights": len(pos),
                    "objective": float(np.percentile(pos, rule_head["objective_percentile"]))}


def _read_cache(path: Path | None) -> dict[str, dict]:
    if path is None or not path.exists():
        return {}
    out = {}
    for line in path.read_text().splitlines():
        try:
            e = json.loads(line)
            out[e["key"]] = e | {"objective": math.inf if e.get("objective") is None else e["objective"]}
        except (json.JSONDecodeError, KeyError):
            continue   # a torn last line from a run that was stopped: evaluated again
    return out


def _evaluate_all(jobs: list, done: dict, cache: Path | None, pool, progress, stage: str) -> None:
    """Evaluate the jobs not in `done` (in order, in the pool if there is one), appending each to the cache."""
    todo = [j for j in jobs if _key(j[0], j[1], j[2]) not in done]
    if not todo:
        return
    evaluated = run_map(pool, evaluate, todo)
    out = cache.open("a") if cache is not None else None
    try:
        for n, entry in enumerate(evaluated, 1):
            done[entry["key"]] = entry
            if out is not None:
                out.write(json.dumps({k: (None if isinstance(v, float) and math.isinf(v) else v)
                                      for k, v in entry.items()}) + "\n")
                out.flush()
            if n % 10 == 0 or n == len(todo):
                progress(f"tune_rule: {stage}: {n}/{len(todo)} evaluated")
    finally:
        if out is not None:
            out.close()


# The second stage's compass search: first, largest and smallest step, in unit coordinates of the box.
REFINE_STEP, REFINE_MAX_STEP, REFINE_MIN_STEP = 0.125, 0.25, 1.0 / 512


class _Compass:
    """A compass (pattern) search in the unit box from a start (one of the first stage's best feasible points):
    each round polls +-step along every axis (clipped to the box, points already visited skipped); it moves to
    the best poll point if that one improves on the current point (and doubles the step, up to a quarter of the
    box), else halves the step. Every new point costs one evaluation of the budget; the search is a function of
    the evaluations alone, so a run resumed from the cache retraces it."""

    def __init__(self, u0, objective: float, budget: int):
        self.u, self.best, self.left = np.asarray(u0, dtype=float), objective, budget
        self.step = REFINE_STEP
        self.visited = {tuple(self.u)}
        self.path: list[np.ndarray] = []     # every evaluated point, in order

    def poll(self) -> list[np.ndarray]:
        while self.left > 0 and self.step >= REFINE_MIN_STEP:
            points = []
            for d in range(self.u.size):
                for sign in (1.0, -1.0):
                    p = self.u.copy()
                    p[d] = min(1.0, max(0.0, p[d] + sign * self.step))
                    if tuple(p) not in self.visited and all(not np.array_equal(p, q) for q in points):
                        points.append(p)
            if points:
                return points[:self.left]
            self.step /= 2.0
        return []

    def take(self, points: list[np.ndarray], objectives: list[float]) -> None:
        self.left -= len(points)
        self.visited.update(tuple(p) for p in points)
        self.path.extend(points)
        k = int(np.argmin(objectives)) if objectives else -1
        if k >= 0 and objectives[k] < self.best:
            self.u, self.best = points[k], objectives[k]
            self.step = min(REFINE_MAX_STEP, 2.0 * self.step)   # a move that paid: stride out
        else:
            self.step /= 2.0


RULE_VEHICLE = "qball2"   # the vehicle profile the rule's sets are tuned on (and recorded in the files)


def budgets(rule: dict, scheme: str) -> tuple[int, int]:
    """(Sobol candidates, evaluations of each compass search) of a scheme under the rule: the rule's numbers per
    dimension of the scheme's box times its dimensions, so that every dimension searched costs the same."""
    head, dims = rule["rule"], len(rule[scheme]["space"])
    return int(head["budget_per_dimension"]) * dims, int(head.get("refine_per_dimension", 0)) * dims


def spending(rule: dict, schemes: list[str], budget: int | None, refine: int | None) -> dict[str, tuple[int, int]]:
    """scheme -> (Sobol candidates, evaluations of each compass search): the asked numbers for every scheme, or
    where one is None the rule's for that scheme (budgets)."""
    out = {}
    for s in schemes:
        sobol, compass = budgets(rule, s)
        out[s] = (sobol if budget is None else budget, compass if refine is None else refine)
    return out


def tune(rule: dict, schemes: list[str], budget: int | None, cache: Path | None, workers: int,
         vehicle: str = RULE_VEHICLE, progress=print, refine: int | None = None,
         starts: int | None = None) -> dict[str, list[dict]]:
    """scheme -> its evaluations: the base, `budget` Sobol candidates, then `refine` points of a compass search
    from each of the `starts` best feasible Sobol points (fewer if fewer are feasible), each entry with its unit
    coordinates `u` (None for the base). None: the rule's, per scheme (budgets)."""
    done = _read_cache(cache)
    head = rule["rule"]
    starts = int(head.get("starts", 1)) if starts is None else starts
    spend = spending(rule, schemes, budget, refine)
    # a section's `requires` (e.g. ["condition_51"]) is feasibility of its own: its scheme name keys its cache lines
    job = lambda scheme, values: (scheme, values, head | {"requires": rule[scheme].get("requires", [])},  # noqa: E731
                                  vehicle)
    first: dict[str, list[tuple]] = {}
    for scheme in schemes:
        us = sobol_points(rule, scheme, spend[scheme][0])
        first[scheme] = [(None, candidates(rule, scheme, 0)[0])] + [(u, gains_at(rule, scheme, u)) for u in us]
    n_first = sum(len(v) for v in first.values())
    cached = sum(_key(s, v, head) in done for s, c in first.items() for _, v in c)
    progress(f"tune_rule: {n_first} candidates, {n_first - cached} to evaluate"
             + (f" ({len(done)} cached in {cache})" if done else ""))
    out: dict[str, list[dict]] = {}
    with flight_pool(workers) as pool:
        _evaluate_all([job(s, v) for s, c in first.items() for _, v in c], done, cache, pool, progress, "sampled")
        searches = {}
        for scheme, cands in first.items():
            out[scheme] = [dict(done[_key(scheme, v, head)], u=None if u is None else [float(x) for x in u])
                           for u, v in cands]
            sampled = sorted((e for e in out[scheme][1:] if e["feasible"]), key=lambda e: e["objective"])
            if spend[scheme][1] > 0:   # one search per start: a single one hung on where the best Sobol point lay
                for k, start in enumerate(sampled[:starts]):
                    searches[(scheme, k)] = _Compass(start["u"], start["objective"], spend[scheme][1])
        while True:
            polls = {key: c.poll() for key, c in searches.items()}
            polls = {key: p for key, p in polls.items() if p}
            if not polls:
                break
            tables = {key: [gains_at(rule, key[0], u) for u in ps] for key, ps in polls.items()}
            _evaluate_all([job(key[0], v) for key, vs in tables.items() for v in vs], done, cache, pool,
                          progress, "refined")
            for key, ps in polls.items():
                entries = [dict(done[_key(key[0], v, head)], u=[float(x) for x in u])
                           for u, v in zip(ps, tables[key], strict=True)]
                out[key[0]].extend(entries)
                searches[key].take(ps, [e["objective"] for e in entries])
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rule", default=str(RULE_PATH), help="the rule file (default: tools/study/tuning.toml)")
    ap.add_argument("--schemes", default=",".join(LAWS))
    ap.add_argument("--budget", type=int, help="Sobol candidates of every scheme (default: the rule's, per "
                                               "dimension of each box)")
    ap.add_argument("--refine", type=int, help="evaluations of each compass search after them (default: the "
                                               "rule's, per dimension)")
    ap.add_argument("--starts", type=int, help="compass searches per scheme, from its best feasible Sobol points "
                                               "(default: the rule's)")
    ap.add_argument("--cache", default="results/tune_rule.jsonl", help="evaluations so far ('' for none)")
    ap.add_argument("--out-dir", help="write each scheme's winner here as <scheme>_rule.toml")
    add_executor_args(ap, os.cpu_count() or 1)
    args = ap.parse_args(argv)
    try:
        rule = load_rule(Path(args.rule))
        schemes = args.schemes.split(",")
        unknown = [s for s in schemes if s not in LAWS and "base" not in rule.get(s, {})]
        if unknown:
            raise ConfigError(f"unknown scheme {unknown[0]} (one of {', '.join(LAWS)}, or a section of the rule)")
    except (ConfigError, OSError) as exc:
        print(f"tune_rule: {exc}", file=sys.stderr)
        return 2
    starts = int(rule["rule"].get("starts", 1)) if args.starts is None else args.starts
    cache = Path(args.cache) if args.cache else None
    if cache is not None:
        cache.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    results = tune(rule, schemes, args.budget, cache, workers_of(args),
                   progress=lambda m: print(m, file=sys.stderr, flush=True), refine=args.refine, starts=starts)
    spend = spending(rule, schemes, args.budget, args.refine)
    per = ("the rule's per dimension" if args.budget is None and args.refine is None else "as asked")
    head = rule["rule"]
    print(f"rule: {head['ensemble']} {head['split']} draws 0-{head['draws'] - 1}, {', '.join(head['experiments'])}; "
          f"the base, Sobol candidates and {starts} compass searches per scheme ({per}: "
          + ", ".join(f"{s} {b} + {starts} x {r}" for s, (b, r) in spend.items()) + "); "
          f"feasible: delay margin >= {head['min_delay_margin_ms']:g} ms "
          f"(>= {head['corner_min_delay_margin_ms']:g} ms at the ensemble's corners) and no failed flight; "
          f"objective: p{head['objective_percentile']} of pos~  "
          f"({time.perf_counter() - t0:.0f} s)")
    print(f"{'scheme':8}{'feasible':>10}{'base objective':>16}{'sampled best':>14}{'best objective':>16}"
          f"{'its margin':>12}  why the base is out (if it is)")
    command = "python -m tools.study.tune_rule " + " ".join(shlex.quote(a) for a in (argv if argv is not None
                                                                                 else sys.argv[1:]))
    for scheme, entries in results.items():
        budget, refine = spend[scheme]
        feasible = [e for e in entries if e["feasible"]]
        base = entries[0]
        best = min(feasible, key=lambda e: e["objective"]) if feasible else None
        best_index = entries.index(best) if best is not None else -1
        sampled = [e["objective"] for e in entries[:budget + 1] if e["feasible"]]
        print(f"{scheme:8}{len(feasible):>5}/{len(entries):<4}{base['objective']:>16.5f}"
              f"{(min(sampled) if sampled else math.inf):>14.5f}{(best['objective'] if best else math.inf):>16.5f}"
              f"{(best['delay_margin_s'] * 1e3 if best else 0.0):>9.1f} ms  {base['why']}")
        if best is not None and args.out_dir:
            out = Path(args.out_dir) / f"{scheme}_rule.toml"
            out.parent.mkdir(parents=True, exist_ok=True)
            values = dict(best["values"], name=out.stem, vehicle=RULE_VEHICLE)
            rule_name = "tools/study/tuning.toml" if Path(args.rule).resolve() == RULE_PATH else args.rule
            where = ("its base set" if best["u"] is None else
                     f"the point u = {best['u']!r} of its box (tools.study.tune_rule.gains_at(rule, {scheme!r}, u))")
            stage = ("the base" if best_index == 0 else "Sobol" if best_index <= budget else "compass search")
            values["source"] = (f"Found by `{command.strip()}` under {rule_name}'s rule (ensemble "
                                f"{head['ensemble']}, {head['split']} draws 0-{head['draws'] - 1}, "
                                f"{head['experiments']}; {rule[scheme]['base']}, {budget} Sobol candidates seeded "
                                f"{head['seed']}, {starts} compass searches of {refine} points): {where}, evaluation "
                                f"{best_index} of {len(entries)} ({stage}), {len(feasible)} feasible; "
                                f"p{head['objective_percentile']} pos~ {best['objective']:.5f} m, delay margin "
                                f"{best['delay_margin_s'] * 1e3:.1f} ms.")
            out.write_text(dump_gains(values, list(load_toml(gains_path(rule[scheme]["base"])))))
            Law(out, np.random.default_rng(0))   # what it wrote must load
            print(f"  -> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
