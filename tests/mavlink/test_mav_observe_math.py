"""The adapter's unchecked fast geometry agrees with droneswarm.perception.geometry (the
validated reference) on random inputs: two implementations, one answer."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from droneswarm.mavlink.observe import euler_to_quat_wxyz, local_from_body
from droneswarm.perception import geometry

finite = st.floats(-50, 50, allow_nan=False)
std = st.floats(0.0, 3.0, allow_nan=False)
angle = st.floats(-math.pi, math.pi, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(
    p=st.tuples(finite, finite, finite),
    s=st.tuples(std, std, std),
    rpy=st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), angle),
    d=st.tuples(finite, finite, finite),
    odo_std=st.floats(0.0, 2.0),
    yaw_std=st.floats(0.0, 0.3),
)
def test_local_from_body_matches_perception_geometry(p, s, rpy, d, odo_std, yaw_std) -> None:  # type: ignore[no-untyped-def]
    q = euler_to_quat_wxyz(*rpy)
    args = np.array(p), np.array(s), q, np.array(d)
    fast_pos, fast_cov = local_from_body(*args, odo_std**2, yaw_std)
    ref_pos, ref_cov = geometry.body_to_local(*args, np.eye(3) * odo_std**2, yaw_std)
    np.testing.assert_allclose(fast_pos, ref_pos, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(fast_cov, ref_cov, rtol=1e-9, atol=1e-9)
    assert fast_cov.shape == (3, 3) and np.allclose(fast_cov, fast_cov.T)


@given(rpy=st.tuples(angle, st.floats(-1.4, 1.4), angle))
def test_euler_quaternion_matches_the_rotation_matrix(rpy) -> None:  # type: ignore[no-untyped-def]
    roll, pitch, yaw = rpy
    q = euler_to_quat_wxyz(roll, pitch, yaw)
    cr, sr, cp, sp, cy, sy = (f(a) for a in rpy for f in (math.cos, math.sin))
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    np.testing.assert_allclose(geometry.quat_wxyz_to_matrix(q), rz @ ry @ rx, atol=1e-12)
