"""ECPD and GRNN laws: derived values, finite-difference Jacobians, invariants."""
from __future__ import annotations

import math

import numpy as np
import pytest

from outer_loop.laws import Law
from outer_loop.laws.grnn import activation, jacobian_products
from outer_loop.references import hover, lemniscate


def state_at(ref12, dx=(0.0, 0.0, 0.0, 0.0), dv=(0.0, 0.0, 0.0, 0.0)):
    s = np.zeros(8)
    s[0:4] = ref12[0:4] + np.asarray(dx)
    s[4:8] = ref12[4:8] + np.asarray(dv)
    return s


def test_ecpd_hand_derived_command():
    law = Law("ecpd_paper", np.random.default_rng(0))
    ref = hover(0.0, 0.0, 1.0).sample(0.0)
    # x 0.1 m ahead, z 0.2 m low, climbing at 0.1 m/s, at psi = 0:
    # v = -Kp e - Kd e' = (-0.45, 0, 1.5 - 0.15, 0); u = K_u^-1 T(0) v, T(0) = diag(1, -1, 1, 1)
    cmd = law.step(state_at(ref, (0.1, 0.0, -0.2, 0.0), (0.0, 0.0, 0.1, 0.0)), ref, 0.002)
    assert cmd.valid
    assert cmd.values == pytest.approx([-0.45 / 15.812, 0.0, 1.35 / 10.6, 0.0], abs=1e-15)


def test_ecpd_rotates_with_yaw():
    law = Law("ecpd_paper", np.random.default_rng(0))
    ref = hover(0.0, 0.0, 1.0, yaw=math.pi / 2).sample(0.0)
    # At psi = pi/2, T = [[0, 1], [1, 0]]: an x error needs roll, a y error pitch.
    cmd = law.step(state_at(ref, (0.1, 0.0, 0.0, 0.0)), ref, 0.002)
    assert cmd.values[:2] == pytest.approx([0.0, -0.45 / 15.812], abs=1e-12)
    cmd = law.step(state_at(ref, (0.0, 0.1, 0.0, 0.0)), ref, 0.002)
    assert cmd.values[:2] == pytest.approx([-0.3 / 15.812, 0.0], abs=1e-12)


def test_yaw_error_is_wrapped():
    law = Law("ecpd_paper", np.random.default_rng(0))
    ref = hover(yaw=math.pi - 0.05).sample(0.0)
    s = state_at(ref)
    s[3] = -math.pi + 0.05  # 0.1 rad past the reference, across the cut
    cmd = law.step(s, ref, 0.002)
    assert cmd.values[3] == pytest.approx(-3.0 * 0.1 / 2.38, rel=1e-9)


@pytest.mark.parametrize("gains", ["ecpd_paper", "grnn_paper", "grnn_stable"])
def test_output_is_clamped_and_non_finite_input_is_refused(gains):
    law = Law(gains, np.random.default_rng(1))
    ref = lemniscate().sample(3.0)
    big = law.step(state_at(ref, (50.0, -50.0, 50.0, 3.0)), ref, 0.002)
    assert big.valid and np.all(np.abs(big.values) <= 1.0)
    before = [a.copy() for a in law.memory]
    bad = state_at(ref)
    bad[1] = math.nan
    assert not law.step(bad, ref, 0.002).valid
    if gains.startswith("grnn"):  # the network does not learn from garbage
        for a, b in zip(before[:3], law.memory[:3], strict=True):
            assert np.array_equal(a, b)


def test_grnn_activation_is_a_softmax_and_never_overflows():
    rng = np.random.default_rng(3)
    c, rho, h = rng.uniform(-1, 1, (5, 13)), np.ones(5), np.zeros(5)
    activation(np.full(13, 1e6), c, rho, h, np.zeros(5))
    assert np.isfinite(h).all() and h.sum() == pytest.approx(1.0)
    rbar = rng.normal(size=13)
    d2 = np.zeros(5)
    activation(rbar, c, rho, h, d2)
    assert d2 == pytest.approx(((rbar - c) ** 2).sum(1), rel=1e-14)   # kept for jacobian_products
    a = -((rbar - c) ** 2).sum(1) / 2
    assert h == pytest.approx(np.exp(a) / np.exp(a).sum(), rel=1e-12)


@pytest.mark.parametrize("seed", range(5))
def test_grnn_jacobians_match_finite_differences(seed):
    rng = np.random.default_rng(seed)
    m = 5
    rbar, c = rng.normal(size=13), rng.uniform(-1, 1, (m, 13))
    rho, g = rng.uniform(0.8, 2.0, m), rng.normal(size=m)

    def gh(c_, rho_):
        h = np.zeros(m)
        activation(rbar, c_, rho_, h, np.zeros(m))
        return g @ h

    h, d2 = np.zeros(m), np.zeros(m)
    activation(rbar, c, rho, h, d2)
    dc, drho = np.zeros((m, 13)), np.zeros(m)
    jacobian_products(rbar, c, rho, h, d2, g, dc, drho)
    eps = 1e-6
    num_c = np.zeros((m, 13))
    for i in range(m):
        for k in range(13):
            cp, cm = c.copy(), c.copy()
            cp[i, k] += eps
            cm[i, k] -= eps
            num_c[i, k] = (gh(cp, rho) - gh(cm, rho)) / (2 * eps)
    num_rho = np.zeros(m)
    for i in range(m):
        rp, rm = rho.copy(), rho.copy()
        rp[i] += eps
        rm[i] -= eps
        num_rho[i] = (gh(c, rp) - gh(c, rm)) / (2 * eps)
    assert dc == pytest.approx(num_c, abs=1e-8)
    assert drho == pytest.approx(num_rho, abs=1e-8)


