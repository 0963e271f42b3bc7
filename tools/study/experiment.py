"""Batch reproduction of the paper's experiments: schemes x experiments x scenario x seeds.

Runs every flight in one process with the sensor timing emulated (tools.flights.batch_flight),
prints the RMS table in the paper's format (RMS over 10-35 s of x~, y~, z~ [m] and
psi~ [deg], P_imp% against ECPD) beside the paper's measured values, writes every
run's figures of merit as JSON and CSV, and draws the paper-style figures for the
first seed.

    experiment --scenario lab --experiments lemniscate,circle --gains ecpd_paper --gains grnn_stable
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from bridge.config import Num, check, load_toml
from outer_loop.laws import PAPER_SCHEMES, Law, NotFlownHere, default_gain_sets, gains_for
from outer_loop.references import by_name, check_trajectories
from sitl.ensemble import SPLITS, load_ensemble
from sitl.scenario import Scenario, load_scenario
from sitl.vehicle_profile import load_profile
from tools.flights.batch_flight import FlightSetup, fly
from tools.study.executor import add_executor_args, flight_pool, is_cluster, run_map, workers_of
from tools.flights.metrics import (LOST_TRACK_POS_RMS_M, adaptation_growth, improvement_percent, lost_track,
                                   mean_ci95, position_error_rms, tracking_rms)

PAPER_FILE = Path(__file__).parent / "paper_results.toml"
_CELL = {"x": Num(0, 10), "y": Num(0, 10), "z": Num(0, 10), "psi_deg": Num(0, 100)}
_PAPER_SCHEMA = {exp: {law: _CELL for law in ("ecpd", "amrc", "annc", "grnn")}
                 for exp in ("lemniscate", "circle")}
TABLE_KEYS = (("x", "x~ [m]"), ("y", "y~ [m]"), ("z", "z~ [m]"), ("psi_deg", "psi~ [deg]"))
SUMMARY_KEYS = ("x", "y", "z", "psi_deg", "pos", "F", "tau_x", "tau_y", "tau_z")


def paper_results() -> dict:
    return check(load_toml(PAPER_FILE), _PAPER_SCHEMA, str(PAPER_FILE))


@dataclass(frozen=True)
class Scheme:
    """A law with one gain set: what a table column stands for."""

    law: str
    gain_set: str
    gains: str

    @property
    def label(self) -> str:
        return f"{self.law.upper()}:{self.gain_set}"


def scheme_of(gains: str) -> Scheme:
    law = Law(gains, np.random.default_rng(0))  # validates the file before anything runs
    return Scheme(law.name, law.gain_set, law.path)


def _fly_one(job) -> dict:
    """One flight's figures of merit (runs in a worker process)."""
    exp, s, seed, vehicle, scenario_arg, setup_kw = job
    profile, scenario = _loaded(vehicle, scenario_arg)
    r = fly(FlightSetup(profile, scenario, s.gains, by_name(exp), seed=seed, **setup_kw))
    rms = tracking_rms(r)
    pos = position_error_rms(rms)
    norm_peak, norm_growth = adaptation_growth(r)
    return {"experiment": exp, "scheme": s.label, "law": s.law, "gain_set": s.gain_set,
            "adapted_norm_peak": norm_peak, "adapted_norm_growth": norm_growth,
            "gains_file": s.gains, "scenario": scenario.name, "seed": seed,
            "diverged": r.diverged, "pose_lost": r.pose_lost, "takeoff_failed": r.takeoff_failed,
            "lost_track": lost_track(pos), "touched_floor": r.touched_floor, "flown_s": (r.steps - 1) / profile.rate_hz,
            **rms, "pos": pos, **{f"count_{k}": v for k, v in r.counters.items()}}


_CACHE: dict = {}


def _loaded(vehicle: str, scenario):
    """(profile, scenario) for a scenario name or file, or a Scenario already built (a variant)."""
    if isinstance(scenario, Scenario):
        return _loaded(vehicle, scenario.path)[0], scenario
    key = (vehicle, scenario)
    if key not in _CACHE:
        _CACHE[key] = (load_profile(vehicle), load_scenario(scenario))
    return _CACHE[key]


def flight_jobs(schemes, experiments, scenario, seeds, vehicle="qball2", **setup_kw) -> list[tuple]:
    """The jobs run_all flies: one per experiment x scheme x seed (for several scenarios, add lists)."""
    return [(exp, s, seed, vehicle, scenario, setup_kw) for exp in experiments for s in schemes for seed in seeds]


