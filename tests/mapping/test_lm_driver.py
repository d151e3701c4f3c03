"""solver.levenberg_marquardt: GTSAM's LM steps driven from Python, at linear cost.

Against gtsam.LevenbergMarquardtOptimizer on the same graphs (random pose chains with
tag observations, bad starts that make LM reject steps, a graph with a free gauge): the
same iterations and the same estimate to rounding; the same bits on every run. The cost
guarantee: every factor of one linearization sees the one Values Python holds (GTSAM's
optimizer hands each CustomFactor call its own copy of the whole Values, so an iteration
cost factors x variables). And a whole merge of the synthetic swarm decides the same
constraints and places the same poses as with GTSAM's optimizer.
"""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from droneswarm.mapping import MappingConfig, solver
from droneswarm.mapping import factors as F
from droneswarm.mapping.solver import levenberg_marquardt

TOL = 1e-7


def _graph(seed: int, n_poses: int, n_tags: int, start_noise: float, anchored: bool = True
           ) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    """A drone's pose chain (between factors) seeing tags (landmark CustomFactors), and a
    start perturbed by start_noise (rad and m)."""
    rng = np.random.default_rng(seed)
    poses = [gtsam.Pose3(gtsam.Rot3.Yaw(0.3 * k), np.array([2.0 * k, np.sin(k), -10.0]))
             for k in range(n_poses)]
    tags = [np.array([*rng.uniform(-5, 2 * n_poses + 5, 2), 0.0]) for _ in range(n_tags)]
    g = gtsam.NonlinearFactorGraph()
    odo = gtsam.noiseModel.Diagonal.Sigmas(np.array([0.01] * 3 + [0.05] * 3))
    if anchored:
        g.add(gtsam.PriorFactorPose3(F.pose_key(1, 0), poses[0], odo))
    for k in range(1, n_poses):
        rel = poses[k - 1].between(poses[k]).retract(rng.normal(0, 0.01, 6))
        g.add(gtsam.BetweenFactorPose3(F.pose_key(1, k - 1), F.pose_key(1, k), rel, odo))
    obs = gtsam.noiseModel.Isotropic.Sigma(3, 0.1)
    for k in range(n_poses):
        for t, p in enumerate(tags):
            h = poses[k].transformTo(p) + rng.normal(0, 0.1, 3)
            g.add(F.landmark(F.pose_key(1, k), F.tag_key(t), h, obs))
    v = gtsam.Values()
    for k, p in enumerate(poses):
        v.insert(F.pose_key(1, k), p.retract(rng.normal(0, start_noise, 6)))
    for t, p in enumerate(tags):
        v.insert(F.tag_key(t), p + rng.normal(0, start_noise, 3))
    return g, v


_gtsam_lm = solver.gtsam_levenberg_marquardt


def _max_diff(a: gtsam.Values, b: gtsam.Values) -> float:
    out = 0.0
    for k in a.keys():
        if gtsam.Symbol(k).chr() == ord("l"):
            d = np.abs(a.atPoint3(k) - b.atPoint3(k))
        else:
            d = np.abs(a.atPose3(k).matrix() - b.atPose3(k).matrix())
        out = max(out, float(np.max(d)))
    return out


def _bits(v: gtsam.Values) -> bytes:
    parts = []
    for k in v.keys():
        parts.append(np.asarray(v.atPoint3(k)).tobytes() if gtsam.Symbol(k).chr() == ord("l")
                     else v.atPose3(k).matrix().tobytes())
    return b"".join(parts)


@settings(max_examples=25, deadline=None, derandomize=True)
@given(seed=st.integers(0, 10_000), n_poses=st.integers(2, 12), n_tags=st.integers(1, 4),
       start_noise=st.sampled_from([0.01, 0.1, 0.5]), cap=st.sampled_from([1, 5, 100]))
def test_same_steps_as_gtsam(seed: int, n_poses: int, n_tags: int, start_noise: float,
                             cap: int) -> None:
    g, v = _graph(seed, n_poses, n_tags, start_noise)
    ref, ref_its = _gtsam_lm(g, v, cap, 1e-7)
    got, its = levenberg_marquardt(g, v, cap, 1e-7)
    assert its == ref_its
    assert _max_diff(got, ref) < TOL
    again, _ = levenberg_marquardt(g, v, cap, 1e-7)
    assert _bits(again) == _bits(got)  # a pure function of the graph and the start


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bad_start_rejects_steps_like_gtsam(seed: int) -> None:
    """A start 1.5 rad / m off: LM must raise lambda and retry (the rejected-step path)."""
    g, v = _graph(seed, 8, 3, 1.5)
    ref, ref_its = _gtsam_lm(g, v, 100, 1e-7)
    got, its = levenberg_marquardt(g, v, 100, 1e-7)
    assert its == ref_its
    assert float(g.error(got)) == pytest.approx(float(g.error(ref)), rel=1e-9)
    assert _max_diff(got, ref) < 1e-5
    assert float(g.error(got)) < float(g.error(v))


def test_free_gauge_is_damped_like_gtsam() -> None:
    """No prior at all: the undamped system is singular, the damped one is not."""
    g, v = _graph(3, 6, 2, 0.05, anchored=False)
    ref, ref_its = _gtsam_lm(g, v, 20, 1e-7)
    got, its = levenberg_marquardt(g, v, 20, 1e-7)
    assert its == ref_its
    assert float(g.error(got)) == pytest.approx(float(g.error(ref)), rel=1e-9)


