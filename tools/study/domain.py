"""Where each scheme's lead ends: pos~ against one condition at a time, moved from the lab beyond the ensemble.

    python -m tools.study.domain [--seeds 6] [--out docs/figures/domain]

The claim table's verdicts are measured over the plant ensemble's ranges. Here
one condition at a time leaves the lab scenario and goes past them:

- the mocap latency, from the lab's to 80 ms;
- the trajectory's speed, half to 1.5 times the paper's (outer_loop.references.faster);
- a payload picked up at 15 s, and the flying mass, each up to 95 % of the
  profile's lift ceiling through the embedded climb loop (sitl.lift_limit: the
  normalized laws' limit, so that every scheme can fly every point);
- the rotors' bandwidth, a third of the profile's to the profile's own.

Every point flies every scheme on the same seeds (batch, the Exp. 1
lemniscate), so every comparison is paired by seed: per point each scheme's
mean pos~ with its 95 % t interval, and GRNN against each rival of a family
as the geometric mean of the per-seed ratios with its 95 % t interval
(tools.study.paired.compare). GRNN "leads clearly" at a point when that
interval lies below 1 against every rival of the family. These intervals are
per point and not corrected for the many points: curves to read, not
verdicts (those are the claim table's).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sitl.lift_limit import lift_ceiling_n
from sitl.scenario import Scenario, load_scenario
from sitl.vehicle_profile import load_profile
from tools.flights.metrics import mean_ci95
from tools.study.executor import add_executor_args, workers_of
from tools.study.paired import compare

EXPERIMENT = "lemniscate"
SCHEMES = ("ecpd_rule", "amrc_rule", "annc_rule", "grnn_rule", "amrc_embedded_rule", "annc_embedded_rule",
           "pid_rule")
FAMILIES = (("one tuning rule", ("ecpd_rule", "amrc_rule", "annc_rule", "grnn_rule")),
            ("one rule, like for like", ("ecpd_rule", "amrc_embedded_rule", "annc_embedded_rule", "grnn_rule")),
            ("GRNN against the PID", ("pid_rule", "grnn_rule")))
GRNN = "grnn_rule"
LATENCY_MAX_S = 0.080
SPEEDS = (0.5, 0.75, 1.0, 1.25, 1.5)
LIFT_FRACTION = 0.95       # of the lift ceiling: at the ceiling itself the vehicle cannot hold
PAYLOAD_TIME_S = 15.0
ROTOR_BANDWIDTH_MIN = 1.0 / 3.0
MASS_SCALE_MIN = 0.96      # the lab ensemble's lightest
POINTS = 5


@dataclass(frozen=True)
class Point:
    value: float
    scenario: Scenario
    experiment: str


@dataclass(frozen=True)
class Dimension:
    key: str
    title: str      # what moves, with its unit
    unit: str       # how a value is written: a format with {v}
    points: tuple
    ensemble_key: str = ""   # the scenario key an ensemble range draws, if one does
    fixed: str = ""          # what it is in every draw otherwise
    shown: float = 1.0       # a value is written (and drawn) times this: the latency in ms

    def text(self, v: float) -> str:
        return self.unit.format(v=v * self.shown)


def dimensions(scenario: str = "lab", vehicle: str = "qball2") -> list[Dimension]:
    """The five conditions and their points, each range read from the scenario and the vehicle profile."""
    sc, profile = load_scenario(scenario), load_profile(vehicle)
    plant = sc.plant(profile)
    ceiling, _ = lift_ceiling_n(profile.embedded(), plant, through_climb_loop=True)
    heaviest = LIFT_FRACTION * ceiling / plant.gravity_m_s2
    scale = sc.values["plant"]["mass_scale"]
    mass_per_scale = plant.mass_kg / scale
    lat0 = sc.mocap["latency_s"]

    def pts(values, field=None, extra=None):
        """A point per value: the scenario with `field` (and `extra`) changed, or, without a field, the
        trajectory that many times as fast."""
        return tuple(Point(float(v), sc.with_changes({field: float(v), **(extra or {})}) if field else sc,
                           EXPERIMENT if field or v == 1.0 else f"{EXPERIMENT}@{v:g}x") for v in values)

    return [
        Dimension("latency", "mocap latency [ms]", "{v:.0f} ms",
                  pts(np.linspace(lat0, LATENCY_MAX_S, POINTS), "mocap.latency_s"), "mocap.latency_s", shown=1e3),
        Dimension("speed", "trajectory speed [x the paper's]", "{v:g}x", pts(SPEEDS), fixed="the paper's speed"),
        Dimension("payload", f"payload picked up at {PAYLOAD_TIME_S:g} s [kg]", "{v:.2f} kg",
                  pts(np.linspace(0.0, heaviest - plant.mass_kg, POINTS), "payload.added_mass_kg",
                      {"payload.time_s": PAYLOAD_TIME_S}), fixed="no payload"),
        Dimension("mass", "flying mass [x the firmware's]", "x{v:.2f}",
                  pts(np.linspace(MASS_SCALE_MIN, heaviest / mass_per_scale, POINTS), "plant.mass_scale"),
                  "plant.mass_scale"),
        Dimension("rotor_bandwidth", "rotor bandwidth [x the profile's]", "x{v:.2f}",
                  pts(np.linspace(ROTOR_BANDWIDTH_MIN, 1.0, POINTS), "plant.rotor_bandwidth_scale"),
                  "plant.rotor_bandwidth_scale"),
    ]


def tested_ranges(ensemble, dims: list[Dimension]) -> str:
    """What the ensemble's draws span along each condition: the range the claim table's verdicts hold in."""
    ranges = {k: r for r in ensemble.ranges for k in r.keys}
    parts = []
    for d in dims:
        r = ranges.get(d.ensemble_key)
        if r is not None:
            parts.append(f"{d.title.split(' [')[0]} {d.text(r.low)} to {d.text(r.high)}")
        else:
            parts.append(d.fixed or f"{d.title.split(' [')[0]} as in `{ensemble.base.name}`")
    return ", ".join(parts)


def _point_key(p: Point) -> str:
    """Points that fly the same scenario and trajectory are flown once."""
    return json.dumps([p.experiment, p.scenario.values], sort_keys=True, default=list)


def fly_all(dims: list[Dimension], seeds: int, workers=None, progress=False) -> dict:
    """(point key, gain set) -> pos~ per seed (inf where the run failed)."""
    from tools.study.experiment import run_jobs, scheme_of

    schemes = [scheme_of(g) for g in SCHEMES]
    unique = {}
    for d in dims:
        for p in d.points:
            unique.setdefault(_point_key(p), p)
    jobs, keys = [], []
    for k, p in unique.items():
        for s in schemes:
            for seed in range(seeds):
                jobs.append((p.experiment, s, seed, "qball2", p.scenario, {}))
                keys.append((k, s.gain_set))
    rows = run_jobs(jobs, progress=progress, workers=workers)
    out: dict = {}
    for key, row in zip(keys, rows, strict=True):   # a failed run's pos~ is inf (metrics.tracking_rms)
        out.setdefault(key, []).append(row["pos"])
    return {k: np.array(v) for k, v in out.items()}


def leads(c) -> bool:
    """GRNN (a) clearly ahead of a rival (b) at a point: it flew every seed, and the rival failed every one or the
    interval of the per-seed ratio over the seeds both flew lies below 1."""
    return c.a_failed == 0 and (c.hi < 1.0 if math.isfinite(c.ratio) else c.b_failed > 0)


def lead(scores: dict, point: Point, rivals: tuple[str, ...]):
    """GRNN against each rival at a point: [(rival, Paired)], and whether it leads every one clearly."""
    k = _point_key(point)
    pairs = [(r, compare(scores[(k, GRNN)], scores[(k, r)])) for r in rivals if r != GRNN]
    return pairs, all(leads(c) for _, c in pairs)


def _pair_text(rival: str, c) -> str:
    failed = "".join(f", {who} failed {k}" for who, k in (("GRNN", c.a_failed), (rival, c.b_failed)) if k)
    ratio = f"{c.ratio:.2f} [{c.lo:.2f}, {c.hi:.2f}]" if math.isfinite(c.ratio) else "no seed both flew"
    return f"GRNN/{rival} {ratio}{failed}"


def _range_text(dim: Dimension, held: list[bool]) -> str:
    vals = [p.value for p in dim.points]
    fmt = dim.text
    if all(held):
        return f"at every point ({fmt(vals[0])} to {fmt(vals[-1])})"
    if not any(held):
        return "at no point"
    return "at " + ", ".join(fmt(v) for v, h in zip(vals, held, strict=True) if h) + \
        " (not at " + ", ".join(fmt(v) for v, h in zip(vals, held, strict=True) if not h) + ")"


def report_lines(scores: dict, dims: list[Dimension], figs: Path, out: Path, seeds: int) -> list[str]:
    """Per condition a table and a figure, and the range over which GRNN's lead is clear, per family."""
    paths = draw(scores, dims, figs)
    lines = [f"One condition at a time leaves the lab scenario and goes past the ensemble's ranges "
             f"(`python -m tools.study.domain --seeds {seeds}`, flown inside this report): the mocap latency to "
             f"{LATENCY_MAX_S * 1e3:g} ms, the trajectory's speed to {SPEEDS[-1]:g} times the paper's, a payload "
             f"picked up at {PAYLOAD_TIME_S:g} s and the flying mass each to {LIFT_FRACTION * 100:g} % of the "
             "lift ceiling of the embedded climb loop (sitl.lift_limit), the rotors' bandwidth from "
             f"{ROTOR_BANDWIDTH_MIN:.2f} of the profile's. Each point flies every set on the same {seeds} seeds "
             f"of the {EXPERIMENT}; a cell is the mean pos~ [m] ± 95 % t interval. GRNN leads clearly at a point "
             "when the 95 % t interval of its paired per-seed ratio (geometric mean) lies below 1 against every "
             "rival of the family; those intervals are per point, not corrected for the many points: curves to "
             "read, not verdicts (those are the claim table's).", ""]
    for d, path in zip(dims, paths, strict=True):
        lines += [f"#### {d.title}", "",
                  "| " + d.title + " | " + " | ".join(f"`{g}`" for g in SCHEMES) + " |",
                  "|" + "---|" * (1 + len(SCHEMES))]
        for p in d.points:
            k = _point_key(p)
            cells = []
            for g in SCHEMES:
                mean, half = mean_ci95(scores[(k, g)])
                cells.append("failed" if not math.isfinite(mean) else f"{mean:.4f} ± {half:.4f}")
            lines.append(f"| {d.text(p.value)} | " + " | ".join(cells) + " |")
        lines.append("")
        for fam, members in FAMILIES:
            held, worst = [], []
            for p in d.points:
                pairs, ok = lead(scores, p, members)
                held.append(ok)
                r, c = max(pairs, key=lambda rc: rc[1].hi if math.isfinite(rc[1].hi) else -math.inf)
                worst.append(f"{d.text(p.value)}: {_pair_text(r, c)}")
            lines.append(f"- {fam}: GRNN leads clearly {_range_text(d, held)}; its closest rival per point: "
                         + "; ".join(worst) + ".")
        lines += ["", f"![{path.stem}]({path.relative_to(out)})", ""]
    return lines