def ensemble_jobs(schemes, experiments, draws, vehicle="qball2", **setup_kw) -> list[tuple]:
    """One job per experiment x scheme x ensemble draw (sitl.ensemble): the draw's scenario and flight seed."""
    return [(exp, s, d.seed, vehicle, d.scenario, setup_kw) for exp in experiments for s in schemes for d in draws]


def run_all(schemes, experiments, scenario, seeds, vehicle="qball2", progress=True,
            keep_results_for_seed=None, workers: int | None = None, **setup_kw):
    """Fly every combination, spread over `workers` processes (default: every core).

    Returns (rows, kept): rows are per-run figure-of-merit dicts in job order;
    kept maps experiment -> [FlightResult] for the seed whose logs are kept (for
    figures), flown again here (a seed repeats bit for bit, and logs are too big
    to ship back from the workers)."""
    rows = run_jobs(flight_jobs(schemes, experiments, scenario, seeds, vehicle, **setup_kw), progress, workers)
    kept = {}
    if keep_results_for_seed is not None:
        profile, loaded = _loaded(vehicle, scenario)
        for exp in experiments:
            kept[exp] = [fly(FlightSetup(profile, loaded, s.gains, by_name(exp),
                                         seed=keep_results_for_seed, **setup_kw)) for s in schemes]
    return rows, kept


