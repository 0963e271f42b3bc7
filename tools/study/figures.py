"""Paper-style figures (Figs 4-9): 3-D path, errors against time, F and tau against time."""
from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; no display on these machines
import matplotlib.pyplot as plt  # noqa: E402

from tools.flights.batch_flight import FlightResult  # noqa: E402


def _label(r: FlightResult) -> str:
    return f"{r.law_name.upper()} ({r.gain_set})"


def path_3d(results: list[FlightResult], title: str, out: Path) -> None:
    fig = plt.figure(figsize=(6.5, 5.5))
    ax = fig.add_subplot(projection="3d")
    ref = results[0]
    ax.plot(ref.column("x_d"), ref.column("y_d"), ref.column("z_d"), "k--", lw=1.2, label="reference")
    for r in results:
        ax.plot(r.column("x"), r.column("y"), r.column("z"), lw=0.9, label=_label(r))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title(title)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)


def _panels(results: list[FlightResult], series, ylabels, title: str, out: Path) -> None:
    """Four stacked panels against time; series(r) gives the four arrays of one run."""
    fig, axes = plt.subplots(4, 1, figsize=(7.5, 8), sharex=True)
    for r in results:
        t = r.column("t")
        for ax, y in zip(axes, series(r), strict=True):
            ax.plot(t, y, lw=0.8, label=_label(r))
    for ax, name in zip(axes, ylabels, strict=True):
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    axes[0].set_title(title)
    axes[0].legend(fontsize=7)
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)


def _errors(r: FlightResult):
    dpsi = (r.column("psi") - r.column("psi_d") + math.pi) % (2 * math.pi) - math.pi
    return [r.column(a) - r.column(a + "_d") for a in "xyz"] + [dpsi * 180 / math.pi]


def errors(results: list[FlightResult], title: str, out: Path) -> None:
    _panels(results, _errors, ("x~ [m]", "y~ [m]", "z~ [m]", "psi~ [deg]"), title, out)


def controls(results: list[FlightResult], title: str, out: Path) -> None:
    _panels(results, lambda r: [r.column(k) for k in ("F", "tau_x", "tau_y", "tau_z")],
            ("F [N]", "tau_x [N m]", "tau_y [N m]", "tau_z [N m]"), title, out)


def write_all(results: list[FlightResult], experiment: str, scenario: str, out_dir: Path) -> list[Path]:
    """The three figures of one experiment; returns their paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    title = f"{experiment}, scenario {scenario}, seed {results[0].setup.seed}"
    paths = [out_dir / f"{experiment}_path.png", out_dir / f"{experiment}_errors.png",
             out_dir / f"{experiment}_controls.png"]
    path_3d(results, title, paths[0])
    errors(results, title, paths[1])
    controls(results, title, paths[2])
    return paths
