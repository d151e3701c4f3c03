"""LocalMap: keyframe selection, odometry edges, observations, versions and deltas."""

from __future__ import annotations

import math

import numpy as np
import pytest

from droneswarm.mapping import EdgeKind, LocalMap, MappingConfig, MappingError
from droneswarm.mapping.local_map import OBSERVATION_RAW_NBYTES, ODOMETRY_RAW_NBYTES

CFG = MappingConfig(keyframe_distance_m=2.0, keyframe_angle_rad=0.5,
                    keyframe_interval_us=10_000_000)


def straight(lm: LocalMap, n: int, step_m: float = 0.5, dt_us: int = 100_000) -> None:
    for i in range(n):
        lm.add_odometry(i * dt_us, np.array([i * step_m, 0.0, -10.0]), 0.0)


def test_keyframes_by_distance() -> None:
    lm = LocalMap(1, CFG)
    straight(lm, 21)  # 0 .. 10 m in 0.5 m steps
    assert lm.n_keyframes == 6  # 0, 2, 4, 6, 8, 10 m
    assert np.allclose([lm.keyframe_pose(k)[0, 3] for k in range(6)], [0, 2, 4, 6, 8, 10])


def test_keyframes_by_angle_and_time() -> None:
    lm = LocalMap(1, CFG)
    for i in range(10):  # turning on the spot: 0.2 rad per sample
        lm.add_odometry(i * 100_000, np.zeros(3), 0.2 * i)
    assert lm.n_keyframes == 4  # yaw 0, 0.6, 1.2, 1.8 (>= 0.5 rad apart)
    lm2 = LocalMap(2, CFG)
    for i in range(25):  # hovering: one keyframe every 10 s
        lm2.add_odometry(i * 1_000_000, np.zeros(3), 0.0)
    assert lm2.n_keyframes == 3  # t = 0, 10, 20 s


def test_odometry_edges_and_covariance() -> None:
    lm = LocalMap(1, CFG)
    straight(lm, 21)
    s = lm.submap()
    assert list(s.edge_kind) == [EdgeKind.ODOMETRY] * 5
    assert list(s.edge_from) == [0, 1, 2, 3, 4] and list(s.edge_to) == [1, 2, 3, 4, 5]
    assert np.allclose(s.edge_rel[0][:3, 3], [2.0, 0.0, 0.0])
    sig_m = max(CFG.odom_min_sigma_m, CFG.odom_sigma_m_per_m * 2.0)
    assert np.allclose(np.diag(s.edge_cov[0])[3:], sig_m**2)
    # with the autopilot's growing covariance, the edge gets the growth
    lm2 = LocalMap(2, CFG)
    for i in range(21):
        lm2.add_odometry(i * 100_000, np.array([i * 0.5, 0, 0]), 0.0, np.eye(3) * 0.01 * (i + 1))
    grown = lm2.submap().edge_cov[0][3:, 3:]
    assert np.allclose(grown, np.eye(3) * 0.04)


def test_observation_attached_to_nearest_keyframe_in_body_frame() -> None:
    lm = LocalMap(1, CFG)
    lm.add_odometry(0, np.array([5.0, 5.0, -10.0]), math.pi / 2)  # facing east
    lm.add_odometry(5_000_000, np.array([5.0, 9.0, -10.0]), math.pi / 2)
    k = lm.add_observation(1_000_000, 7, np.array([6.0, 5.0, 0.0]), np.eye(3) * 0.04)
    assert k == 0
    s = lm.submap()
    # the tag is 1 m north of keyframe 0 = 1 m to its left (body -y), 10 m below
    assert np.allclose(s.obs_pos_m[0], [0.0, -1.0, 10.0])
    assert s.obs_tag[0] == 7 and s.obs_kf[0] == 0
    assert lm.add_observation(4_900_000, 8, np.zeros(3), np.eye(3)) == 1


def test_versions_and_deltas_are_exact() -> None:
    lm = LocalMap(3, CFG)
    straight(lm, 9)  # keyframes at 0, 2, 4 m
    v1 = lm.version
    lm.add_observation(800_000, 1, np.array([4.0, 1.0, 0.0]), np.eye(3) * 0.01)
    for i in range(9, 17):
        lm.add_odometry(i * 100_000, np.array([i * 0.5, 0, -10.0]), 0.0)
    d = lm.delta_since(v1)
    assert d.base_version == v1 and d.version == lm.version
    assert d.kf_start == 3 and d.n_keyframes == 2
    assert len(d.obs_kf) == 1 and len(d.edge_kind) == 2
    assert d.raw_nbytes == 8 * ODOMETRY_RAW_NBYTES + OBSERVATION_RAW_NBYTES
    full = lm.submap()
    assert full.n_keyframes == 5 and full.raw_nbytes == lm.raw_nbytes
    assert lm.delta_since(lm.version).n_keyframes == 0


@pytest.mark.parametrize("bad", [
    lambda lm: lm.add_odometry(0, np.array([np.nan, 0, 0]), 0.0),
    lambda lm: lm.add_odometry(0, np.zeros(2), 0.0),
    lambda lm: lm.add_odometry(0, np.zeros(3), float("inf")),
    lambda lm: lm.add_odometry(0, np.zeros(3), 0.0, -np.eye(3)),
    lambda lm: lm.add_observation(0, 1, np.zeros(3), np.eye(3)),  # no keyframe yet
])
def test_bad_inputs_raise_and_leave_the_map_unchanged(bad) -> None:
    lm = LocalMap(1, CFG)
    with pytest.raises(MappingError):
        bad(lm)
    assert lm.version == 0 and lm.n_keyframes == 0


def test_bad_observation_names_the_item() -> None:
    lm = LocalMap(4, CFG)
    straight(lm, 3)
    with pytest.raises(MappingError, match="drone 4 observation of tag 9.*positive definite"):
        lm.add_observation(0, 9, np.zeros(3), np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(MappingError, match="goes back in time"):
        lm.add_odometry(0, np.zeros(3), 0.0)
    assert len(lm.submap().obs_kf) == 0
