"""bridge.frames: round trips and the sign conventions of docs/MODEL.md."""
from __future__ import annotations

import math

import numpy as np
import pytest

from bridge import frames

RNG = np.random.default_rng(7)
ANGLES = [tuple(a) for a in RNG.uniform([-3, -1.4, -3], [3, 1.4, 3], (50, 3))]


def rot(q):
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


@pytest.mark.parametrize("eta", ANGLES[:20])
def test_euler_quaternion_round_trip(eta):
    assert np.allclose(frames.euler_from_quat(frames.quat_from_euler(*eta)), eta, atol=1e-12)


@pytest.mark.parametrize("eta", ANGLES[:10])
def test_quaternion_is_rz_ry_rx(eta):
    phi, th, psi = eta
    rx = np.array([[1, 0, 0], [0, math.cos(phi), -math.sin(phi)], [0, math.sin(phi), math.cos(phi)]])
    ry = np.array([[math.cos(th), 0, math.sin(th)], [0, 1, 0], [-math.sin(th), 0, math.cos(th)]])
    rz = np.array([[math.cos(psi), -math.sin(psi), 0], [math.sin(psi), math.cos(psi), 0], [0, 0, 1]])
    assert np.allclose(rot(frames.quat_from_euler(*eta)), rz @ ry @ rx, atol=1e-12)


def test_thrust_direction_signs_at_zero_yaw():
    # (11)-(12): R e_z = (c_psi s_theta c_phi + s_psi s_phi, s_psi s_theta c_phi - c_psi s_phi, c_theta c_phi)
    assert rot(frames.quat_from_euler(0.0, 0.1, 0.0))[:, 2][0] > 0   # +theta -> +x
    assert rot(frames.quat_from_euler(0.1, 0.0, 0.0))[:, 2][1] < 0   # +phi -> -y


@pytest.mark.parametrize("eta", ANGLES[:20])
def test_world_ned_attitude_conversions_agree(eta):
    """Converting the quaternion and converting the Euler angles are the same map."""
    q_ned = frames.quat_world_to_ned(frames.quat_from_euler(*eta))
    assert np.allclose(frames.euler_from_quat(q_ned), frames.euler_world_to_ned(*eta), atol=1e-12)
    # and R_ned = P R_w P with P = diag(1, -1, -1)
    p = np.diag([1.0, -1.0, -1.0])
    assert np.allclose(rot(q_ned), p @ rot(frames.quat_from_euler(*eta)) @ p, atol=1e-12)
    assert np.allclose(frames.quat_ned_to_world(q_ned), frames.quat_from_euler(*eta))
    assert np.allclose(frames.euler_ned_to_world(*frames.euler_world_to_ned(*eta)), eta)


def test_vector_conversions_round_trip_and_signs():
    v = np.array([1.0, 2.0, 3.0])
    assert np.array_equal(frames.world_to_ned(v), [1.0, -2.0, -3.0])  # up is -down
    assert np.array_equal(frames.ned_to_world(frames.world_to_ned(v)), v)
    assert np.array_equal(frames.frd_to_flu(frames.flu_to_frd(v)), v)
    # ArduPilot's OptiTrack mapping: NED = (x_m, z_m, -y_m) for a y-up stream
    m = np.array([0.3, 1.2, -0.7])
    assert np.allclose(frames.world_to_ned(frames.mocap_yup_to_world(m)), [m[0], m[2], -m[1]])
    assert np.allclose(frames.world_to_mocap_yup(frames.mocap_yup_to_world(m)), m)


@pytest.mark.parametrize("eta", ANGLES[:10])
def test_mocap_orientation_round_trip_and_rotates_vectors_consistently(eta):
    q_w = frames.quat_from_euler(*eta)
    q_m = frames.quat_world_to_mocap_yup(q_w)
    assert np.allclose(frames.quat_mocap_yup_to_world(q_m), q_w, atol=1e-12)
    # A body vector rotated in the mocap frame, mapped to W, equals the W rotation.
    b = np.array([0.2, -0.5, 0.9])
    lhs = frames.mocap_yup_to_world(rot(q_m) @ frames.world_to_mocap_yup(b))
    assert np.allclose(lhs, rot(q_w) @ b, atol=1e-12)


def test_wrap_angle():
    assert frames.wrap_angle(math.pi + 0.1) == pytest.approx(-math.pi + 0.1)
    assert frames.wrap_angle(-0.2) == pytest.approx(-0.2)


def test_scalar_ned_quaternion_matches_the_array_form():
    import numpy as np

    from bridge import frames
    rng = np.random.default_rng(4)
    for _ in range(100):
        phi, theta, psi = rng.uniform(-1.5, 1.5, 3)
        a = frames.quat_world_to_ned(frames.quat_from_euler(phi, theta, psi))
        assert np.allclose(frames.quat_ned_of_euler_world(phi, theta, psi), a)
        v = rng.standard_normal(3)
        assert np.allclose(frames.frd_of_flu(*v), frames.flu_to_frd(v))


@pytest.mark.parametrize("axes", ["y-up", "z-up"])
def test_mocap_axes_round_trip_and_the_lab_up_axis(axes):
    q_w = frames.quat_from_euler(0.1, -0.2, 2.5)
    p_w = np.array([1.0, -2.0, 0.75])
    p_m, q_m = frames.world_to_mocap(axes, p_w, q_w)
    # the height is the mocap system's up axis
    assert p_m[1 if axes == "y-up" else 2] == pytest.approx(0.75)
    p_back, q_back = frames.mocap_to_world(axes, p_m, q_m)
    assert np.allclose(p_back, p_w) and np.allclose(q_back, q_w)
    with pytest.raises(ValueError, match="mocap axes"):
        frames.mocap_to_world("x-up", p_m, q_m)
