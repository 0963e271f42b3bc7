"""The experiment and benchmark commands, run as a user runs them (the tuners: tests/test_tuners_cli.py)."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, cwd=cwd, timeout=300)


def test_experiment_prints_the_table_beside_the_paper_and_writes_results(tmp_path):
    p = run("tools.study.experiment", "--experiments", "lemniscate", "--seeds", "2", "--out", str(tmp_path),
            "--gains", "ecpd_paper", "--gains", "grnn_stable", "--workers", "1")
    assert p.returncode == 0, p.stderr
    out = p.stdout
    assert "Experiment lemniscate - scenario lab" in out
    assert "ECPD:ecpd_paper" in out and "GRNN:grnn_stable" in out
    assert "0.0981" in out and "0.0480" in out          # the paper's Table 1 beside ours
    assert "P_imp% vs ECPD:ecpd_paper" in out
    rows = json.loads((tmp_path / "results.json").read_text())
    assert len(rows) == 4 and {r["seed"] for r in rows} == {0, 1}
    assert {r["gain_set"] for r in rows} == {"ecpd_paper", "grnn_stable"}
    for r in rows:
        assert not r["diverged"] and 0 < r["x"] < 0.2
    # the printed means are the means of the written runs
    for scheme in ("ECPD:ecpd_paper", "GRNN:grnn_stable"):
        mean_x = np.mean([r["x"] for r in rows if r["scheme"] == scheme])
        assert f"{mean_x:.4f}" in out
    assert (tmp_path / "results.csv").read_text().count("\n") == 5
    # two seeds: paired by seed, GRNN better on both, yet no test can call two draws clear
    assert "ranking by pos~ (each against the next, paired by seed" in out
    assert "GRNN:grnn_stable ~ ECPD:ecpd_paper (2:0 draws" in out
    for name in ("path", "errors", "controls"):
        png = tmp_path / f"lemniscate_{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_experiment_reports_the_loss_of_the_printed_gains(tmp_path):
    """(66) as printed loses the circle (this seed's flight diverges; with the plan started 0.74 s earlier it came
    down on the floor instead): the run is counted as failed, by what ended it, and scores nothing."""
    p = run("tools.study.experiment", "--experiments", "circle", "--gains", "ecpd_paper", "--gains", "grnn_paper",
            "--no-figures", "--workers", "1", "--out", str(tmp_path))
    assert p.returncode == 0, p.stderr
    assert "GRNN:grnn_paper: 1 of 1 runs failed: 1 diverged, 0 ended by the pose's LAND failsafe, 0 by the " \
           "floor contact's" in p.stdout
    rows = json.loads((tmp_path / "results.json").read_text())
    assert [r["x"] for r in rows if r["gain_set"] == "grnn_paper"] == [None]


def test_experiment_refuses_a_bad_gain_file(tmp_path):
    bad = tmp_path / "g.toml"
    bad.write_text('law = "ecpd"\nname = "x"\nsource = "t"\nk_u = [1.0, 1.0, 1.0, 1.0]\n'
                   'k_p = [1.0, 1.0, 1.0, nan]\nk_d = [1.0, 1.0, 1.0, 1.0]\n')
    p = run("tools.study.experiment", "--gains", str(bad), "--out", str(tmp_path))
    assert p.returncode == 2
    assert f"{bad}: k_p[3] is not finite" in p.stderr


def test_benchmark_reports_median_and_real_time_factor():
    p = run("tools.bench.bench_batch", "--runs", "5", "--duration", "5")
    assert p.returncode == 0, p.stderr
    assert "median of 5:" in p.stdout and "real-time factor" in p.stdout


def test_batch_digest_repeats_and_names_a_flight_that_changed(tmp_path, capsys):
    from tools.bench import batch_digest

    out = tmp_path / "digest.txt"
    assert batch_digest.main(["--limit", "2", "--out", str(out)]) == 0
    lines = out.read_text().splitlines()
    assert len(lines) == 3 and lines[-1].startswith("TOTAL 2 ")
    assert lines[0].split()[1] == "lab" and lines[0].split()[3] == "lemniscate"
    assert lines[0].split()[-1] != lines[1].split()[-1]   # two flights, two hashes
    capsys.readouterr()
    assert batch_digest.main(["--limit", "2", "--compare", str(out)]) == 0   # flown again: the same bits
    assert "0 of 2 flights differ" in capsys.readouterr().err
    case, h = lines[1].rsplit(" ", 1)
    out.write_text("\n".join([lines[0], f"{case} {'0' * len(h)}", lines[2]]) + "\n")
    assert batch_digest.main(["--limit", "2", "--compare", str(out)]) == 1
    err = capsys.readouterr().err
    assert f"differs: {case}: {'0' * len(h)} -> {h}" in err and "1 of 2 flights differ" in err


def test_monte_carlo_reports_95_percent_intervals_that_match_the_runs(tmp_path):
    from scipy import stats

    p = run("tools.study.experiment", "--experiments", "circle", "--seeds", "3", "--no-figures", "--workers", "2",
            "--duration", "12", "--out", str(tmp_path))
    assert p.returncode == 0, p.stderr
    rows = json.loads((tmp_path / "results.json").read_text())
    assert len(rows) == 4 * 3 and {r["law"] for r in rows} == {"ecpd", "amrc", "annc", "grnn"}
    assert "mean ± 95 % CI over 3 seeds" in p.stdout
    for scheme in {r["scheme"] for r in rows}:
        x = np.array([r["x"] for r in rows if r["scheme"] == scheme])
        half = stats.t.ppf(0.975, 2) * x.std(ddof=1) / np.sqrt(3)
        assert f"{x.mean():.4f}±{half:.4f}" in p.stdout
        assert len(set(x)) == 3          # the seeds really vary the runs


@pytest.mark.slow   # minutes of batch flights on both cores: by hand, with the report it checks
def test_report_leads_with_the_claims_regenerates_everything_and_repeats_itself(tmp_path):
    args = ["--seeds", "2", "--draws", "3", "--sensitivity-seeds", "1", "--map-seeds", "1", "--probe-seeds", "1",
            "--domain-seeds", "2", "--map-x", "mocap.latency_s=0:0.15:4", "--map-y", "mocap.loss=0:0.3:3"]
    p = run("tools.study.report", *args, "--out", str(tmp_path))
    assert p.returncode == 0, p.stderr
    md = (tmp_path / "REPRODUCTION.md").read_text()
    again = run("tools.study.report", *args, "--out", str(tmp_path / "again"))
    assert again.returncode == 0, again.stderr
    assert (tmp_path / "again" / "REPRODUCTION.md").read_text() == md      # the same command, the same report
    sections = [line for line in md.splitlines() if line.startswith("## ")]
    assert sections[0] == "## The paper's claims, measured"
    for needle in ("| GRNN has the smallest x~, y~, z~, psi~", "| ECPD has the largest position error",
                   "one rule, like for like: `ecpd_rule`, `amrc_embedded_rule`", "the network is what improves",
                   "### Control effort", "### Margins", "| `amrc_rule` |", "**holds", "Rankings by pos~"):
        assert needle in md, needle
    # The mass-mismatch variants: with the firmware's own mass ECPD's integrator-less climb loop does not
    # sag, so GRNN has next to nothing to improve in z (the full report: +5 % and -154 %); 8 % heavier, ECPD
    # sags and GRNN's z P_imp is large on both experiments.
    mass_rows = md.split("(`plant.mass_scale`)")[1].split("\n\n")[1].splitlines()[2:]
    z = {row.split("|")[1].strip(" *"): (float(row.split("|")[4]), float(row.split("|")[8])) for row in mass_rows}
    assert max(z["1.0"]) < 20 and min(z["1.08"]) > 80, z
    for needle in ("## The printed gain sets", "## Every scheme tuned by the same rule", "## Stability analysis",
                   "## What sets GRNN's P_imp% (measured)", "## Robustness to the timing of a real lab",
                   "## Where each scheme's lead ends", "#### mocap latency [ms]", "| `pid_rule` |",
                   "the network adds more than integral action",
                   "| `grnn_rule` | lemniscate |", "kick probe: stability lost at", "- lemniscate x~: ", "paper 51.1 %",
                   "`grnn_paper` 2 of 2 per experiment", "Ranking by pos~", "| paper GRNN |", "(51)"):
        assert needle in md, needle
    for sub in ("printed", "tuned"):
        for exp in ("lemniscate", "circle"):
            assert (tmp_path / "figures" / sub / f"{exp}_errors.png").read_bytes()[:4] == b"\x89PNG"
    for name in ("sweep_lemniscate", "sweep_circle", "sweep_kick"):
        assert (tmp_path / "figures" / "robustness" / f"{name}.png").read_bytes()[:4] == b"\x89PNG"
    # The probe's measured loss of stability is within 20 % of the predicted margin for the normalized schemes
    # (tests/test_stability.py checks them too); the direct laws' rows are reported, not held to it.
    probe = md.split("kick probe: stability lost at")[1].split("![")[0]
    probe_rows = [r for r in probe.splitlines() if r.startswith("| `")]
    assert len(probe_rows) == 4, probe_rows
    for r in probe_rows:
        if r.startswith(("| `ecpd_", "| `grnn_")):
            assert abs(float(r.split("|")[4].strip(" %+"))) <= 20, r


def test_every_installed_program_answers_help():
    """Each [project.scripts] entry point imports and prints its usage (a bad help string crashed one)."""
    import importlib
    import tomllib

    from tests.sitl_harness import ROOT

    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert len(scripts) >= 20
    for name, target in scripts.items():
        module, func = target.split(":")
        main = getattr(importlib.import_module(module), func)
        with pytest.raises(SystemExit) as done:
            main(["--help"])
        assert done.value.code == 0, name


def test_compile_venv_skips_only_what_no_process_imports(tmp_path):
    from tools.compile_venv import SKIPPED, main
    sp = "/x/.venv/lib/python3.11/site-packages/"
    for kept in ("pymavlink/dialects/v20/ardupilotmega.py", "pymavlink/dialects/v10/ardupilotmega.py",
                 "pymavlink/dialects/v20/common.py", "pymavlink/dialects/v20/__init__.py", "pymavlink/mavutil.py",
                 "pymavlink/dialects/v10/all.py", "numpy/testing/__init__.py", "scipy/signal/_ltisys.py",
                 "_pytest/main.py"):
        assert not SKIPPED.search(sp + kept), kept
    for skipped in ("pymavlink/dialects/v20/all.py", "pymavlink/dialects/v10/storm32.py",
                    "scipy/optimize/tests/test_minimize.py", "numba/tests/test_x.py", "pip/_internal/main.py",
                    "setuptools/dist.py"):
        assert SKIPPED.search(sp + skipped), skipped
    # a tree with one good and one broken module: compiled where it can be, the failure reported
    lib = tmp_path / "venv" / "lib" / "python3.11" / "site-packages"
    lib.mkdir(parents=True)
    (lib / "good.py").write_text("X = 1\n")
    assert main([str(tmp_path / "venv"), "--no-project"]) == 0 and list((lib / "__pycache__").glob("good.*.pyc"))
    (lib / "bad.py").write_text("def (:\n")
    assert main([str(tmp_path / "venv"), "--no-project"]) == 1
    assert main([str(tmp_path / "nothing")]) == 2


def test_the_programs_import_nothing_the_venv_compile_skips():
    # A skipped module still imports, compiled from source in memory each time: mavutil's unconditional
    # import of the v1 `all` dialect and its default MAVLINK_DIALECT=all cost every MAVLink program 1 s so.
    from tools.compile_venv import SKIPPED
    from tools.flights.live_experiment import ROOT
    programs = ("outer_loop.main", "sitl.main", "bridge.lab.vision_forwarder", "bridge.lab.telemetry_bridge",
                "bridge.lab.mavlink_impairment_proxy", "tools.flights.live_experiment")
    code = (f"import sys; import {', '.join(programs)}\n"
            "for m in list(sys.modules.values()): print(getattr(m, '__file__', None) or '')")
    env = {k: v for k, v in os.environ.items() if k not in ("MAVLINK_DIALECT", "MAVLINK20")}
    files = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True,
                           check=True).stdout.split()
    assert any(f.endswith("mavutil.py") for f in files)
    loaded = [f for f in files if SKIPPED.search(f)]
    assert not loaded, loaded


def test_experiment_on_the_arducopter_profile_runs_as_written(tmp_path):
    """The rate and the gain sets come from the vehicle's profile: no --control-rate, no --gains."""
    p = run("tools.study.experiment", "--vehicle", "arducopter_quad", "--experiments", "lemniscate", "--no-figures",
            "--workers", "1", "--out", str(tmp_path))
    assert p.returncode == 0, p.stderr
    assert "ECPD:ecpd_arducopter" in p.stdout and "GRNN:grnn_arducopter" in p.stdout
    assert "AMRC" not in p.stdout   # not flown on this vehicle (its profile says why)