def test_custom_factors_choose_the_python_stepped_lm(monkeypatch: pytest.MonkeyPatch) -> None:
    """Tag graphs go through levenberg_marquardt; pure pose graphs keep gtsam's."""
    g, v = _graph(6, 4, 1, 0.1)
    assert solver.has_custom_factors(g)
    poses_only = gtsam.NonlinearFactorGraph()
    pv = gtsam.Values()
    for i in range(g.size()):
        if not isinstance(g.at(i), gtsam.CustomFactor):
            poses_only.add(g.at(i))
    for k in range(4):
        pv.insert(F.pose_key(1, k), v.atPose3(F.pose_key(1, k)))
    assert not solver.has_custom_factors(poses_only)
    used: list[str] = []
    real = solver.levenberg_marquardt

    def spy(*a: object) -> tuple[gtsam.Values, int]:
        used.append("python")
        return real(*a)  # type: ignore[arg-type]

    monkeypatch.setattr(solver, "levenberg_marquardt", spy)
    cfg = MappingConfig()
    solver._lm(g, v, cfg, 5, 0)
    assert used == ["python"]
    solver._lm(poses_only, pv, cfg, 5, 0)
    assert used == ["python"]


def test_a_converged_start_takes_no_step() -> None:
    g, v = _graph(4, 5, 2, 0.1)
    done, _ = levenberg_marquardt(g, v, 100, 1e-7)
    again, its = levenberg_marquardt(g, done, 100, 1e-7)
    assert its <= 1
    assert _max_diff(again, done) < 1e-6


def _spy_graph(n_poses: int, seen: list[gtsam.Values]) -> tuple[gtsam.NonlinearFactorGraph,
                                                                gtsam.Values]:
    g, v = _graph(5, n_poses, 2, 0.1)
    out = gtsam.NonlinearFactorGraph()
    for i in range(g.size()):
        out.add(g.at(i))
    kx, kl = F.pose_key(1, 0), F.tag_key(0)

    def spy(this: gtsam.CustomFactor, values: gtsam.Values,
            jacobians: list[np.ndarray] | None) -> np.ndarray:
        seen.append(values)  # held, so no two distinct objects share an id
        if jacobians is None:
            return np.asarray(values.atPose3(kx).transformTo(values.atPoint3(kl)))
        h_pose = np.zeros((3, 6), order="F")
        h_point = np.zeros((3, 3), order="F")
        h = values.atPose3(kx).transformTo(values.atPoint3(kl), h_pose, h_point)
        jacobians[0], jacobians[1] = h_pose, h_point
        return np.asarray(h)

    for _ in range(40):  # 40 factors per pass over the graph
        out.add(gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(3, 1.0),
                                   [kx, kl], spy))
    return out, v


def test_factors_share_one_values_per_pass() -> None:
    """The linear-cost guarantee: a pass over the graph (a linearization or an error)
    hands every CustomFactor the same Values, so the distinct Values the factors see are
    at most the passes, not the factor calls (GTSAM's optimizer copies per call)."""
    seen: list[gtsam.Values] = []
    g, v = _spy_graph(6, seen)
    levenberg_marquardt(g, v, 100, 1e-7)
    calls = len(seen)
    distinct = len({id(x) for x in seen})
    assert calls >= 40 * 3
    assert distinct * 40 <= calls  # one Values per pass of 40 factor calls
    seen.clear()
    _gtsam_lm(g, v, 100, 1e-7)
    assert len({id(x) for x in seen}) > len(seen) // 2  # the copy-per-call it avoids


def test_landmark_jacobians_match_the_analytic_ones() -> None:
    """h = R^T (L - t), dh/dX = [skew(h), -I], dh/dL = R^T (GTSAM tangent order)."""
    rng = np.random.default_rng(7)
    for _ in range(20):
        pose = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3)), rng.normal(size=3) * 3)
        pt = rng.normal(size=3) * 5
        z = rng.normal(size=3)
        v = gtsam.Values()
        v.insert(F.pose_key(2, 3), pose)
        v.insert(F.tag_key(4), pt)
        f = F.landmark(F.pose_key(2, 3), F.tag_key(4), z, gtsam.noiseModel.Isotropic.Sigma(3, 1))
        a, b = f.linearize(v).jacobian()
        rot = pose.rotation().matrix()
        h = rot.T @ (pt - pose.translation())
        skew = np.array([[0, -h[2], h[1]], [h[2], 0, -h[0]], [-h[1], h[0], 0]])
        np.testing.assert_allclose(a, np.hstack([skew, -np.eye(3), rot.T]), atol=1e-12)
        np.testing.assert_allclose(-b, h - z, atol=1e-12)


def test_merge_decides_as_with_gtsams_optimizer(monkeypatch: pytest.MonkeyPatch) -> None:
    """The whole robust merge of the synthetic swarm: same decisions, same poses."""
    from world_synth import epoch_merge_args

    from droneswarm.world.build import merge_submaps

    args = epoch_merge_args(6, 300, 0)
    ours, why = merge_submaps(*args)
    assert ours is not None, why
    monkeypatch.setattr(solver, "levenberg_marquardt", solver.gtsam_levenberg_marquardt)
    ref, why = merge_submaps(*args)
    assert ref is not None, why
    assert [(c.kind, c.drone_id, c.item, c.status) for c in ours.constraints] == \
        [(c.kind, c.drone_id, c.item, c.status) for c in ref.constraints]
    assert ours.frame_known == ref.frame_known
    assert ours.iterations == ref.iterations
    for d, poses in ref.keyframe_poses_world.items():
        np.testing.assert_allclose(ours.keyframe_poses_world[d], poses, atol=1e-9)
    for t, cov in ref.landmark_cov.items():
        np.testing.assert_allclose(ours.landmark_cov[t], cov, rtol=1e-6, atol=1e-12)
