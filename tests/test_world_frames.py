"""How the world build frames each drone's observations (droneswarm.world.build).

- `DroneFrame.at` and `cov_at` pick one keyframe per observation (the nearest in time,
  the earlier on a tie), whatever the times (property test);
- on the synthetic swarm of tests/world_synth.py, the GPS drone's keyframes stay on its
  GPS frame in the merge (every keyframe pinned), every GPS-denied observation is
  weighed with the merge's marginal at its own keyframe (not the drone's latest one), and
  the GPS-denied drones' tags land where the GPS drone's do;
- a drone the merge cannot align says why, in its DroneEstimate and in the notes.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from world_synth import ORIGIN, TAGS_M, fleet_events

from droneswarm.mapping import MappingConfig
from droneswarm.mavlink.events import Observation
from droneswarm.world.build import BuildSettings, DroneFrame, WorldBuild, build_world
from droneswarm.world.records import DroneInputs, DroneRecord

N_TICKS = 300  # 30 s of flight per drone
SETTINGS = BuildSettings()


@settings(max_examples=200, deadline=None, derandomize=True)
@given(gaps=st.lists(st.integers(1, 5_000_000), min_size=1, max_size=30),
       queries=st.lists(st.integers(-1_000_000, 160_000_000), min_size=1, max_size=30))
def test_a_frame_and_its_covariance_come_from_the_same_nearest_keyframe(
    gaps: list[int], queries: list[int]
) -> None:
    times = np.cumsum(np.array(gaps, dtype=np.int64))
    n = len(times)
    corr = np.repeat(np.eye(4)[None], n, axis=0)
    corr[:, 0, 3] = np.arange(n)  # keyframe i's correction and covariance carry i
    covs = np.arange(1, n + 1, dtype=float)[:, None, None] * np.eye(3)
    frame = DroneFrame(np.eye(4), np.eye(3) * -1.0, times, corr, covs)
    for t in queries:
        i = int(frame.at(t)[0, 3])
        assert frame.cov_at(t)[0, 0] == i + 1
        d = np.abs(times - t)
        assert d[i] == d.min() and i == int(np.flatnonzero(d == d.min())[0])


def test_without_keyframes_a_frame_is_one_transform_and_one_covariance() -> None:
    T = np.eye(4)
    T[:3, 3] = [1.0, 2.0, 3.0]
    cov = np.eye(3) * 0.01
    frame = DroneFrame(T, cov)
    for t in (0, 10**6, -5):
        assert frame.at(t) is T and frame.cov_at(t) is cov
    no_covs = DroneFrame(T, cov, np.array([0, 10], np.int64), np.repeat(T[None], 2, axis=0))
    assert no_covs.cov_at(7) is cov


@pytest.fixture(scope="module")
def swarm() -> tuple[dict[int, DroneInputs], WorldBuild]:
    records = {s: DroneRecord(s, MappingConfig(), ORIGIN)
               for s in sorted(fleet_events(N_TICKS))}
    for s, events in sorted(fleet_events(N_TICKS).items()):
        for ev in events:
            records[s].on_event(ev)
    for r in records.values():
        r.local_map.flush()
    inputs = {s: r.inputs() for s, r in sorted(records.items())}
    build = build_world(inputs, origin=ORIGIN, fusion_config=SETTINGS.fusion,
                        mapping_config=SETTINGS.mapping, config=SETTINGS.world, version=1)
    return inputs, build


def test_the_gps_drone_stays_on_its_gps_frame_in_the_merge(swarm) -> None:
    inputs, build = swarm
    assert build.merge is not None
    gps = build.frames[1]
    assert gps.kf_times_us is None  # a GPS frame: one rigid transform
    local = inputs[1].submap.kf_poses
    off = build.merge.keyframe_poses_world[1][:, :3, 3] - (gps.world_from_local @ local)[:, :3, 3]
    sigma_m = float(np.sqrt(gps.frame_cov_m2[0, 0]))
    # held at its first keyframe only, it strays 5.4 cm (1.8 sigma) here; pinned, 1.3 cm
    assert float(np.max(np.linalg.norm(off, axis=1))) < sigma_m


def test_each_gps_denied_observation_carries_its_own_keyframes_marginal(swarm) -> None:
    inputs, build = swarm
    assert build.merge is not None
    floor = SETTINGS.world.frame_sigma_m**2
    for s in (2, 3):
        frame = build.frames[s]
        assert frame.kf_cov_m2 is not None and frame.kf_times_us is not None
        observed = build.merge.observed_pose_cov[s]
        assert observed
        kw = build.merge.keyframe_poses_world[s]
        own = [floor * np.eye(3) + kw[k, :3, :3] @ c[3:, 3:] @ kw[k, :3, :3].T
               for k, c in observed.items()]
        for o in inputs[s].observations:
            c = frame.cov_at(o.time_us)
            assert any(np.allclose(c, x) for x in own), (s, o.seq)
            assert np.all(np.linalg.eigvalsh(c) >= floor * (1 - 1e-9))


def test_gps_denied_drones_tags_land_with_the_gps_drones(swarm) -> None:
    _, build = swarm
    lms = build.world.landmarks
    assert set(lms) == set(range(len(TAGS_M)))
    err_m = [float(np.linalg.norm(lms[t].position_m - TAGS_M[t])) for t in sorted(lms)]
    # 5 cm observations, 1 cm odometry noise, no drift: every tag within a few cm
    assert max(err_m) < 0.05, err_m


def test_a_drone_the_merge_cannot_align_is_reported_with_why() -> None:
    events = fleet_events(N_TICKS)
    # drone 3 reads every tag under another id: nothing it saw is shared, nothing aligns it
    events[3] = [dataclasses.replace(e, object_id=e.object_id + 100)
                 if isinstance(e, Observation) and e.kind == "tag" else e for e in events[3]]
    records = {s: DroneRecord(s, MappingConfig(), ORIGIN) for s in sorted(events)}
    for s, evs in sorted(events.items()):
        for ev in evs:
            records[s].on_event(ev)
    inputs = {s: r.inputs() for s, r in sorted(records.items())}
    build = build_world(inputs, origin=ORIGIN, fusion_config=SETTINGS.fusion,
                        mapping_config=SETTINGS.mapping, config=SETTINGS.world, version=1)
    drones = build.world.drones
    why = "no consistent constraint links it to an aligned drone"
    assert not drones[3].frame_known and drones[3].frame_reason == why
    assert drones[2].frame_known and drones[2].frame_reason == ""
    assert drones[1].frame_reason == ""  # a GPS frame
    note = f"drone 3 frame not aligned, its tags are not in the map: {why}"
    assert note in build.notes and note in build.world.notes
    assert not any(t >= 100 for t in build.world.landmarks)
