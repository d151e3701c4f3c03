"""geometry: quaternions, body -> local with covariance, pose interpolation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from droneswarm.perception import (
    PerceptionError,
    body_to_local,
    interpolate_position,
    interpolate_yaw,
    matrix_to_quat_wxyz,
    quat_wxyz_to_matrix,
    yaw_matrix,
)
from droneswarm.perception.geometry import yaw_jacobian


def _quat_wxyz(yaw: float, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    x, y, z, w = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat()
    return np.array([w, x, y, z])


def test_quaternion_matches_scipy_and_round_trips() -> None:
    rng = np.random.default_rng(0)
    for _ in range(200):
        rot = Rotation.random(random_state=rng)
        x, y, z, w = rot.as_quat()
        r = quat_wxyz_to_matrix(np.array([w, x, y, z]))
        np.testing.assert_allclose(r, rot.as_matrix(), atol=1e-12)
        q = matrix_to_quat_wxyz(r)
        assert q[0] >= 0.0
        np.testing.assert_allclose(quat_wxyz_to_matrix(q), r, atol=1e-12)


def test_matrix_to_quat_handles_half_turns() -> None:
    for axis in np.eye(3):
        r = Rotation.from_rotvec(math.pi * axis).as_matrix()
        q = matrix_to_quat_wxyz(r)
        np.testing.assert_allclose(abs(q[1:]), axis, atol=1e-12)
        np.testing.assert_allclose(quat_wxyz_to_matrix(q), r, atol=1e-12)


def test_yaw_matrix_turns_north_to_east() -> None:
    np.testing.assert_allclose(yaw_matrix(math.pi / 2) @ [1.0, 0.0, 0.0], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(quat_wxyz_to_matrix(_quat_wxyz(0.3)), yaw_matrix(0.3), atol=1e-15)


def test_body_to_local_hand_derived_case() -> None:
    # Heading east (yaw 90 deg), level: body forward = local east, body right = local south.
    # A tag 2 m ahead, 1 m right and 10 m below the drone at (100, 50, -10):
    # local = (100 - 1, 50 + 2, -10 + 10) = (99, 52, 0).
    pos, cov = body_to_local(
        np.array([2.0, 1.0, 10.0]),
        np.array([0.1, 0.2, 0.5]),
        _quat_wxyz(math.pi / 2),
        np.array([100.0, 50.0, -10.0]),
        np.diag([0.01, 0.04, 0.09]),
        0.05,
    )
    np.testing.assert_allclose(pos, [99.0, 52.0, 0.0], atol=1e-12)
    # Sensor std per body axis: body x -> local east, body y -> local -north, z -> z.
    # Yaw: R p_body = (-1, 2, 10), J = e_z x (-1, 2, 10) = (-2, -1, 0).
    jac = np.array([-2.0, -1.0, 0.0])
    expected = (
        np.diag([0.2**2, 0.1**2, 0.5**2]) + np.diag([0.01, 0.04, 0.09])
    ) + 0.05**2 * np.outer(jac, jac)
    np.testing.assert_allclose(cov, expected, atol=1e-12)


def test_covariance_is_symmetric_positive_definite() -> None:
    rng = np.random.default_rng(1)
    for _ in range(100):
        a = rng.normal(size=(3, 3))
        _, cov = body_to_local(
            rng.normal(size=3) * 10,
            rng.uniform(0.01, 1.0, size=3),
            _quat_wxyz(*rng.uniform(-0.3, 0.3, size=3) + [rng.uniform(-3, 3), 0, 0]),
            rng.normal(size=3),
            a @ a.T,
            rng.uniform(0.0, 0.2),
        )
        np.testing.assert_array_equal(cov, cov.T)
        assert np.linalg.eigvalsh(cov)[0] > 0.0


def test_yaw_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(2)
    eps = 1e-6
    for _ in range(50):
        yaw, pitch, roll = rng.uniform(-3, 3), rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3)
        p_body = rng.normal(size=3) * 5

        plus = quat_wxyz_to_matrix(_quat_wxyz(yaw + eps, pitch, roll)) @ p_body
        minus = quat_wxyz_to_matrix(_quat_wxyz(yaw - eps, pitch, roll)) @ p_body
        numeric = (plus - minus) / (2 * eps)
        analytic = yaw_jacobian(quat_wxyz_to_matrix(_quat_wxyz(yaw, pitch, roll)), p_body)
        np.testing.assert_allclose(analytic, numeric, atol=1e-6)


def test_yaw_term_matches_monte_carlo() -> None:
    rng = np.random.default_rng(3)
    p_body, q = np.array([3.0, -2.0, 12.0]), _quat_wxyz(0.7, 0.1, -0.05)
    yaw_std = 0.1
    _, cov = body_to_local(p_body, np.zeros(3), q, np.zeros(3), np.zeros((3, 3)), yaw_std)
    r = quat_wxyz_to_matrix(q)
    samples = np.array([yaw_matrix(d) @ r @ p_body for d in rng.normal(0.0, yaw_std, size=20000)])
    np.testing.assert_allclose(np.cov(samples.T), cov, atol=0.02 * np.abs(cov).max())


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"position_body_m": np.zeros(2)}, "position_body_m"),
        ({"pos_std_m": np.array([0.1, -0.1, 0.1])}, "pos_std_m"),
        ({"q_local_from_body_wxyz": np.array([2.0, 0, 0, 0])}, "q_local_from_body_wxyz"),
        ({"q_local_from_body_wxyz": np.zeros(4)}, "q_local_from_body_wxyz"),
        ({"drone_position_local_m": np.array([0.0, np.nan, 0.0])}, "drone_position_local_m"),
        ({"drone_cov_m2": np.array([[1.0, 2, 0], [0, 1, 0], [0, 0, 1]])}, "drone_cov_m2"),
        ({"drone_cov_m2": -np.eye(3)}, "drone_cov_m2"),
        ({"yaw_std_rad": -0.1}, "yaw_std_rad"),
        ({"yaw_std_rad": float("inf")}, "yaw_std_rad"),
    ],
)
def test_body_to_local_rejects_bad_input(kwargs: dict, field: str) -> None:
    args = {
        "position_body_m": np.zeros(3),
        "pos_std_m": np.ones(3),
        "q_local_from_body_wxyz": np.array([1.0, 0, 0, 0]),
        "drone_position_local_m": np.zeros(3),
        "drone_cov_m2": np.eye(3),
        "yaw_std_rad": 0.0,
    }
    args.update(kwargs)
    with pytest.raises(PerceptionError, match=field):
        body_to_local(**args)


def test_interpolate_position_linear_and_at_samples() -> None:
    times = np.array([0.0, 1_000_000.0, 3_000_000.0])
    pos = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, -1.0], [3.0, 2.0, -5.0]])
    np.testing.assert_allclose(interpolate_position(times, pos, 500_000), [0.5, 1.0, -0.5])
    np.testing.assert_allclose(interpolate_position(times, pos, 2_000_000), [2.0, 2.0, -3.0])
    for t, p in zip(times, pos, strict=True):
        np.testing.assert_allclose(interpolate_position(times, pos, t), p)
    np.testing.assert_allclose(interpolate_position(times[:1], pos[:1], 0), pos[0])


@pytest.mark.parametrize("t_us", [-1.0, 3_000_001.0, float("nan")])
def test_interpolate_position_refuses_outside_range(t_us: float) -> None:
    times = np.array([0.0, 1_000_000.0, 3_000_000.0])
    with pytest.raises(PerceptionError, match="t_us"):
        interpolate_position(times, np.zeros((3, 3)), t_us)


def test_interpolate_rejects_bad_samples() -> None:
    with pytest.raises(PerceptionError, match="times_us"):
        interpolate_position(np.array([0.0, 0.0]), np.zeros((2, 3)), 0.0)
    with pytest.raises(PerceptionError, match="times_us"):
        interpolate_position(np.array([0.0, 1.0, 2.0]), np.zeros((2, 3)), 0.5)
    with pytest.raises(PerceptionError, match="positions_m"):
        interpolate_position(np.array([0.0, 1.0]), np.zeros((2, 2)), 0.5)
    with pytest.raises(PerceptionError, match="times_us"):
        interpolate_position(np.zeros(0), np.zeros((0, 3)), 0.0)
    with pytest.raises(PerceptionError, match="yaws_rad"):
        interpolate_yaw(np.array([0.0, 1.0]), np.array([0.0, np.inf]), 0.5)


def test_interpolate_yaw_wraps_across_pi() -> None:
    times = np.array([0.0, 100.0])
    a, b = math.radians(179.0), math.radians(-179.0)
    mid = interpolate_yaw(times, np.array([a, b]), 50.0)
    assert abs(abs(mid) - math.pi) < 1e-9
    quarter = interpolate_yaw(times, np.array([a, b]), 25.0)
    assert quarter == pytest.approx(math.radians(179.5))
    three_q = interpolate_yaw(times, np.array([a, b]), 75.0)
    assert three_q == pytest.approx(math.radians(-179.5))
    assert interpolate_yaw(times, np.array([0.1, 0.3]), 50.0) == pytest.approx(0.2)
    assert -math.pi <= interpolate_yaw(times[:1], np.array([7.0]), 0.0) < math.pi


_finite = st.floats(-1e3, 1e3, allow_nan=False)


@settings(max_examples=150, deadline=None)
@given(
    q=st.lists(st.floats(-1.0, 1.0, allow_nan=False), min_size=4, max_size=4).filter(
        lambda v: float(np.linalg.norm(v)) > 0.1
    ),
    p_body=st.lists(_finite, min_size=3, max_size=3),
    std=st.lists(st.floats(1e-3, 10.0), min_size=3, max_size=3),
    yaw_std=st.floats(0.0, 1.0),
)
def test_body_to_local_properties(
    q: list[float], p_body: list[float], std: list[float], yaw_std: float
) -> None:
    quat = np.asarray(q) / np.linalg.norm(q)
    rot = quat_wxyz_to_matrix(quat)
    np.testing.assert_allclose(quat_wxyz_to_matrix(matrix_to_quat_wxyz(rot)), rot, atol=1e-9)
    pos, cov = body_to_local(
        np.asarray(p_body), np.asarray(std), quat, np.zeros(3), np.zeros((3, 3)), yaw_std
    )
    np.testing.assert_allclose(np.linalg.norm(pos), np.linalg.norm(p_body), rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(cov, cov.T)
    assert np.linalg.eigvalsh(cov)[0] > -1e-9 * max(1.0, float(np.abs(cov).max()))
    # The vertical variance never depends on the heading error.
    sensor_only = body_to_local(
        np.asarray(p_body), np.asarray(std), quat, np.zeros(3), np.zeros((3, 3)), 0.0
    )[1]
    assert cov[2, 2] == pytest.approx(sensor_only[2, 2], rel=1e-12, abs=1e-12)
