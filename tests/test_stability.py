"""The stability command's verdicts agree with batch simulation, for the printed and the stable gain sets
of every scheme, and for a variant of each that it calls unstable."""
from __future__ import annotations

import subprocess
import sys

import pytest

from bridge.config import load_toml
from outer_loop.laws import gains_path
from outer_loop.references import by_name
from sitl.scenario import load_scenario
from sitl.vehicle_profile import load_profile
from tools.flights.batch_flight import FlightSetup, fly
from tools.flights.metrics import position_error_rms, tracking_rms
from outer_loop.laws.grnn import condition_51
from tools.study.stability import is_stable, pade
from tools.study.tune import dump_gains

PROFILE, LAB = load_profile("qball2"), load_scenario("lab")
UNSETTLED_M = 1.0   # a run that does not diverge but whose position RMS exceeds this is a limit cycle, not tracking


def flies_stably(gains: str) -> bool:
    for exp in ("lemniscate", "circle"):
        r = fly(FlightSetup(PROFILE, LAB, gains, by_name(exp), seed=0))
        if r.diverged or position_error_rms(tracking_rms(r)) > UNSETTLED_M:
            return False
    return True


def variant(tmp_path, base: str, **changes) -> str:
    values = load_toml(gains_path(base))
    order = list(values)
    values.update(changes, name=f"{base}_variant")
    path = tmp_path / f"{base}_variant.toml"
    path.write_text(dump_gains(values, order))
    return str(path)


@pytest.mark.parametrize("gains, stable", [
    ("ecpd_paper", True), ("grnn_paper", False), ("grnn_stable", True),
    ("amrc_paper", True), ("amrc_rule", True), ("annc_paper", True), ("pid_base", True),
])
def test_verdict_of_named_gain_sets_matches_simulation(gains, stable):
    assert is_stable(gains) is stable
    assert flies_stably(gains) is stable


@pytest.mark.parametrize("base, changes", [
    ("ecpd_paper", {"k_p": [20.0, 20.0, 7.5, 3.0]}),
    ("amrc_paper", {"k_p": [80.0, 80.0, 6.5]}),
    ("annc_paper", {"k_v": 8.0}),
    ("annc_paper", {"k_v": 0.3}),
    ("pid_base", {"k_i": [10.0, 10.0, 2.0, 0.0]}),   # the integrator the linear model adds (a_int) destabilizes
])
def test_sets_it_calls_unstable_do_not_settle_in_simulation(tmp_path, base, changes):
    g = variant(tmp_path, base, **changes)
    assert not is_stable(g)
    assert not flies_stably(g)


def test_condition_51_fails_for_the_printed_gains_as_spec_says():
    assert condition_51(load_toml(gains_path("grnn_paper"))) == [False] * 4   # alpha = 3 gives -72 on x


def test_pade_matches_the_delay_at_low_frequency():
    import numpy as np

    num, den = pade(0.03)
    w = np.array([0.1, 1.0, 10.0])
    approx = num(1j * w) / den(1j * w)
    assert np.allclose(approx, np.exp(-1j * w * 0.03), atol=1e-6)


