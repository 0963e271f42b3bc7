"""Robustness maps: a grid over one or two impairment dimensions x schemes x experiments x seeds (batch).

    python -m tools.study.sweep --schemes ecpd_paper,grnn_stable --x mocap.latency_s=0:0.15:8 --y mocap.loss=0:0.3:6 --seeds 5

Each grid point is the base impairment file (default clean_lab) with the swept
fields changed; every flight is the batch emulation (tools.flights.batch_flight) under
the scenario, spread over every core with a progress bar. Results are appended
to results.jsonl as they finish, so an interrupted sweep resumes where it
stopped (points already there are not flown again). Then per scheme and
experiment: a heat map of the position RMS (PNG; diverged cells marked), the
RMS against the x dimension at the first y value with the stability tool's
predicted delay margin drawn on it (when x is the mocap latency), and a
summary of where the RMS doubles and where flights go unstable. The experiment
`kick` is the stability probe (tools.study.kick_probe: hover, one small push, does
the oscillation decay?), which is where the measured loss of stability is
compared with the predicted delay margin.

    python -m tools.study.sweep --experiments kick --x mocap.latency_s=0:0.25:51 --seeds 3
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import fields
from functools import lru_cache
from pathlib import Path

import numpy as np
from tqdm import tqdm

from bridge.impairment import LinkImpairment, load_impairment
from outer_loop.references import by_name, check_trajectories
from tools.study.executor import add_executor_args, flight_pool, run_as_finished, workers_of
from tools.study import kick_probe
from tools.flights.metrics import position_error_rms, tracking_rms

_MOCAP_FIELDS = {f.name for f in fields(LinkImpairment)}


def parse_dim(text: str) -> tuple[str, np.ndarray]:
    """'mocap.latency_s=0:0.15:8' -> ('latency_s', 8 values from 0 to 0.15); or a list 'a=0,0.1,0.2'."""
    key, _, spec = text.partition("=")
    link, _, field_name = key.partition(".")
    if link != "mocap" or field_name not in _MOCAP_FIELDS or field_name == "jitter_distribution":
        raise SystemExit(f"sweep: {key!r}: only mocap.<field> dimensions (one of {sorted(_MOCAP_FIELDS)}) for now")
    if ":" in spec:
        lo, hi, n = spec.split(":")
        values = np.linspace(float(lo), float(hi), int(n))
    else:
        values = np.array([float(v) for v in spec.split(",")])
    return field_name, values


def _fly(job) -> dict:
    gains, exp, seed, point, base, scenario_name = job
    from sitl.scenario import load_scenario
    from sitl.vehicle_profile import load_profile
    from tools.flights.batch_flight import FlightSetup, fly

    imp = load_impairment(base).with_mocap(**point)
    profile, scenario = load_profile("qball2"), load_scenario(scenario_name)
    if exp == kick_probe.NAME:
        r = fly(kick_probe.setup(profile, scenario, gains, seed, imp))
    else:
        r = fly(FlightSetup(profile, scenario, gains, by_name(exp), seed=seed, impairment=imp))
    rms = tracking_rms(r)
    decay = {a: kick_probe.decay_ratio(r, a) for a in ("x", "y")} if exp == kick_probe.NAME else {}
    # A trajectory's loss of stability shows as divergence; the probe's as an oscillation that does not decay.
    unstable = r.diverged or any(d > kick_probe.SUSTAINED_RATIO for d in decay.values())
    return {"gains": gains, "experiment": exp, "seed": seed, "point": point, "diverged": r.diverged,
            "unstable": bool(unstable), "failsafe": r.failsafe_taken, "pose_lost": r.pose_lost,
            "takeoff_failed": r.takeoff_failed, "touched_floor": r.touched_floor,
            "stale_pose_cycles": r.counters["stale_pose_cycles"],
            **{f"decay_{a}": (d if math.isfinite(d) else None) for a, d in decay.items()},
            "pos": position_error_rms(rms) if math.isfinite(rms["x"]) else None,
            **{k: (rms[k] if math.isfinite(rms[k]) else None) for k in ("x", "y", "z", "psi_deg")},
            "frames_delivered": r.counters["frames_delivered"], "frames_dropped": r.counters["frames_dropped"]}


def _key(gains, exp, seed, point) -> str:
    return json.dumps([gains, exp, seed, sorted(point.items())])


@lru_cache(maxsize=None)
def predicted_margin_s(gains: str, scenario: str, axes=("x", "y")) -> float:
    """The stability tool's smallest delay margin over `axes` (the extra latency it tolerates); cached:
    every figure and table of a sweep or report asks for it again, and the analysis takes seconds."""
    from tools.study.stability import smallest_margin, verdicts

    return smallest_margin(verdicts(gains, scenario)[1], axes)


def summarize(rows, gains, exp, xkey, xs, ykey, ys):
    """Grids (len(ys), len(xs)): mean pos (nan where a flight has no score: diverged or landed by the
    failsafe), the unstable fraction (diverged, or for the kick probe an oscillation that does not
    decay) and the fraction of flights in which a pose failsafe took over."""
    pos = np.full((len(ys), len(xs)), np.nan)
    unstable = np.zeros((len(ys), len(xs)))
    failsafe = np.zeros((len(ys), len(xs)))
    for j, yv in enumerate(ys):
        for i, xv in enumerate(xs):
            rs = [r for r in rows if r["gains"] == gains and r["experiment"] == exp
                  and math.isclose(r["point"][xkey], xv) and (ykey is None or math.isclose(r["point"][ykey], yv))]
            if not rs:
                continue
            unstable[j, i] = np.mean([r.get("unstable", r["diverged"]) for r in rs])
            failsafe[j, i] = np.mean([r.get("failsafe", False) for r in rs])
            if all(r["pos"] is not None for r in rs):
                pos[j, i] = np.mean([r["pos"] for r in rs])
    return pos, unstable, failsafe


def thresholds(values: np.ndarray, pos: np.ndarray, unstable: np.ndarray, failsafe: np.ndarray):
    """(first value where the RMS doubles from the first point, first where half the seeds are
    unstable, first where a failsafe takes over in half the seeds); nan: not within the grid."""
    doubled = next((v for v, p in zip(values, pos, strict=True) if not np.isfinite(p) or p >= 2 * pos[0]), math.nan)
    lost = next((v for v, d in zip(values, unstable, strict=True) if d >= 0.5), math.nan)
    taken = next((v for v, f in zip(values, failsafe, strict=True) if f >= 0.5), math.nan)
    return doubled, lost, taken


def decay_series(rows, gains, xkey, xs) -> np.ndarray:
    """The kick probe's decay ratio (the worse of x and y, mean over seeds) at each x value."""
    out = np.full(len(xs), np.nan)
    for i, xv in enumerate(xs):
        rs = [r for r in rows if r["gains"] == gains and r["experiment"] == kick_probe.NAME
              and math.isclose(r["point"][xkey], xv)]
        vals = [max(r["decay_x"] if r["decay_x"] is not None else math.inf,
                    r["decay_y"] if r["decay_y"] is not None else math.inf) for r in rs]
        if vals and all(math.isfinite(v) for v in vals):
            out[i] = np.mean(vals)
    return out


