"""The QBall 2 model under its embedded controller against the paper's closed-loop equations."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from sitl.scenario import load_scenario
from sitl.vehicle import DIRECT, TARGETS, Vehicle
from sitl.vehicle_profile import load_profile

PROFILE = load_profile("qball2")
NOMINAL = load_scenario("nominal")
OMEGA, XI = 13.944, 1.593           # (65)
TAU_Z = 0.728                       # (65)
D_ROT = 0.3                         # profile rot_damping_per_s (roll/pitch)
D_Z = 0.03                          # profile drag_per_s (z)
BW = 15.0                           # profile rotor bandwidth [rad/s]


def fly(vehicle: Vehicle, cmd, seconds: float, kind=TARGETS):
    """Hold cmd for `seconds`; returns t, Euler (n, 6), velocity (n, 3), position (n, 3) before each step."""
    n = int(round(seconds / vehicle.dt))
    t, eul, vel, pos = np.zeros(n), np.zeros((n, 6)), np.zeros((n, 3)), np.zeros((n, 3))
    for i in range(n):
        t[i], eul[i], vel[i], pos[i] = vehicle.t, vehicle.euler(), vehicle.velocity, vehicle.position
        vehicle.step(cmd, kind)
    return t, eul, vel, pos


def test_hover_is_an_equilibrium():
    v = Vehicle(PROFILE, NOMINAL, position_w=(0.0, 1.0, 1.0))
    _, eul, vel, pos = fly(v, (0.0, 0.0, 0.0, 0.0), 10.0)
    # (3) with zero errors: F = m g = 1.79 * 9.81 = 17.5599 N, shared equally by the rotors.
    assert v.scratch.wrench[0] == pytest.approx(1.79 * 9.81, rel=1e-12)
    assert np.allclose(v.scratch.rotor, 17.5599 / 4 / 12.0, rtol=1e-9)
    assert np.abs(pos - [0.0, 1.0, 1.0]).max() < 1e-9
    assert np.abs(vel).max() < 1e-9
    assert np.abs(eul).max() < 1e-9


def second_order_step(step: float, t: np.ndarray) -> np.ndarray:
    """(18)-(19): theta'' = -(2 xi w + d) theta' + w^2 (theta_d - theta), from rest."""
    sys = signal.lti([OMEGA ** 2], [1.0, 2 * XI * OMEGA + D_ROT, OMEGA ** 2])
    _, y = signal.step(sys, T=t)
    return step * y


def tilt_with_rotor_lag() -> signal.lti:
    """(18)-(19) with the torque passed through the rotors' lag bw/(s + bw):
    theta'' + d theta' = bw/(s + bw) [w^2 (theta_d - theta) - 2 xi w theta']
    => theta/theta_d = w^2 bw / ((s^2 + d s)(s + bw) + bw (2 xi w s + w^2))."""
    den = np.polyadd(np.polymul([1.0, D_ROT, 0.0], [1.0, BW]), BW * np.array([2 * XI * OMEGA, OMEGA ** 2]))
    return signal.lti([OMEGA ** 2 * BW], den)


def rate_loop_with_rotor_lag(tau: float, d: float) -> signal.lti:
    """(17) or (20) with the rotors' lag: y'' + d y' = bw/(s + bw) (y'_d - y')/tau
    => y'/y'_d = (bw/tau) / ((s + d)(s + bw) + bw/tau)."""
    den = np.polyadd(np.polymul([1.0, d], [1.0, BW]), [0.0, 0.0, BW / tau])
    return signal.lti([BW / tau], den)


def climb_with_rotor_lag() -> signal.lti:
    return rate_loop_with_rotor_lag(TAU_Z, D_Z)


@pytest.mark.parametrize("axis", ["roll", "pitch"])
def test_tilt_step_matches_second_order_response(axis):
    step = math.radians(5.0)
    cmd = (step, 0.0, 0.0, 0.0) if axis == "roll" else (0.0, step, 0.0, 0.0)
    v = Vehicle(PROFILE, NOMINAL, position_w=(0, 0, 1))
    t, eul, _, _ = fly(v, cmd, 2.0)
    angle = eul[:, 0 if axis == "roll" else 1]
    _, lagged = signal.step(tilt_with_rotor_lag(), T=t)
    # within 1 %: what is left is the 500 Hz zero-order hold of the controller
    assert np.abs(angle - step * lagged).max() < 0.01 * step
    # The rotor lag is what separates it from the bare (18)-(19): a visible
    # delay (about 10 % of the step at worst, measured), the same final value.
    bare = np.abs(angle - second_order_step(step, t)).max()
    assert 0.02 * step < bare < 0.15 * step
    assert angle[-1] == pytest.approx(step, rel=0.01)
    assert angle.max() < step * 1.001  # overdamped (xi = 1.593): no overshoot


def test_tilt_step_with_ideal_rotors_is_the_second_order_response(tmp_path):
    fast = _profile_with(tmp_path, bandwidth_rad_s=2000.0)
    v = Vehicle(fast, NOMINAL, position_w=(0, 0, 1), substeps=8)
    step = math.radians(5.0)
    t, eul, _, _ = fly(v, (0.0, step, 0.0, 0.0), 2.0)
    assert np.abs(eul[:, 1] - second_order_step(step, t)).max() < 0.005 * step


