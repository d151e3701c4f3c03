"""droneswarm.rotations: the one copy of the rotation conventions, checked two ways."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from droneswarm import rotations as R

angle = st.floats(-3.1, 3.1)


@settings(max_examples=100, deadline=None, derandomize=True)
@given(roll=st.floats(-1.5, 1.5), pitch=st.floats(-1.5, 1.5), yaw=angle)
def test_euler_quat_matrix_agree(roll: float, pitch: float, yaw: float) -> None:
    m = R.euler_to_matrix(roll, pitch, yaw)
    q = R.euler_to_quat_wxyz(roll, pitch, yaw)
    assert np.allclose(R.quat_wxyz_to_matrix(q), m, atol=1e-12)
    assert np.allclose(m, R.rot_z(yaw) @ R.euler_to_matrix(roll, pitch, 0.0), atol=1e-12)
    assert math.isclose(R.wrap_pi(R.quat_yaw_rad(q) - yaw), 0.0, abs_tol=1e-9)
    assert math.isclose(R.wrap_pi(R.matrix_yaw_rad(m) - yaw), 0.0, abs_tol=1e-9)
    back = R.matrix_to_quat_wxyz(m)
    assert back[0] >= 0 and np.allclose(R.quat_wxyz_to_matrix(back), m, atol=1e-12)


def test_half_turns_are_exact() -> None:
    """Shepperd's pivot keeps 180-degree rotations exact (trace = -1)."""
    for axis in np.eye(3):
        m = 2.0 * np.outer(axis, axis) - np.eye(3)
        q = R.matrix_to_quat_wxyz(m)
        assert np.allclose(R.quat_wxyz_to_matrix(q), m, atol=1e-15)
        assert math.isclose(float(R.rotation_angle(m)), math.pi)


@settings(max_examples=100, deadline=None, derandomize=True)
@given(a=st.floats(-1e4, 1e4))
def test_wrap_pi_range_and_equivalence(a: float) -> None:
    w = R.wrap_pi(a)
    assert -math.pi <= w < math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)