def draw(scores: dict, dims: list[Dimension], figs: Path) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figs.mkdir(parents=True, exist_ok=True)
    paths = []
    for d in dims:
        fig, ax = plt.subplots(figsize=(7.0, 4.2))
        xs = np.array([p.value * d.shown for p in d.points])
        for g in SCHEMES:
            ms = [mean_ci95(scores[(_point_key(p), g)]) for p in d.points]
            mean = np.array([m for m, _ in ms])
            half = np.array([h for _, h in ms])
            ok = np.isfinite(mean)
            ax.errorbar(xs[ok], mean[ok], yerr=half[ok], marker="o", ms=3, capsize=3, lw=1.0,
                        ls="-" if g in FAMILIES[0][1] else "--", label=g)
        ax.set_xlabel(d.title)
        ax.set_ylabel("pos~ RMS over 10-35 s [m]")
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
        fig.tight_layout()
        path = figs / f"domain_{d.key}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        paths.append(path)
    return paths


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--scenario", default="lab")
    ap.add_argument("--out", default="results/domain", help="directory for the figures and domain.md")
    add_executor_args(ap)
    args = ap.parse_args(argv)
    dims = dimensions(args.scenario)
    scores = fly_all(dims, args.seeds, workers_of(args), progress=True)
    out = Path(args.out)
    lines = report_lines(scores, dims, out, out, args.seeds)
    (out / "domain.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
