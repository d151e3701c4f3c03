"""MapMerger on the synthetic 4-drone world: frames, landmarks, ISAM2 = batch, replicas."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from synthetic import World, make_world

from droneswarm.mapping import MapMerger, MappingConfig, MappingError, MergeResult
from droneswarm.mapping.geometry import inverse, umeyama
from droneswarm.rotations import matrix_yaw_rad

CFG = MappingConfig()
ISAM_TOL_M = 0.02  # pinned: ISAM2 agrees with batch LM within 2 cm on poses and tags


def merged(world: World, incremental: bool = False, order: list[int] | None = None,
           config: MappingConfig = CFG) -> MergeResult:
    m = MapMerger(config)
    for d in order or sorted(world.maps):
        world.maps[d].flush()
        m.add_submap(world.maps[d].submap().to_bytes())
    return m.optimize(incremental=incremental)


def tag_rmse_m(world: World, r: MergeResult) -> float:
    """RMSE of the merged tags against truth after the best rigid (yaw) alignment."""
    tags = sorted(r.landmarks_world)
    est = np.array([r.landmarks_world[t] for t in tags])
    true = np.array([world.tags_world[t] for t in tags])
    t = umeyama(est, true, yaw_only=True)
    return float(np.sqrt(np.mean(np.sum((est @ t[:3, :3].T + t[:3, 3] - true) ** 2, axis=1))))


def test_merge_aligns_every_drone_and_maps_the_tags(world) -> None:
    r = merged(world)
    assert r.converged, r.message
    assert all(r.frame_known.values()) and set(r.frame_known) == {1, 2, 3, 4}
    ref = world.drones[1].world_from_local  # no GPS: the world is drone 1's frame
    for d, wfl in r.world_from_local.items():
        assert wfl.shape == (4, 4)
        t_last = int(r.keyframe_times_us[d][-1])
        true_last = inverse(ref) @ world.true_pose_at(d, t_last)
        est_last = r.keyframe_poses_world[d][-1]
        assert np.linalg.norm(est_last[:3, 3] - true_last[:3, 3]) < 1.5
        assert abs(matrix_yaw_rad(inverse(true_last) @ est_last)) < 0.2
    assert tag_rmse_m(world, r) < 0.6
    assert len(r.landmarks_world) >= 10
    assert sum(r.rejected_closures_per_drone.values()) == 0
    assert r.accepted() and not r.rejected()


def test_marginals_are_covariances(world) -> None:
    r = merged(world)
    for t, cov in r.landmark_cov.items():
        assert cov.shape == (3, 3) and np.all(np.linalg.eigvalsh(cov) > 0), t
    for d, cov in r.latest_pose_cov.items():
        assert cov.shape == (6, 6) and np.all(np.linalg.eigvalsh(cov) > 0), d
    # the reference drone's own start is pinned, a far drone's latest pose is not
    assert np.trace(r.latest_pose_cov[4][3:, 3:]) > 1e-4


def test_isam2_agrees_with_batch(world) -> None:
    batch, inc = merged(world), merged(world, incremental=True)
    assert inc.converged and inc.incremental
    for d in batch.keyframe_poses_world:
        diff = batch.keyframe_poses_world[d][:, :3, 3] - inc.keyframe_poses_world[d][:, :3, 3]
        assert np.abs(diff).max() < ISAM_TOL_M, d
    for t in batch.landmarks_world:
        assert np.abs(batch.landmarks_world[t] - inc.landmarks_world[t]).max() < ISAM_TOL_M


def test_deltas_update_incrementally_like_batch() -> None:
    w = make_world(seed=1, duration_s=40.0)
    m = MapMerger(CFG)
    halves = {d: lm.version // 2 for d, lm in w.maps.items()}
    for d, lm in w.maps.items():
        m.add_submap(lm.delta_since(0) if halves[d] == 0 else _first_half(lm, halves[d]))
    first = m.optimize(incremental=True)
    assert first.converged
    for d, lm in w.maps.items():
        lm.flush()
        assert m.add_submap(lm.delta_since(halves[d]).to_bytes())
    inc = m.optimize(incremental=True)
    batch = merged(w)
    for d in batch.keyframe_poses_world:
        n = len(batch.keyframe_poses_world[d])
        assert len(inc.keyframe_poses_world[d]) == n
        diff = batch.keyframe_poses_world[d][:, :3, 3] - inc.keyframe_poses_world[d][:, :3, 3]
        assert np.abs(diff).max() < ISAM_TOL_M


def _first_half(lm, version):
    """The submap as it was at `version` (a full submap, base 0)."""
    full = lm.submap()
    delta = lm.delta_since(version)
    n_kf, n_e, n_o = full.n_keyframes - delta.n_keyframes, len(full.edge_kind) - len(
        delta.edge_kind), len(full.obs_kf) - len(delta.obs_kf)
    return dataclasses.replace(
        full, version=version, kf_times_us=full.kf_times_us[:n_kf],
        kf_poses=full.kf_poses[:n_kf], edge_kind=full.edge_kind[:n_e],
        edge_from=full.edge_from[:n_e], edge_to_drone=full.edge_to_drone[:n_e],
        edge_to=full.edge_to[:n_e], edge_rel=full.edge_rel[:n_e], edge_cov=full.edge_cov[:n_e],
        obs_kf=full.obs_kf[:n_o], obs_tag=full.obs_tag[:n_o], obs_pos_m=full.obs_pos_m[:n_o],
        obs_cov_m2=full.obs_cov_m2[:n_o], raw_nbytes=0)


def test_same_submaps_same_map_whatever_the_order(world) -> None:
    a = merged(world, order=[1, 2, 3, 4])
    b = merged(world, order=[4, 2, 3, 1])
    m = MapMerger(CFG)  # duplicates and stale copies change nothing
    for d in [3, 1, 4, 2, 3, 1]:
        m.add_submap(world.maps[d].submap().to_bytes())
    c = m.optimize(incremental=False)
    for other in (b, c):
        for d in a.keyframe_poses_world:
            assert np.array_equal(a.keyframe_poses_world[d], other.keyframe_poses_world[d])
            assert np.array_equal(a.world_from_local[d], other.world_from_local[d])
        for t in a.landmarks_world:
            assert np.array_equal(a.landmarks_world[t], other.landmarks_world[t])
        assert [(x.drone_id, x.item, x.status) for x in a.constraints] == [
            (x.drone_id, x.item, x.status) for x in other.constraints]


def test_duplicates_ignored_and_broken_sequence_rejected(world) -> None:
    lm = world.maps[2]
    m = MapMerger(CFG)
    v = lm.version
    assert m.add_submap(_first_half(lm, v // 2))
    assert not m.add_submap(_first_half(lm, v // 2))  # duplicate
    with pytest.raises(MappingError, match="broken version sequence.*holds v"):
        m.add_submap(lm.delta_since(v // 2 + 1))  # skips the deltas in between
    assert m.versions == {2: v // 2}  # state intact
    assert m.add_submap(lm.delta_since(v // 2))
    assert m.versions == {2: v}


def test_gps_frame_prior_puts_the_map_in_the_world(world) -> None:
    m = MapMerger(CFG)
    for d in sorted(world.maps):
        m.add_submap(world.maps[d].submap())
    m.set_frame_prior(2, world.drones[2].world_from_local, sigma_m=0.05, sigma_rad=0.005)
    r = m.optimize(incremental=False)
    assert r.converged and all(r.frame_known.values())
    assert tag_rmse_m(world, r) < 0.6
    errs = [np.linalg.norm(r.landmarks_world[t] - world.tags_world[t]) for t in r.landmarks_world]
    assert np.sqrt(np.mean(np.square(errs))) < 1.5  # absolute, in the GPS world frame
    with pytest.raises(MappingError, match="frame prior of drone 9"):
        m.set_frame_prior(9, np.full((4, 4), np.nan), 1.0, 1.0)


def test_a_drone_that_mislabels_tags_is_rejected_and_counted() -> None:
    w = make_world(seed=0, wrong_tags_drone=3)
    r = merged(w)
    assert r.converged
    assert r.rejected_closures_per_drone[3] >= 5
    assert sum(v for d, v in r.rejected_closures_per_drone.items() if d != 3) == 0
    assert not r.frame_known[3] and all(r.frame_known[d] for d in (1, 2, 4))
    assert tag_rmse_m(w, r) < 0.6
    bad = [c for c in r.rejected() if c.drone_id == 3]
    assert all(c.kind == "landmark" and c.reason for c in bad)


def test_closure_to_a_keyframe_not_received_is_pending(world) -> None:
    from droneswarm.mapping import LocalMap

    lm = LocalMap(7, CFG)
    for i in range(30):
        lm.add_odometry(i * 100_000, np.array([i * 0.5, 0.0, -10.0]), 0.0)
    lm.add_loop_closure(2, 8, 50, np.eye(4), np.eye(6) * 0.01)  # drone 8 never reported
    m = MapMerger(CFG)
    m.add_submap(lm.submap())
    r = m.optimize(incremental=False)
    assert r.converged
    [c] = r.constraints
    assert c.status == "pending" and "drone 8" in c.reason
    with pytest.raises(MappingError, match="closure 99 -> \\(8, 1\\): keyframe does not exist"):
        lm.add_loop_closure(99, 8, 1, np.eye(4), np.eye(6))


def test_lm_at_its_cap_returns_its_best_estimate_and_says_so(monkeypatch) -> None:
    from droneswarm.mapping import merger as merger_mod
    from droneswarm.mapping.solver import SolveOutcome

    w = make_world(seed=2, duration_s=30.0)
    full = MapMerger(CFG)
    capped = MapMerger(dataclasses.replace(CFG, lm_max_iterations=1, lm_continuations=1,
                                           probe_rounds=0))
    for lm in w.maps.values():
        full.add_submap(lm.submap())
        capped.add_submap(lm.submap())
    good = full.optimize(incremental=False)
    # verification rounds that make no progress (their estimate is their start), so the
    # merge's full solve starts from the alignment and meets its cap of 1 + 1 iterations
    monkeypatch.setattr(merger_mod, "solve_lm_round", lambda graph, initial, *a: SolveOutcome(
        initial, False, "LM stopped after 0 iterations", 0, float(graph.error(initial))))
    bad = capped.optimize(incremental=False)
    assert good.converged and not bad.converged
    assert "did not converge" in bad.message and "best estimate" in bad.message
    assert set(bad.keyframe_poses_world) == set(good.keyframe_poses_world)  # not empty
    for d, poses in bad.keyframe_poses_world.items():
        assert np.all(np.isfinite(poses)) and poses.shape == good.keyframe_poses_world[d].shape
    assert np.isfinite(bad.final_error) and bad.final_error >= good.final_error * (1 - 1e-9)


def test_a_solve_with_no_estimate_keeps_the_last_good_one(world, monkeypatch) -> None:
    from droneswarm.mapping import merger as merger_mod
    from droneswarm.mapping.solver import SolveOutcome

    w = make_world(seed=2, duration_s=30.0)
    m = MapMerger(CFG)
    halves = {d: lm.version // 2 for d, lm in w.maps.items()}
    for d, lm in w.maps.items():
        m.add_submap(_first_half(lm, halves[d]))
    good = m.optimize(incremental=False)
    assert good.converged
    def failed(*a: object, **k: object) -> SolveOutcome:
        return SolveOutcome(None, False, "LM failed: indeterminant system", 0, float("nan"))

    monkeypatch.setattr(merger_mod, "solve_lm", failed)
    monkeypatch.setattr(merger_mod, "solve_lm_round", failed)
    for d, lm in w.maps.items():
        m.add_submap(lm.delta_since(halves[d]))
    bad = m.optimize(incremental=False)
    assert not bad.converged and "kept the last good estimate" in bad.message
    for d in good.keyframe_poses_world:
        assert np.array_equal(bad.keyframe_poses_world[d], good.keyframe_poses_world[d])


def test_bad_submap_bytes_leave_the_merger_intact(world) -> None:
    import struct
    import zlib

    from droneswarm.mapping.codec import _HEADER

    m = MapMerger(CFG)
    m.add_submap(world.maps[1].submap().to_bytes())
    b = bytearray(world.maps[2].submap().to_bytes())
    off = _HEADER.size + 2 * (8 + 7 * 8) + 8  # keyframe 2, x
    b[off:off + 8] = struct.pack("<d", float("nan"))
    b[-4:] = struct.pack("<I", zlib.crc32(bytes(b[:-4])))
    with pytest.raises(MappingError, match="drone 2 submap .* keyframe 2: pose is not finite"):
        m.add_submap(bytes(b))
    assert m.versions == {1: world.maps[1].version}
    r = m.optimize(incremental=False)
    assert r.converged and set(r.keyframe_poses_world) == {1}


def test_the_readme_example_runs(world) -> None:
    import droneswarm.mapping as mapping

    doc = mapping.__doc__ or ""
    code = "\n".join(line[4:] for line in doc.splitlines() if line.startswith("    "))
    scope = {"map_a": world.maps[1], "map_b": world.maps[3]}
    exec(compile(code, "<droneswarm.mapping docstring>", "exec"), scope)  # noqa: S102
    result = scope["result"]
    assert result.converged and result.frame_known[3]