def run_jobs(jobs: list[tuple], progress=True, workers: int | str | None = None) -> list[dict]:
    """Fly the jobs (flight_jobs) where `workers` says (tools.study.executor: a local pool, or a cluster's
    address); rows in job order."""
    bar = tqdm(total=len(jobs), desc="flights", disable=not progress or len(jobs) < 2, file=sys.stderr)
    rows = []
    local = 1 if is_cluster(workers) else workers or os.cpu_count() or 1
    with flight_pool(workers if len(jobs) > 1 or is_cluster(workers) else 1) as pool:
        # in chunks a local pool's process flies at once (a flight is tens of ms: one round trip each would show)
        for row in run_map(pool, _fly_one, jobs, chunksize=max(1, len(jobs) // (8 * local))):
            rows.append(row)
            bar.update()
    bar.close()
    return rows


def summarize(rows: list[dict]) -> dict:
    """(experiment, scheme) -> key -> (mean, 95 % CI half-width, n); a diverged run makes the mean inf."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for row in rows:
        groups.setdefault((row["experiment"], row["scheme"]), []).append(row)
    out = {}
    for k, rs in groups.items():
        cell = {}
        for key in SUMMARY_KEYS:
            mean, half = mean_ci95([r[key] for r in rs])
            cell[key] = (mean, half, len(rs))
        cell["diverged"] = sum(r["diverged"] for r in rs)
        # any run without a score (diverged, ended by the pose's or the floor contact's LAND failsafe, never
        # off the ground) or one that stayed bounded off its trajectory (metrics.LOST_TRACK_POS_RMS_M; its
        # score is kept)
        cell["lost_track"] = sum(bool(r.get("lost_track", False)) for r in rs)
        cell["touched_floor"] = sum(bool(r.get("touched_floor", False)) for r in rs)
        cell["failed"] = sum(bool(r["diverged"] or r["pose_lost"] or r["takeoff_failed"] or r.get("touched_floor")
                                  or r.get("lost_track")) for r in rs)
        cell["pose_lost"] = sum(r["pose_lost"] for r in rs)
        cell["takeoff_failed"] = sum(r["takeoff_failed"] for r in rs)
        pos = np.array([r["pos"] for r in rs])
        cell["pos_p90"] = float(np.percentile(pos, 90)) if np.all(np.isfinite(pos)) else math.inf
        out[k] = cell
    return out


def ranking(summary: dict, schemes: list, experiment: str, key: str = "pos") -> list:
    """Schemes from best to worst on `key`'s mean (how far apart they are: tools.study.claims.ranking_text)."""
    return [s for _, s in sorted(((summary[(experiment, s.label)][key], s) for s in schemes), key=lambda c: c[0][0])]


# What happened to a run with no score, in a table cell's words (a cell's counts of each, summarize()).
_FAILURE_WORDS = (("takeoff_failed", "never took off"), ("pose_lost", "lost the pose"),
                  ("touched_floor", "touched the floor"), ("diverged", "diverged"))


def _fmt(mean: float, half: float, n: int, cell: dict | None = None) -> str:
    """A cell: mean ± 95 % CI, or what happened to its runs when some have no score (never took off, lost
    the pose and landed, diverged: one word when all its failed runs failed alike, else the counts); runs that
    stayed bounded off their trajectory keep their score and are counted beside it."""
    if not math.isfinite(mean):
        causes = [(cell[key], word) for key, word in _FAILURE_WORDS if cell is not None and cell[key]]
        if not causes:
            return "diverged"
        if len(causes) == 1 and (causes[0][0] == n or n == 1):
            return causes[0][1]
        return ", ".join(f"{k} {word}" for k, word in causes)
    text = f"{mean:.4f}" + (f"±{half:.4f}" if n > 1 else "")
    marks = [(cell.get(key, 0), word) for key, word in (("lost_track", "lost the track"),)] if cell else []
    marks = [word if n == 1 else f"{k} {word}" for k, word in marks if k]
    return text + (f" ({', '.join(marks)})" if marks else "")


def _fmt_improvement(value: float) -> str:
    """P_imp%: 'n/a' where the baseline has no score, 'failed' where the scheme has none."""
    if math.isnan(value):
        return "   n/a"
    if not math.isfinite(value):
        return "failed"
    return f"{value:6.1f}"


def format_table(summary: dict, schemes: list[Scheme], experiment: str, scenario: str, rows: list | None = None) -> str:
    """One experiment's table: simulated columns, the paper's beside them (when the paper flew it), P_imp%,
    the ranking (with `rows`, each neighbour against the next, paired by seed or draw)."""
    paper = paper_results().get(experiment)
    laws = [s for s in _unique_laws(schemes) if s.law in paper] if paper is not None else []   # the paper's
    n = summary[(experiment, schemes[0].label)]["x"][2]
    lines = [f"Experiment {experiment} - scenario {scenario} - RMS over 10-35 s"
             + (f" (mean ± 95 % CI over {n} {'draws' if 'ensemble' in scenario else 'seeds'})" if n > 1 else "")]
    w = max(20, 2 + max(len(s.label) for s in schemes),
            2 + max(len(_fmt(*c[key], c)) for c in (summary[(experiment, s.label)] for s in schemes)
                    for key, _ in TABLE_KEYS + (("pos", ""),)))
    head = f"{'':12}" + "".join(f"{s.label:>{w}}" for s in schemes) + "".join(
        f"{'paper ' + s.law.upper():>12}" for s in laws)
    lines.append(head)
    for key, name in TABLE_KEYS + (("pos", "pos~ [m]"),):
        cells = [summary[(experiment, s.label)] for s in schemes]
        line = f"{name:12}" + "".join(f"{_fmt(*c[key], c):>{w}}" for c in cells)
        if key != "pos":
            line += "".join(f"{paper[s.law][key]:>12.4f}" for s in laws)
        else:
            line += "".join(f"{math.sqrt(sum(paper[s.law][a] ** 2 for a in 'xyz')):>12.4f}" for s in laws)
        lines.append(line)
    base = next((s for s in schemes if s.law == "ecpd"), None)
    if base is not None:
        lines.append("P_imp% vs " + base.label + (" (paper's P_imp% in brackets)" if paper is not None else ""))
        for s in schemes:
            if s is base:
                continue
            cells = []
            for key, name in TABLE_KEYS:
                sim = improvement_percent(summary[(experiment, base.label)][key][0],
                                          summary[(experiment, s.label)][key][0])
                cell = f"{name.split()[0]} {_fmt_improvement(sim)}"
                if paper is not None and s.law in paper:
                    cell += f" ({improvement_percent(paper['ecpd'][key], paper[s.law][key]):5.1f})"
                cells.append(cell)
            lines.append(f"  {s.label:22} " + "   ".join(cells))
    order = ranking(summary, schemes, experiment)
    if n > 1 and rows is not None:
        from tools.study.claims import ranking_text
        lines.append("ranking by pos~ (each against the next, paired by "
                     + ("draw" if "ensemble" in scenario else "seed") + ", Wilcoxon, Holm over the neighbours): "
                     + ranking_text(rows, experiment, order))
    else:
        lines.append("ranking by pos~ (means): " + " < ".join(s.label for s in order))
    if n > 1:
        lines.append(f"{'pos~ p90':12}" + "".join(f"{summary[(experiment, s.label)]['pos_p90']:>{w}.4f}"
                                                 for s in schemes))
    for s in schemes:
        cell = summary[(experiment, s.label)]
        if cell["failed"]:
            lines.append(f"  {s.label}: {cell['failed']} of {cell['x'][2]} runs failed: {cell['diverged']} diverged, "
                         f"{cell['pose_lost']} ended by the pose's LAND failsafe, {cell['touched_floor']} by the "
                         f"floor contact's, {cell['takeoff_failed']} never took off, {cell['lost_track']} lost the "
                         f"track (pos~ > {LOST_TRACK_POS_RMS_M:g} m)")
    return "\n".join(lines)


def _unique_laws(schemes: list[Scheme]) -> list[Scheme]:
    seen, out = set(), []
    for s in schemes:
        if s.law not in seen:
            seen.add(s.law)
            out.append(s)
    return out


def write_results(rows: list[dict], out_dir: Path) -> tuple[Path, Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    jpath, cpath = out_dir / "results.json", out_dir / "results.csv"
    # JSON has no inf: a diverged run's figures are written as null.
    clean = [{k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in r.items()}
             for r in rows]
    jpath.write_text(json.dumps(clean, indent=1))
    with cpath.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return jpath, cpath


def profile_gain_sets(profile) -> list[str]:
    """The gain sets a vehicle flies the paper's four schemes with, in the tables' order (those it flies)."""
    out = []
    for scheme in PAPER_SCHEMES:
        try:
            out.append(gains_for(profile, scheme))
        except NotFlownHere:
            continue
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Batch reproduction of the paper's Tables 1-2.")
    ap.add_argument("--gains", action="append",
                    help=f"gain file or name, one table column each (default: the vehicle profile's sets of the "
                         f"paper's schemes; the QBall 2's: {', '.join(default_gain_sets())})")
    ap.add_argument("--experiments", default="lemniscate,circle")
    ap.add_argument("--scenario", default="lab")
    ap.add_argument("--vehicle", default="qball2")
    ap.add_argument("--seeds", type=int, default=1, help="number of seeds")
    ap.add_argument("--seed", type=int, default=0, help="first seed")
    ap.add_argument("--ensemble", help="fly draws of a plant ensemble (sitl/ensembles) instead of --scenario's seeds")
    ap.add_argument("--split", choices=SPLITS, default="test", help="the ensemble's draws to fly")
    ap.add_argument("--draws", type=int, default=20, help="how many of the split's draws")
    ap.add_argument("--duration", type=float, default=35.0, help="flight length [s]")
    ap.add_argument("--control-rate", type=float, help="outer-loop rate [Hz] (default: the vehicle profile's)")
    ap.add_argument("--out", default="results/experiment", help="directory for JSON, CSV and figures")
    ap.add_argument("--no-figures", action="store_true")
    add_executor_args(ap)
    args = ap.parse_args(argv)

    try:
        profile = load_profile(args.vehicle)
        schemes = [scheme_of(g) for g in (args.gains or profile_gain_sets(profile))]
        experiments = args.experiments.split(",")
        scenario_name = load_scenario(args.scenario).name
        check_trajectories(experiments, profile.values["limits"], args.duration)
    except (ValueError, OSError) as exc:
        print(f"experiment: {exc}", file=sys.stderr)
        return 2
    seeds = list(range(args.seed, args.seed + args.seeds))
    setup_kw = {"duration_s": args.duration, "control_rate_hz": args.control_rate}
    if args.ensemble:
        try:
            ensemble = load_ensemble(args.ensemble)
        except (ValueError, OSError) as exc:
            print(f"experiment: {exc}", file=sys.stderr)
            return 2
        draws = ensemble.draws(profile, args.split, args.draws)
        rows, kept = run_jobs(ensemble_jobs(schemes, experiments, draws, args.vehicle, **setup_kw),
                              workers=workers_of(args)), {}
        scenario_name = f"ensemble {ensemble.name}, {args.split} draws 0-{args.draws - 1}"
    else:
        rows, kept = run_all(schemes, experiments, args.scenario, seeds, vehicle=args.vehicle,
                             keep_results_for_seed=None if args.no_figures else seeds[0],
                             workers=workers_of(args), **setup_kw)
    summary = summarize(rows)
    for exp in experiments:
        print(format_table(summary, schemes, exp, scenario_name, rows))
        print()
    out = Path(args.out)
    jpath, cpath = write_results(rows, out)
    print(f"results: {jpath} {cpath}")
    if not args.no_figures:
        from tools.study.figures import write_all
        for exp, results in kept.items():
            paths = write_all(results, by_name(exp).name, scenario_name, out)
            print("figures: " + " ".join(str(p) for p in paths))
    return 0


if __name__ == "__main__":
    sys.exit(main())