def test_command_prints_poles_margins_and_the_verdict():
    p = subprocess.run([sys.executable, "-m", "tools.study.stability", "--gains", "grnn_paper", "--gains", "ecpd_paper"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "GRNN:grnn_paper" in p.stdout and "verdict: UNSTABLE" in p.stdout and "verdict: stable" in p.stdout
    assert "delay margin" in p.stdout and "(51)" in p.stdout


@pytest.mark.parametrize("latency, w", [(0.012, 2.5), (0.15, 2.5), (0.3, 5.0)])
def test_sensing_model_matches_the_estimator_as_it_runs(latency, w):
    """The linear model of the estimator (Kalman filter + extrapolation, behind the delays) against the
    real estimator fed a sinusoid sampled at 30 Hz with the latency: the same gain and phase."""
    import numpy as np

    from outer_loop.estimator import PoseEstimator, estimator_output, load_estimator
    from tools.study.stability import Timing, estimator_sensing

    est = load_estimator()
    period, control = 1 / 30, 1 / 500
    pe, out = PoseEstimator(est), np.zeros(8)
    ts = np.arange(0.0, 40.0, control)
    frames = np.arange(0.0, 40.0, period)
    k, pos, vel = 0, [], []
    for t in ts:
        while k < len(frames) and frames[k] + latency <= t:
            pe.update(frames[k], np.array([np.sin(w * frames[k]), 0.0, 0.0, 0.0]))
            k += 1
        estimator_output(pe.mem, t, out)
        pos.append(out[0])
        vel.append(out[4])
    m = ts > 15.0
    basis = np.c_[np.sin(w * ts[m]), np.cos(w * ts[m])]

    def phasor(v):
        a, b = np.linalg.lstsq(basis, np.asarray(v)[m], rcond=None)[0]
        return complex(a, b)

    timing = Timing(latency, period, control, 1 / 500)
    # The model includes the command's half control period of hold; the estimator's output does not.
    hold = np.exp(1j * w * 0.5 * control)
    for sim, (a1, a0) in ((phasor(pos), (0.0, 1.0)), (phasor(vel), (1.0, 0.0))):
        model = estimator_sensing(timing, est.q[0], est.r[0], a1, a0).at(np.array([w]))[0] * hold
        assert abs(model - sim) < 0.02 * abs(sim), (sim, model)


@pytest.mark.parametrize("gains", ["ecpd_paper", "grnn_stable"])
def test_kick_probe_loses_stability_within_20_percent_of_the_predicted_delay_margin(gains):
    """Hover, one small push (tools.study.kick_probe): the oscillation decays at 0.8x the predicted x/y delay
    margin of added mocap latency and does not at 1.2x."""
    from bridge.impairment import load_impairment
    from tools.study import kick_probe
    from tools.study.sweep import predicted_margin_s

    margin = predicted_margin_s(gains, "lab")
    assert 0.035 < margin < 0.5
    ratios = {}
    for k in (0.8, 1.2):
        imp = load_impairment("clean_lab").with_mocap(latency_s=k * margin)
        r = fly(kick_probe.setup(PROFILE, LAB, gains, seed=0, impairment=imp))
        ratios[k] = max(kick_probe.decay_ratio(r, a) for a in ("x", "y"))
    assert ratios[0.8] < kick_probe.SUSTAINED_RATIO < ratios[1.2], ratios


def test_each_normalized_scheme_has_an_arducopter_gain_set_the_analysis_calls_stable_with_margin():
    from tools.study.stability import ACCEL_LIMIT_MARGIN_MIN, deciding, smallest_margin, verdicts

    for gains in ("ecpd_arducopter", "grnn_arducopter"):
        _, vs, _ = verdicts(gains, vehicle="arducopter_quad")
        assert all(v.stable for v in deciding(vs)), gains
        assert smallest_margin(vs) >= 0.035
        assert all(v.accel_limit_margin >= ACCEL_LIMIT_MARGIN_MIN for v in deciding(vs) if v.axis == "z")


def test_a_height_loop_that_a_slower_climb_shaping_destabilizes_is_called_unstable(tmp_path):
    """A stiff PD (large k_p, little k_d) is linearly stable on ArduCopter's climb path but goes unstable
    when its acceleration-limited shaping slows: a limit cycle once errors saturate it."""
    from outer_loop.laws import Law
    from tools.study.stability import ACCEL_LIMIT_MARGIN_MIN, verdicts

    import numpy as np

    text = gains_path("ecpd_arducopter").read_text()
    text = text.replace("k_p = [4.5, 3.0, 7.5, 3.0]", "k_p = [4.5, 3.0, 40.0, 3.0]")
    text = text.replace("k_d = [1.5, 1.5, 1.5, 1.5]", "k_d = [1.5, 1.5, 0.3, 1.5]")
    path = tmp_path / "stiff.toml"
    path.write_text(text)
    Law(path, np.random.default_rng(0))        # a valid gain file
    _, vs, _ = verdicts(str(path), vehicle="arducopter_quad")
    z = next(v for v in vs if v.axis == "z")
    assert z.max_real_pole < 0.0 and z.accel_limit_margin < ACCEL_LIMIT_MARGIN_MIN and not z.stable


def test_a_direct_laws_attitude_margin_falls_as_its_attitude_gain_rises_and_is_held_to_the_embedded_loops():
    """tools.study.stability.attitude_margins: a direct law's roll/pitch loops on the IMU, beside the embedded loop (6)
    they replace (the same figure for every direct law); a normalized law flies through (6) and has none."""
    from bridge.config import load_toml
    from outer_loop.laws import gains_path
    from tools.study.stability import attitude_margins

    base = load_toml(gains_path("amrc_paper"))
    m = [attitude_margins(dict(base, k_s=[x * f for x in base["k_s"]])) for f in (1.0, 3.0, 10.0)]
    assert m[0]["roll"] > m[1]["roll"] > m[2]["roll"] > 0.0
    assert m[0]["roll"] > m[0]["embedded"] > m[2]["roll"]
    assert m[0]["embedded"] == m[2]["embedded"] == attitude_margins("annc_paper")["embedded"]
    assert attitude_margins("ecpd_paper") == {} and attitude_margins("grnn_stable") == {}


def test_a_kick_probe_ended_early_by_a_failsafe_is_not_decaying():
    """A probe flight the floor-contact failsafe landed before the late window has no late samples: it lost
    its stability (inf), it is not an error (the report's sweep stopped on one)."""
    from types import SimpleNamespace

    import numpy as np

    from tools.flights.batch_flight import COL
    from tools.study import kick_probe

    log = np.zeros((240, len(COL)))
    log[:, COL["t"]] = np.linspace(0.0, 24.0, 240)
    ended = dict(diverged=False, pose_lost=False, takeoff_failed=False, log=log)
    assert kick_probe.decay_ratio(SimpleNamespace(**ended, touched_floor=True), "x") == float("inf")
    with pytest.raises(ValueError, match="no samples"):
        kick_probe.decay_ratio(SimpleNamespace(**ended, touched_floor=False), "x")


def test_a_direct_laws_yaw_loop_is_a_mocap_loop_whose_margin_falls_with_the_mocap_latency():
    """The direct laws close yaw on the mocap's yaw (outer_loop.laws.attitude.measured_attitude): their psi loop
    is one of the mocap loops, and 10 ms more mocap latency costs its delay margin 10 ms."""
    from tools.study.stability import verdicts

    def psi_margin(latency):
        _, vs, _ = verdicts("annc_paper", LAB.with_changes({"mocap.latency_s": latency}))
        return next(v.delay_margin_s for v in vs if v.axis == "psi")

    assert psi_margin(0.022) == pytest.approx(psi_margin(0.012) - 0.010, abs=0.5e-3)

