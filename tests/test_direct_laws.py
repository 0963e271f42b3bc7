"""AMRC and ANNC: the parts the paper only references, derived and tested; both fly the batch loop."""
from __future__ import annotations

import math

import numpy as np
import pytest

from outer_loop.laws import Law
from outer_loop.laws.amrc import regressor
from outer_loop.laws.attitude import w_inverse_transpose_times, w_times, w_times_derivative
from outer_loop.references import by_name
from sitl.rigid_body import derivative
from sitl.scenario import load_scenario
from sitl.vehicle_profile import load_profile
from tools.flights.batch_flight import FlightSetup, fly
from tools.flights.metrics import tracking_rms

PROFILE = load_profile("qball2")


def test_regressor_times_chi_is_the_attitude_dynamics_2_for_random_states():
    plant = PROFILE.plant(inertia_scale=(1.3, 0.8, 1.1))
    j, c = plant.inertia_kg_m2, plant.rot_damping_per_s
    chi = np.concatenate([j, j * c])
    rng = np.random.default_rng(1)
    y = np.zeros((3, 6))
    for _ in range(50):
        x = np.zeros(17)
        q = rng.standard_normal(4)
        x[6:10] = q / np.linalg.norm(q)
        x[10:13] = rng.uniform(-3, 3, 3)
        tau = rng.uniform(-0.5, 0.5, 3)
        dx = np.zeros(17)
        derivative(x, np.zeros(4), plant, plant.mass_kg, np.zeros(3), np.zeros(3), tau, dx)
        omega, omega_dot = x[10:13], dx[10:13]
        regressor(omega, omega, omega_dot, y)      # omega_r = omega: Y chi is the left side of (2)
        assert np.allclose(y @ chi, tau, atol=1e-12)


def test_euler_kinematics_against_finite_differences():
    rng = np.random.default_rng(2)
    for _ in range(20):
        eta, eta_dot = rng.uniform(-0.6, 0.6, 3), rng.uniform(-1, 1, 3)
        x, x_dot = rng.uniform(-1, 1, 3), rng.uniform(-1, 1, 3)
        h = 1e-6
        a, b, d = np.zeros(3), np.zeros(3), np.zeros(3)
        w_times(eta, x, a)
        w_times(eta + h * eta_dot, x + h * x_dot, b)
        w_times_derivative(eta, eta_dot, x, x_dot, d)
        assert np.allclose((b - a) / h, d, atol=1e-5)
        # W^-T is the inverse of the transpose: W^T (W^-T v) = v
        v, u = rng.uniform(-1, 1, 3), np.zeros(3)
        w_inverse_transpose_times(eta, v, u)
        wt = np.zeros((3, 3))
        for k in range(3):
            col = np.zeros(3)
            w_times(eta, np.eye(3)[k], col)
            wt[:, k] = col
        assert np.allclose(wt.T @ u, v)


def _fly(gains, scenario, experiment="lemniscate", seconds=35.0, seed=0, hold_s=3.0):
    return fly(FlightSetup(PROFILE, load_scenario(scenario), gains, by_name(experiment), seed=seed,
                           duration_s=seconds, hold_s=hold_s))


def test_amrc_mass_estimate_converges_after_a_payload_step():
    sc = load_scenario("payload")
    true_after = PROFILE.values["body"]["mass_kg"] * sc.values["plant"]["mass_scale"] \
        + sc.values["payload"]["added_mass_kg"]
    r = _fly("amrc_paper", "payload", "hover")
    assert not r.diverged
    assert r.law.memory.m_hat[0] == pytest.approx(true_after, rel=0.02)
    before = _fly("amrc_paper", "payload", "hover", seconds=sc.values["payload"]["time_s"] - 0.01, hold_s=0.0)
    assert before.law.memory.m_hat[0] == pytest.approx(
        PROFILE.values["body"]["mass_kg"] * sc.values["plant"]["mass_scale"], rel=0.02)


def test_annc_weights_stay_bounded_on_the_lemniscate():
    norms = []
    for seconds in (15.0, 25.0, 35.0):   # the same seed: each run is the start of the next
        r = _fly("annc_paper", "lab", seconds=seconds)
        assert not r.diverged
        w = r.law.memory.w
        assert np.abs(w).max() < 0.5 * 50.0            # far inside the projection bound
        norms.append(float(np.linalg.norm(w)))
    assert norms[2] < 1.5 * norms[1] + 1e-3            # settled, not drifting off


@pytest.mark.parametrize("gains", ["amrc_paper", "annc_paper"])
def test_direct_laws_fly_both_experiments_under_lab(gains):
    for exp in ("lemniscate", "circle"):
        r = _fly(gains, "lab", exp)
        rms = tracking_rms(r)
        assert not r.diverged and max(rms["x"], rms["y"], rms["z"]) < 0.2
        assert r.counters["commands_invalid"] == 0
        assert math.isfinite(rms["F"]) and rms["F"] == pytest.approx(1.79 * 1.04 * 9.81, rel=0.05)


def test_direct_law_objects_refuse_non_finite_state():
    law = Law("annc_paper", np.random.default_rng(0))
    state = np.zeros(14)
    state[2] = math.nan
    cmd = law.step(state, np.zeros(12), 0.002)
    assert cmd.kind == 1 and not cmd.valid


@pytest.mark.parametrize("gains", ["amrc_paper", "annc_paper"])
def test_direct_laws_close_yaw_on_the_mocap_yaw_not_the_imus(gains):
    """The paper's lab measures yaw with the motion capture (its Section 5): the direct laws' yaw error is the
    estimator's psi (state[3]); the IMU's psi (state[10]) moves nothing, the mocap's moves the yaw torque."""
    from outer_loop.references import hover

    ref = hover(0.0, 0.0, 1.0).sample(0.0)
    base = np.zeros(14)
    base[2] = 1.0

    def torques(state):
        law = Law(gains, np.random.default_rng(0))
        return law.step(state, ref, 0.002).values

    imu_yawed, mocap_yawed = base.copy(), base.copy()
    imu_yawed[10] = 0.2
    mocap_yawed[3] = 0.2
    assert torques(imu_yawed) == pytest.approx(torques(base), abs=1e-12)
    assert torques(mocap_yawed)[3] < torques(base)[3] - 1e-3   # yawed left of the reference: torque to the right
