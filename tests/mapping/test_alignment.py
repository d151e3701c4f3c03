"""Alignment from any verified evidence, data-scaled gates, the drift re-test, and what is
reported when a drone cannot be aligned: on small synthetic 2D graphs (seeded)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from bench_module import load_bench

from droneswarm.mapping import MapMerger, MappingConfig, Submap
from droneswarm.mapping.g2o import PoseGraphData
from droneswarm.mapping.geometry import planar_pose
from droneswarm.mapping.submap import EdgeKind

CFG = MappingConfig(gravity_aligned=False, compute_marginals=False)
ODOM_SIGMA = np.array([0.02, 0.02, 0.002])  # m, m, rad per step
LOOP_SIGMA = np.array([0.05, 0.05, 0.005])




def laps(seed: int, n: int = 240, lap: int = 60, radius_m: float = 10.0) -> PoseGraphData:
    """A robot circling n/lap times (noisy odometry), closures to the same place on earlier
    laps: a small M3500-like graph. Edges carry their true noise."""
    rng = np.random.default_rng(seed)
    truth = [planar_pose(radius_m * np.cos(a), radius_m * np.sin(a) + 0.02 * k, a + np.pi / 2)
             for k, a in enumerate(np.linspace(0, 2 * np.pi * n / lap, n, endpoint=False))]
    cov_o, cov_l = np.diag(ODOM_SIGMA**2), np.diag(LOOP_SIGMA**2)
    edges = []

    def noisy(i: int, j: int, sigma: np.ndarray) -> np.ndarray:
        rel = np.linalg.inv(truth[i]) @ truth[j]
        e = rng.normal(size=3) * sigma
        return rel @ planar_pose(e[0], e[1], e[2])

    for i in range(n - 1):
        edges.append((i, i + 1, noisy(i, i + 1, ODOM_SIGMA), cov_o))
    for j in range(lap, n):
        for i in (j - lap,):
            edges.append((i, j, noisy(i, j, LOOP_SIGMA), cov_l))
    return PoseGraphData(dim=2, poses={i: t for i, t in enumerate(truth)}, edges=edges)


def merge(submaps: list[Submap], config: MappingConfig = CFG):
    m = MapMerger(config)
    for s in submaps:
        m.add_submap(s)
    return m.optimize(incremental=False)


@pytest.fixture(scope="module")
def bench():
    return load_bench()


@pytest.fixture(scope="module")
def graph() -> PoseGraphData:
    return laps(0)


@pytest.fixture(scope="module")
def ref(bench, graph) -> np.ndarray:
    return bench.reference(graph)[0]


def _keep(s: Submap, keep: np.ndarray) -> Submap:
    return Submap(drone_id=s.drone_id, version=s.version, dim=s.dim,
                  kf_times_us=s.kf_times_us, kf_poses=s.kf_poses,
                  edge_kind=s.edge_kind[keep], edge_from=s.edge_from[keep],
                  edge_to_drone=s.edge_to_drone[keep], edge_to=s.edge_to[keep],
                  edge_rel=s.edge_rel[keep], edge_cov=s.edge_cov[keep])


def test_inter_robot_odometry_alone_aligns_every_robot(bench, graph, ref) -> None:
    """No inter-robot closure at all: the hand-over odometry edges place the frames."""
    sp = bench.split(graph, 3, 0.0, seed=1)
    subs = [_keep(s, (s.edge_to_drone == s.drone_id) | (s.edge_kind == EdgeKind.ODOMETRY))
            for s in sp.submaps]
    r = merge(subs)
    assert r.converged and all(r.frame_known.values())
    est = np.concatenate([r.keyframe_poses_world[d] for d in range(3)])
    assert bench.ate_m(est, ref, 2) < 0.5  # the robots' frames are +-10 m apart at random


def test_a_single_closure_aligns_a_robot(bench, graph, ref) -> None:
    """Robot 1 keeps exactly one closure to robot 0 and nothing else across robots."""
    sp = bench.split(graph, 2, 0.0, seed=2, inter_odometry=False)
    s0, s1 = sp.submaps
    inter0 = np.flatnonzero(s0.edge_to_drone != 0)
    keep0 = (s0.edge_to_drone == 0) | (np.arange(len(s0.edge_kind)) == inter0[len(inter0) // 2])
    r = merge([_keep(s0, keep0), _keep(s1, s1.edge_to_drone == 1)])
    assert r.converged and r.frame_known[1], r.frame_reasons
    assert len(r.accepted()) == 1
    est = np.concatenate([r.keyframe_poses_world[d] for d in range(2)])
    assert bench.ate_m(est, ref, 2) < 1.0  # one closure: aligned, drift not corrected


def test_a_drone_with_no_link_is_reported_with_why(bench, graph) -> None:
    sp = bench.split(graph, 2, 0.0, seed=3, inter_odometry=False)
    subs = [_keep(s, s.edge_to_drone == s.drone_id) for s in sp.submaps]
    r = merge(subs)
    unknown = [d for d, k in r.frame_known.items() if not k]
    assert len(unknown) == 1
    assert "no consistent constraint" in r.frame_reasons[unknown[0]]


def test_swarm_support_picks_the_true_closure_among_lone_outliers(bench, graph, ref) -> None:
    """Robot 2 keeps two true closures (to robot 1, which alone saw it) and gets two random
    closures to robot 0: singletons that each fix a frame, outvoted by the agreeing pair;
    they are then rejected by the verification against the merged map."""
    sp = bench.split(graph, 3, 0.0, seed=4, inter_odometry=False)
    rng = np.random.default_rng(4)
    subs = list(sp.submaps)
    s1 = subs[1]
    to2 = np.flatnonzero(s1.edge_to_drone == 2)
    assert not np.any(subs[0].edge_to_drone == 2) and len(to2) > 10
    subs[1] = _keep(s1, (s1.edge_to_drone != 2)
                    | np.isin(np.arange(len(s1.edge_kind)), to2[[3, len(to2) - 3]]))
    base = subs[2]
    n_bad = 2
    bad_rel = np.array([bench.random_rel(rng, 2) for _ in range(n_bad)])
    subs[2] = Submap(
        drone_id=2, version=1, dim=2, kf_times_us=base.kf_times_us, kf_poses=base.kf_poses,
        edge_kind=np.r_[base.edge_kind, [EdgeKind.CLOSURE] * n_bad],
        edge_from=np.r_[base.edge_from, rng.integers(0, base.n_keyframes, n_bad)],
        edge_to_drone=np.r_[base.edge_to_drone, [0] * n_bad],
        edge_to=np.r_[base.edge_to, rng.integers(0, subs[0].n_keyframes, n_bad)],
        edge_rel=np.concatenate([base.edge_rel, bad_rel]),
        edge_cov=np.concatenate([base.edge_cov, base.edge_cov[-1:].repeat(n_bad, 0)]))
    bad = {("closure", 2, len(base.edge_kind) + i) for i in range(n_bad)}
    r = merge(subs)
    assert r.frame_known[2]
    rejected = {("closure", c.drone_id, c.item) for c in r.rejected()}
    assert bad <= rejected and len(rejected) == n_bad
    est = np.concatenate([r.keyframe_poses_world[d] for d in range(3)])
    assert bench.ate_m(est, ref, 2) < 0.5  # closures were taken out: right frame, less shape


@pytest.mark.parametrize("p", [0.5, 0.8])
def test_outliers_rejected_and_the_set_is_order_free(bench, graph, ref, p: float) -> None:
    sp = bench.split(graph, 3, p, seed=5)
    a = merge(sp.submaps)
    b = merge(list(reversed(sp.submaps)))
    rej_a = {("closure", c.drone_id, c.item) for c in a.rejected()}
    rej_b = {("closure", c.drone_id, c.item) for c in b.rejected()}
    assert rej_a == rej_b == sp.outliers
    for d in a.keyframe_poses_world:
        assert np.array_equal(a.keyframe_poses_world[d], b.keyframe_poses_world[d])
    est = np.concatenate([a.keyframe_poses_world[d] for d in range(3)])
    assert bench.ate_m(est, ref, 2) < 0.05


def test_gates_follow_the_units_of_the_data(bench, graph) -> None:
    """The same graph in centimetres (translations x100, their covariances x1e4) gives
    the same decisions: no gate is an absolute distance."""
    cm = PoseGraphData(dim=2, poses={}, edges=[])
    s = np.diag([100.0, 100.0, 1.0])
    for i, t in graph.poses.items():
        u = t.copy()
        u[:2, 3] *= 100.0
        cm.poses[i] = u
    for i, j, rel, cov in graph.edges:
        u = rel.copy()
        u[:2, 3] *= 100.0
        cm.edges.append((i, j, u, s @ cov @ s))
    m_sp = bench.split(graph, 3, 0.6, seed=6)
    c_sp = bench.split(cm, 3, 0.6, seed=6)
    # the outliers' random relative poses are drawn in metres: scale them like the data
    for sub_m, sub_c in zip(m_sp.submaps, c_sp.submaps, strict=True):
        sub_c.edge_rel.setflags(write=True)
        sub_c.edge_rel[:, :2, 3] = 100.0 * sub_m.edge_rel[:, :2, 3]
        sub_c.edge_rel.setflags(write=False)
    rm, rc = merge(m_sp.submaps), merge(c_sp.submaps)
    assert ({(c.drone_id, c.item) for c in rm.rejected()}
            == {(c.drone_id, c.item) for c in rc.rejected()})


def test_drift_retest_can_be_switched_off_and_is_what_keeps_far_closures(bench) -> None:
    """One long loop, odometry only inside each robot, closures only where it returns:
    the re-test against the drift brings back the true closures the plain test rejects."""
    g = laps(7, n=240, lap=120)
    sp = bench.split(g, 2, 0.0, seed=7)
    on = merge(sp.submaps)
    off = merge(sp.submaps, dataclasses.replace(CFG, retest_with_drift=False))
    assert len(on.rejected()) <= len(off.rejected())
    assert not on.rejected()
