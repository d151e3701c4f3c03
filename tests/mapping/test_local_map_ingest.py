"""LocalMap ingest shortcuts give what the plain computation gives, bit for bit.

The nearest keyframe of an observation is found by bisection (not an argmin over every
keyframe time) and the latest keyframe's inverse is kept (not recomputed per odometry
sample): both are ingest speed only, so they must pick the same keyframes and build the
same submap as the definitions they replace.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from droneswarm.mapping import LocalMap, MappingConfig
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

    def _is_keyframe(self, time_us: int, pose: np.ndarray) -> bool:
        self._kf_inv = inverse(self._kf_pose[-1])
        return super()._is_keyframe(time_us, pose)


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