def test_climb_rate_follows_first_order_response():
    v = Vehicle(PROFILE, NOMINAL, position_w=(0, 0, 1))
    zdot_d = 0.5
    t, _, vel, _ = fly(v, (0.0, 0.0, zdot_d, 0.0), 4.0)
    # (17): z'' = zdot_d / tau - (1/tau + d_z) z'  ->  time constant and gain:
    rate = 1.0 / TAU_Z + D_Z                     # 1.4036 1/s
    final = zdot_d / TAU_Z / rate                # 0.4893 m/s
    _, lagged = signal.step(climb_with_rotor_lag(), T=t)
    assert np.abs(vel[:, 2] - zdot_d * lagged).max() < 0.005 * zdot_d
    assert np.abs(vel[:, 2] - final * (1.0 - np.exp(-rate * t))).max() < 0.08 * zdot_d
    assert vel[-1, 2] == pytest.approx(final, rel=0.01)


def test_positive_pitch_accelerates_forward_and_positive_roll_toward_minus_y():
    for cmd, axis, sign in (((0.0, 0.05, 0.0, 0.0), 0, +1), ((0.05, 0.0, 0.0, 0.0), 1, -1)):
        v = Vehicle(PROFILE, NOMINAL, position_w=(0, 0, 1))
        _, _, vel, _ = fly(v, cmd, 1.0)
        assert sign * vel[-1, axis] > 0.3   # ~ g * 0.05 rad * (1 s - lag)
        other = 1 - axis
        assert abs(vel[-1, other]) < 1e-6


def test_small_angles_full_model_matches_reduced_model():
    """x: full nonlinear model vs the linear (13)+(18) chain; z and psi vs (21) directly."""
    g = 9.81
    kx = 0.3  # drag d_x
    v = Vehicle(PROFILE, NOMINAL, position_w=(0, 0, 1))
    amp, w = math.radians(2.0), 2.0
    n = 2000
    t = np.arange(n) * v.dt
    vx = np.zeros(n)
    climb = np.zeros(n)
    yaw_rate = np.zeros(n)
    for i in range(n):
        vx[i] = v.velocity[0]
        v.step((0.0, amp * math.sin(w * t[i]), 0.0, 0.0))
    v = Vehicle(PROFILE, NOMINAL, position_w=(0, 0, 1))  # z and psi in their own flight
    for i in range(n):
        climb[i], yaw_rate[i] = v.velocity[2], v.euler()[5]
        v.step((0.0, 0.0, 0.2, 0.3))
    # Linear chain: (18) with the rotor lag, then (13): x'' = g theta - d_x x'.
    theta_d = amp * np.sin(w * t)
    tilt = tilt_with_rotor_lag()
    chain = signal.lti(g * tilt.num, np.polymul(tilt.den, [1.0, kx]))
    _, vx_lin, _ = signal.lsim(chain, theta_d, t)
    assert np.abs(vx - vx_lin).max() < 0.01 * np.abs(vx_lin).max()
    # (21), z row: z'' = (zdot_max/tau) u - (1/tau + d_z) z' with zdot_max u = 0.2 m/s;
    # exact once the rotor lag (which (21) omits) is added, within 8 % without it.
    _, lagged, _ = signal.lsim(climb_with_rotor_lag(), np.full(n, 0.2), t)
    assert np.abs(climb - lagged).max() < 0.005 * 0.2
    rate = 1.0 / TAU_Z + D_Z
    assert np.abs(climb - 0.2 / TAU_Z / rate * (1 - np.exp(-rate * t))).max() < 0.08 * 0.2
    # (21), psi row with tau_psidot = 0.5 s and d_psi = 0.3: the same two ways.
    _, lagged, _ = signal.lsim(rate_loop_with_rotor_lag(0.5, 0.3), np.full(n, 0.3), t)
    assert np.abs(yaw_rate - lagged).max() < 0.005 * 0.3
    ry = 1.0 / 0.5 + 0.3
    assert np.abs(yaw_rate - 0.3 / 0.5 / ry * (1 - np.exp(-ry * t))).max() < 0.12 * 0.3


def test_direct_wrench_hover_and_tilt_limit_clamp():
    v = Vehicle(PROFILE, NOMINAL, position_w=(0, 0, 1))
    fly(v, (1.79 * 9.81, 0.0, 0.0, 0.0), 2.0, kind=DIRECT)
    assert np.abs(v.position - [0, 0, 1]).max() < 1e-9
    # A 90 deg pitch target is clamped to the profile's 35 deg limit.
    v = Vehicle(PROFILE, NOMINAL, position_w=(0, 0, 1))
    fly(v, (0.0, math.pi / 2, 0.0, 0.0), 2.0)
    assert v.scratch.targets[1] == pytest.approx(0.610865238)


def _profile_with(tmp_path, **rotors):
    text = open(PROFILE.path).read()
    for k, val in rotors.items():
        lines = [f"{k} = {val}" if line.startswith(f"{k} =") else line for line in text.splitlines()]
        text = "\n".join(lines)
    path = tmp_path / "variant.toml"
    path.write_text(text)
    return load_profile(path)


def test_positive_u_theta_accelerates_toward_plus_x_and_u_phi_toward_minus_y():
    """Through (7)-(10): u = (u_theta, u_phi, u_zdot, u_psidot) -> targets (phi_d, theta_d, ...)."""
    from sitl.embedded_controller import targets_from_normalized

    ep = PROFILE.embedded()
    for u, axis, sign in (((0.02, 0.0, 0.0, 0.0), 0, +1), ((0.0, 0.02, 0.0, 0.0), 1, -1)):
        targets = np.zeros(4)
        targets_from_normalized(np.array(u), ep, targets)
        # theta_max = phi_max = 15.812 / g: u = 0.02 asks for 0.0322 rad
        assert max(abs(targets[0]), abs(targets[1])) == pytest.approx(0.02 * 15.812 / 9.81)
        v = Vehicle(PROFILE, NOMINAL, position_w=(0, 0, 1))
        _, _, vel, _ = fly(v, targets, 1.0)
        assert sign * vel[-1, axis] > 0.2
        assert abs(vel[-1, 1 - axis]) < 1e-6