def _cell_edges(v: np.ndarray) -> np.ndarray:
    """Edges of the cells centred on the grid values v (a map's cell sits on its value, not beside it)."""
    if len(v) == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5])
    mid = (v[1:] + v[:-1]) / 2
    return np.r_[2 * v[0] - mid[0], mid, 2 * v[-1] - mid[-1]]


def draw(rows, schemes, experiments, xkey, xs, ykey, ys, scenario, out: Path) -> list[Path]:
    """One figure an experiment: each scheme's map of pos~ RMS on one shared log colour scale (so the maps
    compare by eye; x: unstable, o: a pose failsafe took over; the dashed line: the scheme's predicted delay
    margin where latency is swept), and the first row of every map as lines (the kick probe: its decay ratio)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    margins = {g: predicted_margin_s(g, scenario) for g in schemes} if xkey == "latency_s" else {}
    paths = []
    for exp in experiments:
        grids = {g: summarize(rows, g, exp, xkey, xs, ykey, ys) for g in schemes}
        maps = ykey is not None
        ncols = 3 if maps else 1
        nrows = -(-(len(schemes) + 1) // ncols) if maps else 1
        fig, axes = plt.subplots(nrows, ncols, figsize=(5.2 * ncols, 4.4 * nrows) if maps else (10, 6),
                                 squeeze=False, layout="constrained")
        flat = list(axes.flat)
        line = flat[len(schemes)] if maps else flat[0]
        if maps:
            finite = np.concatenate([p[np.isfinite(p) & (p > 0)] for p, _, _ in grids.values()])
            norm = LogNorm(vmin=finite.min(), vmax=finite.max()) if len(finite) else None
            cmap = plt.get_cmap("viridis").with_extremes(bad="white")
            xe, ye = _cell_edges(np.asarray(xs, float)), _cell_edges(np.asarray(ys, float))
            for ax, g in zip(flat, schemes, strict=False):
                pos, div, fs = grids[g]
                mesh = ax.pcolormesh(xe, ye, np.ma.masked_invalid(pos), cmap=cmap, norm=norm, shading="flat")
                for j, yv in enumerate(ys):
                    for i, xv in enumerate(xs):
                        if fs[j, i] > 0:
                            ax.plot(xv, yv, "wo", ms=7, mfc="none")
                        if div[j, i] > 0:
                            ax.plot(xv, yv, "rx", ms=7, mew=2)
                if g in margins and math.isfinite(margins[g]):
                    ax.axvline(margins[g], color="w", ls="--", lw=1.5)
                    ax.text(margins[g], ye[-1], f" predicted\n margin {margins[g] * 1e3:.0f} ms", color="w",
                            va="top", ha="left", fontsize=9)
                ax.set(xlabel=xkey, ylabel=ykey, title=g)
            for ax in flat[len(schemes) + 1:]:
                ax.axis("off")
            fig.colorbar(mesh, ax=flat[:len(schemes)], label="pos~ RMS [m], one log scale for every map",
                         shrink=0.9)
        for g in schemes:
            pos, div, _ = grids[g]
            row0 = decay_series(rows, g, xkey, xs) if exp == kick_probe.NAME else pos[0]
            line.plot(xs, row0, "o-", label=g)
            if g in margins:
                line.axvline(margins[g], ls="--", color=line.lines[-1].get_color(), lw=1)
            for xv, d in zip(xs, div[0], strict=True):
                if d > 0:
                    line.plot(xv, np.nanmax(row0[np.isfinite(row0)]) if np.isfinite(row0).any() else 0, "rx")
        line.set_yscale("log")
        line.set_xlabel(xkey + (f" ({ykey} = {ys[0]:g})" if ykey else ""))
        if exp == kick_probe.NAME:
            line.axhline(kick_probe.SUSTAINED_RATIO, color="k", lw=0.8, label="no decay")
            line.set_ylabel("decay ratio, late / early RMS (max of x, y)")
        else:
            line.set_ylabel("pos~ RMS [m]")
        line.set_title(("first row of each map" if maps else "each latency (x: unstable)")
                       + ("; dashed: predicted delay margins" if margins else ""))
        line.legend(fontsize=9)
        fig.suptitle(f"Robustness, {exp}, scenario {scenario} (x: unstable, o: a pose failsafe took over)",
                     fontsize=13)
        p = out / f"sweep_{exp if exp == kick_probe.NAME else by_name(exp).name}.png"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        paths.append(p)
    return paths


def run_sweep(schemes, experiments, x: str, y: str | None, seeds: int, base: str, scenario: str, out: Path,
              workers: int | None = None):
    """Fly every grid point not yet in out/results.jsonl (appending as flights finish); return
    (rows, xkey, xs, ykey, ys) with every row of the store."""
    load_impairment(base)   # a malformed file stops here, before anything flies
    xkey, xs = parse_dim(x)
    ykey, ys = parse_dim(y) if y else (None, np.array([0.0]))
    out.mkdir(parents=True, exist_ok=True)
    store = out / "results.jsonl"
    rows = [json.loads(line) for line in store.read_text().splitlines() if line.strip()] if store.exists() else []
    done = {_key(r["gains"], r["experiment"], r["seed"], r["point"]) for r in rows}
    points = [dict({xkey: float(v)}, **({ykey: float(w)} if ykey else {})) for w in ys for v in xs]
    jobs = [(g, e, s, p, base, scenario) for g in schemes for e in experiments for p in points
            for s in range(seeds) if _key(g, e, s, p) not in done]
    print(f"sweep: {len(jobs)} flights to fly ({len(done)} already in {store})", file=sys.stderr)
    if jobs:
        with flight_pool(workers) as pool, store.open("a") as f:
            # appended as they finish (a run stopped half way resumes from them); every reader keys rows by
            # their job, so the file's order is the only thing a pool, a cluster or a restart changes
            for row in tqdm(run_as_finished(pool, _fly, jobs), total=len(jobs), desc="flights", file=sys.stderr):
                rows.append(row)
                f.write(json.dumps(row) + "\n")
                f.flush()
    return rows, xkey, xs, ykey, ys


def threshold_lines(rows, schemes, experiments, xkey, xs, ykey, ys, scenario: str) -> list[str]:
    """Per experiment and scheme: where the RMS doubles and where flights go unstable, beside the
    stability tool's predicted delay margin when x is the mocap latency."""
    lines = []
    for exp in experiments:
        for g in schemes:
            pos, unstable, failsafe = summarize(rows, g, exp, xkey, xs, ykey, ys)
            dx, vx, fx = thresholds(xs, pos[0], unstable[0], failsafe[0])
            line = f"{exp:11s} {g:14s} {xkey}: RMS doubles at {dx:g}, unstable at {vx:g}, failsafe at {fx:g}"
            if ykey is not None:
                dy, vy, fy = thresholds(ys, pos[:, 0], unstable[:, 0], failsafe[:, 0])
                line += f"; {ykey}: RMS doubles at {dy:g}, unstable at {vy:g}, failsafe at {fy:g}"
            if xkey == "latency_s":
                line += f"; predicted delay margin {predicted_margin_s(g, scenario):.3f} s"
            lines.append(line)
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--schemes", default="ecpd_paper,grnn_stable", help="gain files, comma-separated")
    ap.add_argument("--experiments", default="lemniscate,circle",
                    help=f"trajectories, and/or {kick_probe.NAME!r} (the stability probe, tools.study.kick_probe)")
    ap.add_argument("--x", required=True, help="mocap.FIELD=lo:hi:n or =v1,v2,...")
    ap.add_argument("--y", help="a second dimension (a heat map)")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--base", default="clean_lab", help="impairment file the grid starts from")
    ap.add_argument("--scenario", default="lab")
    add_executor_args(ap)
    ap.add_argument("--out", default="results/sweep")
    args = ap.parse_args(argv)
    schemes, experiments = args.schemes.split(","), args.experiments.split(",")
    try:
        from sitl.vehicle_profile import load_profile
        check_trajectories([e for e in experiments if e != kick_probe.NAME],   # the probe hovers
                           load_profile("qball2").values["limits"], 35.0)
    except ValueError as e:
        raise SystemExit(f"sweep: {e}") from None
    out = Path(args.out)
    rows, xkey, xs, ykey, ys = run_sweep(schemes, experiments, args.x, args.y, args.seeds, args.base,
                                         args.scenario, out, workers_of(args))
    paths = draw(rows, schemes, experiments, xkey, xs, ykey, ys, args.scenario, out)
    print("\n".join(threshold_lines(rows, schemes, experiments, xkey, xs, ykey, ys, args.scenario)))
    print("maps: " + " ".join(str(p) for p in paths))
    return 0


if __name__ == "__main__":
    sys.exit(main())
