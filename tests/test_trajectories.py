"""Trajectories as data: the paper's presets, trajectory files (harmonics, waypoints, CSV), their checks, and a
custom file flown in batch and live from the command line."""
from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from outer_loop.references import (TrajectoryError, by_name, check_feasible, circle, lemniscate,
                                   load_trajectory)
from sitl.vehicle_profile import load_profile
from outer_loop.flight_log import COL, PHASES, read_log
from tests.sitl_harness import ROOT
from tools.flights.lockstep import LockstepFlight

LIMITS = load_profile("qball2").values["limits"]

SQUARE = """name = "rounded_square"
origin = [0.0, 0.0, 0.0, 0.0]
[[waypoint]]
t_s = 0.0
position = [0.0, 0.0, 1.0, 0.0]
[[waypoint]]
t_s = 3.0
position = [0.4, 0.3, 1.0, 0.0]
[[waypoint]]
t_s = 6.0
position = [0.0, 0.6, 1.2, 0.5]
[[waypoint]]
t_s = 9.0
position = [0.0, 0.0, 1.0, 0.0]
"""


def test_the_presets_are_the_papers_lissajous_forms():
    for t in np.linspace(0.0, 40.0, 97):
        r = lemniscate().sample(t)
        assert r[0] == pytest.approx(0.5 * math.sin(math.pi / 2 * t), abs=1e-12)
        assert r[1] == pytest.approx(math.cos(math.pi / 4 * t), abs=1e-12)
        assert r[8] == pytest.approx(-0.5 * (math.pi / 2) ** 2 * math.sin(math.pi / 2 * t), abs=1e-12)
        c = circle().sample(t)
        assert c[5] == pytest.approx(-0.75 * 2 * math.pi / 5 * math.sin(2 * math.pi / 5 * t), abs=1e-12)
        assert r[2] == c[2] == 1.0


def test_a_harmonic_file_is_the_same_reference_as_the_preset(tmp_path):
    f = tmp_path / "lem.toml"
    f.write_text('origin = [0.0, 0.0, 1.0, 0.0]\n'
                 '[[harmonic]]\naxis = "x"\namplitude = 0.5\nperiod_s = 4.0\nphase_rad = 0.0\n'
                 '[[harmonic]]\naxis = "y"\namplitude = 1.0\nperiod_s = 8.0\nphase_rad = 1.5707963267948966\n')
    ref = by_name(str(f))
    assert ref.name == "lem"
    for t in np.linspace(0.0, 35.0, 71):
        assert np.allclose(ref.sample(t), lemniscate().sample(t), atol=1e-12)


def test_waypoints_are_passed_through_smoothly_and_held_at_the_ends(tmp_path):
    f = tmp_path / "square.toml"
    f.write_text(SQUARE)
    ref = load_trajectory(f)
    for t, p in ((0.0, [0, 0, 1, 0]), (3.0, [0.4, 0.3, 1, 0]), (6.0, [0, 0.6, 1.2, 0.5]), (9.0, [0, 0, 1, 0])):
        assert np.allclose(ref.sample(t)[0:4], p, atol=1e-12)
    assert np.allclose(ref.sample(0.0)[4:8], 0.0) and np.allclose(ref.sample(9.0 - 1e-9)[4:8], 0.0, atol=1e-6)
    assert np.allclose(ref.sample(20.0), ref.sample(9.0) * np.r_[np.ones(4), np.zeros(8)])   # held, at rest
    # velocity and acceleration are the position's derivatives
    h, t = 1e-5, 4.2
    d = (ref.sample(t + h) - ref.sample(t - h)) / (2 * h)
    assert np.allclose(d[0:8], ref.sample(t)[4:12], atol=1e-5)


def test_a_csv_with_or_without_velocities_is_a_trajectory(tmp_path):
    t = np.linspace(0.0, 10.0, 41)
    x, vx = 0.3 * np.sin(0.5 * t), 0.15 * np.cos(0.5 * t)
    rows = "\n".join(f"{a},{b},0,1,0,{c},0,0,0" for a, b, c in zip(t, x, vx, strict=True))
    with_v = tmp_path / "with_v.csv"
    with_v.write_text("t_s,x_m,y_m,z_m,psi_rad,vx_m_s,vy_m_s,vz_m_s,psidot_rad_s\n" + rows + "\n")
    ref = by_name(str(with_v))
    assert ref.sample(5.0)[0] == pytest.approx(0.3 * math.sin(2.5), abs=1e-6)
    assert ref.sample(5.0)[4] == pytest.approx(0.15 * math.cos(2.5), abs=1e-4)
    plain = tmp_path / "plain.csv"
    plain.write_text("t_s,x_m,y_m,z_m,psi_rad\n" + "\n".join(f"{a},{b},0,1,0" for a, b in zip(t, x, strict=True)) + "\n")
    assert by_name(str(plain)).sample(5.0)[0] == pytest.approx(0.3 * math.sin(2.5), abs=1e-4)


