"""umeyama_rt / umeyama: the one closed-form rigid fit (also what report's ATE needs)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from droneswarm.mapping.geometry import umeyama, umeyama_rt
from droneswarm.rotations import euler_to_matrix, rot_z


@settings(max_examples=60, deadline=None, derandomize=True)
@given(seed=st.integers(0, 10_000), n=st.integers(3, 40), noise=st.floats(0.0, 0.05))
def test_recovers_a_rigid_motion(seed: int, n: int, noise: float) -> None:
    rng = np.random.default_rng(seed)
    r = euler_to_matrix(*rng.uniform(-3, 3, 3))
    t = rng.uniform(-100, 100, 3)
    src = rng.normal(scale=10.0, size=(n, 3))
    dst = src @ r.T + t + rng.normal(scale=noise, size=(n, 3))
    r_fit, t_fit = umeyama_rt(src, dst)
    assert r_fit.shape == (3, 3) and t_fit.shape == (3,)
    assert np.allclose(r_fit.T @ r_fit, np.eye(3), atol=1e-9) and np.linalg.det(r_fit) > 0
    # least squares: the fit is never worse than the truth it was generated from
    fit_cost = np.sum((src @ r_fit.T + t_fit - dst) ** 2)
    assert fit_cost <= np.sum((src @ r.T + t - dst) ** 2) + 1e-9
    if noise == 0.0:
        assert np.allclose(r_fit, r, atol=1e-6) and np.allclose(t_fit, t, atol=1e-5)
    m = umeyama(src, dst)
    assert np.allclose(m[:3, :3], r_fit) and np.allclose(m[:3, 3], t_fit)


def test_reflection_is_never_returned() -> None:
    """A mirrored point set gets the best proper rotation, not the reflection."""
    src = np.array([[1.0, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]])
    dst = src * np.array([1.0, 1.0, -1.0])
    r, _ = umeyama_rt(src, dst)
    assert np.linalg.det(r) > 0


def test_yaw_only_ignores_tilt() -> None:
    rng = np.random.default_rng(3)
    src = rng.normal(size=(20, 3))
    dst = src @ rot_z(0.7).T + [1.0, 2.0, 3.0]
    r, t = umeyama_rt(src, dst, yaw_only=True)
    assert np.allclose(r, rot_z(0.7)) and np.allclose(t, [1.0, 2.0, 3.0])

