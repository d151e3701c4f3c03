"""What holds a merged drone's keyframes: GPS priors on every keyframe, gravity on each.

On the seeded synthetic world (tests/mapping/synthetic.py: drones whose odometry drifts in
yaw and scale over shared tags), drone 1 is given a GPS frame prior. With
`every_keyframe=True` its merged keyframes must stay where the prior puts them (GPS-aided
odometry does not drift); with the prior on its first keyframe only, the other drones'
tags are free to bend it, and do. Every keyframe of every drone stays level (gravity is
observed at each), and the merge reports the marginal of every keyframe that holds a tag
observation.
"""

from __future__ import annotations

import numpy as np
import pytest
from synthetic import World, make_world

from droneswarm.mapping import MapMerger, MappingConfig, MappingError, MergeResult

CFG = MappingConfig()
GPS_SIGMA_M = 0.03
GPS_SIGMA_RAD = 0.02


@pytest.fixture(scope="module")
def world() -> World:
    w = make_world(seed=3, duration_s=40.0)
    for lm in w.maps.values():
        lm.flush()
    return w


def merged(world: World, every_keyframe: bool) -> MergeResult:
    m = MapMerger(CFG)
    m.set_frame_prior(1, world.drones[1].world_from_local, GPS_SIGMA_M, GPS_SIGMA_RAD,
                      every_keyframe=every_keyframe)
    for d in sorted(world.maps):
        m.add_submap(world.maps[d].submap())
    r = m.optimize(incremental=False)
    assert r.converged, r.message
    return r


def off_prior_m(world: World, r: MergeResult) -> np.ndarray:
    """(n,) distance of drone 1's merged keyframes from where its GPS frame puts them."""
    local = world.maps[1].submap().kf_poses
    expected = world.drones[1].world_from_local @ local
    return np.linalg.norm(r.keyframe_poses_world[1][:, :3, 3] - expected[:, :3, 3], axis=1)


def tilt_deg(poses: np.ndarray) -> np.ndarray:
    """(n,) angle between each pose's body z axis and the world's down axis."""
    return np.degrees(np.arccos(np.clip(poses[:, 2, 2], -1.0, 1.0)))


def test_a_gps_prior_on_every_keyframe_holds_the_whole_trajectory(world: World) -> None:
    pinned = off_prior_m(world, merged(world, every_keyframe=True))
    first_only = off_prior_m(world, merged(world, every_keyframe=False))
    # drone 1's own odometry drifts in this world, so the other drones' tags pull its
    # trajectory off the GPS frame unless every keyframe is held
    assert float(np.max(first_only)) > 3 * GPS_SIGMA_M
    assert float(np.max(pinned)) < 2 * GPS_SIGMA_M
    assert float(np.median(pinned)) < 0.5 * float(np.median(first_only))


def test_every_keyframe_of_every_drone_stays_level(world: World) -> None:
    # (drone 1's prior on its first keyframe only: pinning a drifting drone everywhere
    # contradicts its tags, and the merge then spends tilt on the contradiction)
    r = merged(world, every_keyframe=False)
    for d, poses in sorted(r.keyframe_poses_world.items()):
        t = tilt_deg(poses)
        # gravity on the first keyframe only left them 0.47-0.72 deg (median) off level,
        # 8-13 cm at this world's 10 m altitude
        assert float(np.median(t)) < 0.2, (d, float(np.median(t)))
        assert float(np.max(t)) < 0.6, (d, float(np.max(t)))


def test_the_marginal_of_every_observing_keyframe_is_reported(world: World) -> None:
    r = merged(world, every_keyframe=True)
    for d, lm in sorted(world.maps.items()):
        sub = lm.submap()
        covs = r.observed_pose_cov[d]
        assert set(covs) == {int(k) for k in np.unique(sub.obs_kf)}
        for c in covs.values():
            assert c.shape == (6, 6)
            np.testing.assert_allclose(c, c.T, atol=1e-12)
            assert np.all(np.linalg.eigvalsh(c) > 0)
    # the pinned drone's keyframes are known to within its prior
    pos_var = [np.max(np.diag(c)[3:]) for c in r.observed_pose_cov[1].values()]
    assert max(pos_var) <= GPS_SIGMA_M**2


def test_a_bad_frame_prior_is_refused_by_name() -> None:
    m = MapMerger(CFG)
    with pytest.raises(MappingError, match="frame prior of drone 7"):
        m.set_frame_prior(7, np.full((4, 4), np.nan), 0.03, 0.02, every_keyframe=True)
    with pytest.raises(MappingError, match="sigmas must be > 0"):
        m.set_frame_prior(7, np.eye(4), 0.0, 0.02, every_keyframe=True)