@pytest.mark.parametrize("text, why", [
    ("origin = [0.0, 0.0, 1.0]\n", "origin: expected 4 numbers"),
    ("origin = [0, 0, 1, 0]\nspeed = 3\n", "unknown key 'speed'"),
    ('origin = [0, 0, 1, 0]\n[[harmonic]]\naxis = "w"\namplitude = 1\nperiod_s = 2\n', "harmonic[0].axis"),
    ('origin = [0, 0, 1, 0]\n[[harmonic]]\naxis = "x"\namplitude = 1\nperiod_s = 0\n', "period_s: must be positive"),
    ('origin = [0, 0, 0, 0]\n[[waypoint]]\nt_s = 1\nposition = [0, 0, 1, 0]\n'
     '[[waypoint]]\nt_s = 1\nposition = [1, 0, 1, 0]\n', "times must increase"),
    ('origin = [0, 0, 0, 0]\n[[waypoint]]\nt_s = 0\nposition = [0, 0, 1, 0]\n', "at least two points"),
    ('origin = [0, 0, 0, 0]\n[[waypoint]]\nt_s = 0\nposition = [0, 0, 1, 0]\n'
     '[[waypoint]]\nt_s = 5\nposition = [500, 0, 1, 0]\n', "from the origin"),
    ('origin = [0, 0, 1, 0]\ncsv = "missing.csv"\n', "missing.csv"),
    ("origin = [0, 0, 1, nan]\n", "finite number"),
])
def test_a_bad_trajectory_file_is_refused_naming_the_field(tmp_path, text, why):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(TrajectoryError, match=why.replace("[", r"\[").replace("]", r"\]")):
        by_name(str(f))


def test_an_unknown_name_says_what_is_known():
    with pytest.raises(ValueError, match="lemniscate"):
        by_name("figure_nine")


def _fast_circle(tmp_path):
    f = tmp_path / "fast_circle.toml"
    f.write_text('origin = [0.0, 0.0, 1.0, 0.0]\n'
                 '[[harmonic]]\naxis = "x"\namplitude = 2.0\nperiod_s = 2.0\nphase_rad = 0.0\n'
                 '[[harmonic]]\naxis = "y"\namplitude = 2.0\nperiod_s = 2.0\nphase_rad = 1.5707963267948966\n')
    return f


def test_feasibility_is_checked_against_the_vehicles_limits(tmp_path):
    check_feasible(lemniscate(), LIMITS, 35.0)
    check_feasible(circle(), load_profile("arducopter_quad").values["limits"], 35.0)
    with pytest.raises(TrajectoryError, match="needs a tilt of"):
        check_feasible(by_name(str(_fast_circle(tmp_path))), LIMITS, 35.0)


