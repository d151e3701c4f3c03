"""The Foxglove message builders' orientations are the rotations they were given: a frame
transform's quaternion rebuilds its matrix, a yaw pose's quaternion has that yaw, and an
ellipsoid's axes are the covariance's principal axes (a proper rotation, not a reflection)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from droneswarm.logs import foxglove_msgs as fm
from droneswarm.rotations import euler_to_matrix, quat_wxyz_to_matrix, quat_yaw_rad

angles = st.floats(-math.pi, math.pi, allow_nan=False)


def _wxyz(q: dict[str, float]) -> np.ndarray:
    return np.array([q["w"], q["x"], q["y"], q["z"]])


@settings(derandomize=True, max_examples=200, deadline=None)
@given(angles, st.floats(-1.5, 1.5), angles)
def test_frame_transform_quaternion_rebuilds_the_matrix(roll: float, pitch: float,
                                                        yaw: float) -> None:
    t = np.eye(4)
    t[:3, :3] = euler_to_matrix(roll, pitch, yaw)
    t[:3, 3] = (1.0, -2.0, 3.0)
    msg = fm.frame_transform(5, "world", "drone1", t)
    q = _wxyz(msg["rotation"])
    assert abs(np.linalg.norm(q) - 1.0) < 1e-12
    np.testing.assert_allclose(quat_wxyz_to_matrix(q), t[:3, :3], atol=1e-12)


@settings(derandomize=True, max_examples=100, deadline=None)
@given(angles)
def test_yaw_pose_has_its_yaw(yaw: float) -> None:
    q = _wxyz(fm.pose_in_frame(0, "world", np.zeros(3), yaw)["pose"]["orientation"])
    assert abs(math.remainder(quat_yaw_rad(q) - yaw, 2 * math.pi)) < 1e-12


def test_ellipsoid_axes_are_the_principal_axes() -> None:
    rng = np.random.default_rng(3)
    for _ in range(50):
        a = rng.normal(size=(3, 3))
        cov = a @ a.T + 0.01 * np.eye(3)
        e = fm.ellipsoid(np.zeros(3), cov, fm.color(1, 0, 0))
        r = quat_wxyz_to_matrix(_wxyz(e["pose"]["orientation"]))
        assert np.linalg.det(r) > 0.999
        size = np.array([e["size"][k] for k in "xyz"])
        half = size / (2.0 * fm.ELLIPSOID_SIGMAS)
        np.testing.assert_allclose(r @ np.diag(half**2) @ r.T, cov, atol=1e-9)