def test_grnn_with_zero_error_does_not_drift():
    """r = 0 makes tanh(b2 r) = 0: (48)-(50) are all zero, the network is at rest."""
    law = Law("grnn_paper", np.random.default_rng(5))
    phi, c, rho = (a.copy() for a in law.memory[:3])
    ref_traj = lemniscate()
    first = None
    for k in range(5000):
        ref = ref_traj.sample(k * 0.002)
        cmd = law.step(state_at(ref), ref, 0.002)
        assert cmd.valid
        if first is None:
            first = cmd.values
    assert np.array_equal(law.memory.phi, phi)
    assert np.array_equal(law.memory.c, c)
    assert np.array_equal(law.memory.rho, rho)


def test_grnn_adapts_toward_the_error():
    """(48): with r_x > 0 the x estimate grows, so the command pushes back harder."""
    law = Law("grnn_stable", np.random.default_rng(2))
    ref = hover().sample(0.0)
    s = state_at(ref, (0.05, 0.0, 0.0, 0.0))
    u0 = law.step(s, ref, 0.002).values[0]
    for _ in range(500):
        u = law.step(s, ref, 0.002).values[0]
    assert u < u0 < 0.0


def test_grnn_without_network_is_ecpd_near_zero_error():
    """Cross-check: with Phi = 0, no adaptation and K_r = 0, the law is ECPD with
    K_p = b1 b2 alpha and K_d = b1 b2 up to tanh's cubic term; the printed gains make
    that exactly (68)."""
    grnn = Law("grnn_paper", np.random.default_rng(0))
    grnn.gains = grnn.gains._replace(b3=0.0, b4=0.0, b5=0.0, k_r=np.zeros(4))
    grnn.memory.phi[:] = 0.0
    ecpd = Law("ecpd_paper", np.random.default_rng(0))
    ref = lemniscate().sample(1.3)
    s = state_at(ref, (1e-3, -2e-3, 1.5e-3, 1e-3), (2e-3, 1e-3, -1e-3, 0.0))
    ug, ue = grnn.step(s, ref, 0.002).values, ecpd.step(s, ref, 0.002).values
    # |r| < 0.02, so tanh(r) - r < r^3/3 < 3e-6, divided by K_u >= 2.38
    assert ug == pytest.approx(ue, abs=2e-6)


def test_grnn_b1_is_per_axis_and_the_yaw_entry_moves_only_yaw():
    """(30)'s b1 as diag(b1): a larger yaw entry changes the yaw command alone (the rule holds it at the base's)."""
    from bridge.config import load_toml
    from outer_loop.laws import gains_path

    table = load_toml(gains_path("grnn_stable"))
    ref = hover(0.0, 0.0, 1.0).sample(0.0)
    s = state_at(ref, (0.05, -0.05, 0.05, 0.05))
    a = Law(table, np.random.default_rng(1)).step(s, ref, 0.002).values
    b = Law(dict(table, b1=table["b1"][:3] + [2 * table["b1"][3]]), np.random.default_rng(1)).step(s, ref, 0.002).values
    assert b[:3] == pytest.approx(a[:3], abs=1e-15) and abs(b[3] - a[3]) > 1e-4


def test_pid_is_ecpd_plus_a_clamped_integral_of_the_error():
    """u = K_u^-1 T (x_d'' - K_p e - K_d e' - K_i int e), the integral clamped to +-integral_max."""
    from bridge.config import load_toml
    from outer_loop.laws import gains_path

    table = load_toml(gains_path("pid_base"))
    law = Law(table, np.random.default_rng(0))
    ecpd = Law({k: v for k, v in table.items() if k not in ("k_i", "integral_max")} | {"law": "ecpd"},
               np.random.default_rng(0))
    ref = hover(0.0, 0.0, 1.0).sample(0.0)
    s = state_at(ref, (0.0, 0.0, -0.1, 0.0))        # 0.1 m low, held
    dt, k_i, i_max = 0.002, table["k_i"][2], table["integral_max"][2]
    for _ in range(199):
        u = law.step(s, ref, dt).values
    integral = -0.1 * dt * 199
    assert u[2] == pytest.approx(ecpd.step(s, ref, dt).values[2] - k_i * integral / table["k_u"][2], abs=1e-12)
    for _ in range(int(2 * i_max / (0.1 * dt))):    # long enough to pass the clamp
        u = law.step(s, ref, dt).values
    assert u[2] == pytest.approx(ecpd.step(s, ref, dt).values[2] + k_i * i_max / table["k_u"][2], abs=1e-12)


def test_a_gain_file_is_parsed_once_per_version_and_read_again_after_an_edit(tmp_path):
    from outer_loop.laws import gain_table, gains_path
    text = gains_path("ecpd_paper").read_text()
    path = tmp_path / "ecpd_edited.toml"
    path.write_text(text)
    first = gain_table(path)
    first["k_p"] = "changed by a caller"   # a copy: the next reader is not affected
    assert gain_table(path)["k_p"] != "changed by a caller"
    assert Law(path, np.random.default_rng(0)).values["name"] == "ecpd_paper"
    path.write_text(text.replace('name = "ecpd_paper"', 'name = "ecpd_edited"'))
    assert Law(path, np.random.default_rng(0)).values["name"] == "ecpd_edited"