def _run(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def test_a_custom_trajectory_file_flies_in_batch_without_paper_columns_and_an_impossible_one_is_refused(tmp_path):
    f = tmp_path / "square.toml"
    f.write_text(SQUARE)
    r = _run("tools.study.experiment", "--experiments", str(f), "--gains", "ecpd_paper", "--gains", "grnn_stable",
             "--duration", "12", "--no-figures", "--workers", "1", "--out", str(tmp_path / "out"))
    assert r.returncode == 0, r.stderr
    assert f"Experiment {f}" in r.stdout and "ranking by pos~" in r.stdout
    assert "paper ECPD" not in r.stdout and "paper's P_imp%" not in r.stdout   # the paper has no table for it
    bad = _run("tools.study.experiment", "--experiments", str(_fast_circle(tmp_path)), "--no-figures",
               "--out", str(tmp_path / "bad"))
    assert bad.returncode == 2 and "needs a tilt of" in bad.stderr


def test_a_custom_trajectory_file_flies_live_and_an_impossible_one_is_refused_before_arming(tmp_path):
    """outer-loop's own flags (parsed by its parser) against sitl, in lockstep (tools.flights.lockstep): the file's
    trajectory is the one flown; an infeasible one is refused before anything is armed."""
    f = tmp_path / "square.toml"
    f.write_text(SQUARE)
    common = ("--scheme", "ecpd", "--settle", "1")
    bad = LockstepFlight((), (*common, "--trajectory", str(_fast_circle(tmp_path)), "--log", str(tmp_path / "bad.qblog")))
    refused = bad.fly()
    assert refused["returncode"] == 2 and "needs a tilt of" in refused["stderr"], refused["stderr"]
    assert not bad.sitl.sim.autopilot.armed and bad.sitl.sim.autopilot.counters["setpoints"] == 0
    ok = LockstepFlight((), (*common, "--trajectory", str(f), "--duration", "4", "--log", str(tmp_path / "ok.qblog")))
    flown = ok.fly()
    assert flown["returncode"] == 0, flown["stderr"]
    assert "rounded_square" in flown["stdout"]
    meta, log = read_log(flown["log"])
    track = log[log[:, COL["phase"]] == PHASES.index("track")]
    ref = load_trajectory(f)
    t = track[:, COL["t_traj"]]
    expected = np.array([ref.sample(ti)[0:4] for ti in t])
    assert meta["trajectory"] == "rounded_square" and len(t) > 1000
    assert np.abs(track[:, [COL["x_d"], COL["y_d"], COL["z_d"], COL["psi_d"]]] - expected).max() < 1e-9


def test_the_stability_tool_checks_trajectories_against_the_vehicle_too(tmp_path):
    ok = _run("tools.study.stability", "--gains", "ecpd_paper", "--trajectory", "lemniscate")
    assert ok.returncode == 0 and "trajectory lemniscate: within qball2's limits" in ok.stdout, ok.stderr
    bad = _run("tools.study.stability", "--gains", "ecpd_paper", "--trajectory", str(_fast_circle(tmp_path)))
    assert bad.returncode == 1 and "needs a tilt of" in bad.stdout


def test_a_waypoint_can_carry_a_rest(tmp_path):
    """hold_s: the reference reaches the corner at t_s, stays there still for hold_s, then moves on, and never
    overshoots a corner (a corner given twice, the old way, drifted and overshot the last one by 14.7 cm)."""
    corners = [(0.0, [0.0, 0.0, 1.0, 0.0]), (4.0, [1.0, 0.0, 1.0, 0.0]), (10.0, [1.0, 1.0, 1.0, 0.0]),
               (16.0, [0.0, 1.0, 1.0, 0.0])]
    text = "".join(f"[[waypoint]]\nt_s = {t}\nposition = {p}\nhold_s = 2.0\n" for t, p in corners[:-1])
    text += f"[[waypoint]]\nt_s = {corners[-1][0]}\nposition = {corners[-1][1]}\n"
    path = tmp_path / "square.toml"
    path.write_text(text)
    ref = by_name(str(path))
    for t, p in corners[:-1]:
        for s in np.linspace(t, t + 2.0, 9):   # at the corner, still, for the whole rest
            r = ref.sample(float(s))
            assert np.allclose(r[0:4], p, atol=1e-12) and np.allclose(r[4:8], 0.0, atol=1e-12), (s, r)
    xs = np.array([ref.sample(float(s))[0:2] for s in np.linspace(0.0, 20.0, 2001)])
    assert xs.min() >= -1e-9 and xs.max() <= 1.0 + 1e-9   # inside the square: no overshoot anywhere
    assert ref.sample(5.0)[0] > 0.99 and ref.sample(9.0)[1] > 0.5   # it moved on after the rest
    with pytest.raises(ValueError, match="hold_s"):
        path.write_text(text.replace("hold_s = 2.0", "hold_s = 5.0", 1))
        by_name(str(path))


def test_a_faster_reference_is_the_same_path_at_that_speed(tmp_path):
    """by_name('<name>@<k>x') (outer_loop.references.faster): position at t/k is the original's at t, velocity k
    times, acceleration k^2 times; a spline file's too; a factor out of range is refused."""
    from outer_loop.references import faster

    square = tmp_path / "square.toml"
    square.write_text(SQUARE)
    for ref in (by_name("lemniscate"), load_trajectory(square)):
        fast = faster(ref, 1.5)
        for t in (0.0, 1.3, 2.9, 7.7):
            a, b = ref.sample(t), fast.sample(t / 1.5)
            assert b[0:4] == pytest.approx(a[0:4], abs=1e-12)
            assert b[4:8] == pytest.approx(1.5 * a[4:8], abs=1e-12)
            assert b[8:12] == pytest.approx(2.25 * a[8:12], abs=1e-12)
    assert by_name("circle@0.5x").name == "circle@0.5x"
    for bad in ("circle@0x", "circle@fastx", "circle@9x"):
        with pytest.raises(ValueError):
            by_name(bad)
