"""LocalMap ingest shortcuts give what the plain computation gives, bit for bit.

The nearest keyframe of an observation is found by bisection (not an argmin over every
keyframe time), the latest keyframe's inverse is kept (not recomputed per odometry
sample), and the keyframe test is scalar math on its position and yaw: all are ingest
speed only, so they must pick the same keyframes and build the same submap as the
definitions they replace.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from droneswarm.mapping import LocalMap, MappingConfig, MappingError
from droneswarm.mapping.geometry import inverse


@settings(max_examples=300, deadline=None, derandomize=True)
@given(steps=st.lists(st.integers(0, 5), min_size=1, max_size=30),
       t=st.integers(-10, 200))
def test_the_nearest_keyframe_is_the_first_argmin_of_the_time_distance(
    steps: list[int], t: int,
) -> None:
    lm = LocalMap(1)
    times = np.cumsum(steps).tolist()  # non-decreasing, with repeats (steps of 0)
    lm._kf_t = [int(x) for x in times]
    want = int(np.argmin(np.abs(np.asarray(times) - t)))
    assert lm._nearest_keyframe(t) == want


def _feed(lm: LocalMap, seed: int) -> None:
    rng = np.random.default_rng(seed)
    p = np.zeros(3)
    yaw = 0.0
    for k in range(600):
        p = p + rng.normal(0, 0.3, 3)
        yaw += rng.normal(0, 0.05)
        t_us = 100_000 * k + int(rng.integers(0, 3))  # near ties between keyframes
        lm.add_odometry(t_us, p, yaw)
        if k % 4 == 0:
            lm.add_observation(t_us - int(rng.integers(0, 300_000)), int(rng.integers(0, 5)),
                               p + rng.normal(0, 2, 3), np.eye(3) * 0.01)


class _Plain(LocalMap):
    """LocalMap with the definitions the shortcuts replace."""

    def _nearest_keyframe(self, time_us: int) -> int:
        return int(np.argmin(np.abs(np.asarray(self._kf_t) - time_us)))

    def _is_keyframe(self, time_us: int, x: float, y: float, z: float, c_yaw: float,
                     s_yaw: float) -> bool:
        pose = np.eye(4)
        pose[:3, :3] = [[c_yaw, -s_yaw, 0.0], [s_yaw, c_yaw, 0.0], [0.0, 0.0, 1.0]]
        pose[:3, 3] = (x, y, z)
        rel = inverse(self._kf_pose[-1]) @ pose
        c = self.config
        return bool(np.linalg.norm(rel[:3, 3]) >= c.keyframe_distance_m
                    or abs(np.arctan2(rel[1, 0], rel[0, 0])) >= c.keyframe_angle_rad
                    or time_us - self._kf_t[-1] >= c.keyframe_interval_us)


def test_the_shortcuts_build_the_same_submap_bit_for_bit() -> None:
    for seed in range(3):
        fast, plain = LocalMap(1, MappingConfig()), _Plain(1, MappingConfig())
        _feed(fast, seed)
        _feed(plain, seed)
        fast.flush()
        plain.flush()
        a, b = fast.view().submap(), plain.view().submap()
        assert a.n_keyframes == b.n_keyframes > 20
        for name in ("kf_times_us", "kf_poses", "edge_rel", "edge_cov", "obs_kf", "obs_tag",
                     "obs_pos_m", "obs_cov_m2"):
            assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name


@pytest.mark.parametrize("bad", [
    np.array([0.0, np.nan, 1.0]),  # the fast path's array
    np.array([0.0, 0.0, np.inf]),
    [0.0, float("nan"), 1.0],  # through _vec3
    np.zeros(4),
    np.zeros((3, 1)),
])
def test_a_bad_odometry_position_is_refused_by_name_and_the_map_keeps_working(
    bad: object,
) -> None:
    lm = LocalMap(7)
    lm.add_odometry(0, np.zeros(3), 0.0)
    with pytest.raises(MappingError, match="drone 7 odometry position_local_m"):
        lm.add_odometry(100_000, bad, 0.0)  # type: ignore[arg-type]
    assert lm.add_odometry(200_000, np.array([5.0, 0.0, 0.0]), 0.0)  # moved 5 m: keyframe
    assert lm.n_keyframes == 2


def test_positions_in_any_numeric_form_make_the_same_keyframes() -> None:
    a, b = LocalMap(1), LocalMap(1)
    for k in range(50):
        p = [k // 3, 0, -(k % 4)]  # ints: not the float fast path
        a.add_odometry(k * 100_000, np.array(p, dtype=float), 0.1 * k)
        b.add_odometry(k * 100_000, p, 0.1 * k)  # type: ignore[arg-type]
    assert a.n_keyframes == b.n_keyframes > 5
    assert a.view().submap().kf_poses.tobytes() == b.view().submap().kf_poses.tobytes()
