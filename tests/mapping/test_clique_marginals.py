"""joint_covariances (one Bayes-tree pass) against gtsam.Marginals, query by query.

The data snooping ranks every accepted closure by a deleted residual built on these
joints; a wrong block (a separator index off by one, a parent's joint freed too early,
the sign of the cross term) would rank the wrong closure. Random graphs in 2D and 3D,
every factor's keys, keys that share no clique, a singular graph, and a full-rank one
gtsam's Cholesky calls indeterminate (answered by QR).
"""

from __future__ import annotations

from pathlib import Path

import gtsam
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from droneswarm.mapping import clique_marginals, read_g2o
from droneswarm.mapping import factors as F
from droneswarm.mapping.clique_marginals import joint_covariances
from droneswarm.mapping.geometry import to_gtsam
from droneswarm.mapping.leave_one_out import loo_chi2


def _graph(seed: int, n: int, n_closures: int, three_d: bool,
           prior: bool = True) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    """A noisy chain of n poses with n_closures random closures (seeded)."""
    rng = np.random.default_rng(seed)
    g = gtsam.NonlinearFactorGraph()
    v = gtsam.Values()
    dof = 6 if three_d else 3
    noise = gtsam.noiseModel.Diagonal.Sigmas(rng.uniform(0.01, 0.2, dof))
    pose_t, between, prior_t = ((gtsam.Pose3, gtsam.BetweenFactorPose3, gtsam.PriorFactorPose3)
                                if three_d else
                                (gtsam.Pose2, gtsam.BetweenFactorPose2, gtsam.PriorFactorPose2))

    def rel() -> gtsam.Pose2 | gtsam.Pose3:
        if three_d:
            return gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(0, 0.3, 3)), rng.normal(0, 1, 3))
        return gtsam.Pose2(*rng.normal(0, 1, 2), rng.normal(0, 0.5))

    pose = pose_t()
    for i in range(n):
        v.insert(i, pose)
        pose = pose.compose(rel())
    if prior:
        g.add(prior_t(0, pose_t(), gtsam.noiseModel.Isotropic.Sigma(dof, 0.01)))
    for i in range(n - 1):
        g.add(between(i, i + 1, rel(), noise))
    for _ in range(n_closures):
        a, b = sorted(rng.choice(n, 2, replace=False))
        g.add(between(int(a), int(b), rel(), noise))
    return g, v


def _factor_keys(g: gtsam.NonlinearFactorGraph) -> list[list[int]]:
    return [list(g.at(i).keys()) for i in range(g.size())]


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(2, 60), closures=st.integers(0, 40),
       three_d=st.booleans())
def test_every_factor_joint_matches_gtsam(seed: int, n: int, closures: int,
                                          three_d: bool) -> None:
    g, v = _graph(seed, n, closures, three_d)
    sets = _factor_keys(g)
    got = joint_covariances(g, v, sets)
    ref = gtsam.Marginals(g, v)
    assert len(got) == len(sets)
    for ks, s in zip(sets, got, strict=True):
        want = ref.jointMarginalCovariance(ks).fullMatrix()
        assert s.shape == want.shape
        np.testing.assert_allclose(s, want, rtol=1e-7, atol=1e-9 * np.abs(want).max())


@pytest.mark.parametrize("three_d", [False, True])
def test_keys_of_no_common_factor_are_answered_too(three_d: bool) -> None:
    g, v = _graph(7, 40, 3, three_d)
    sets = [[0, 39], [5], [3, 20, 31], [10, 11]]
    got = joint_covariances(g, v, sets)
    ref = gtsam.Marginals(g, v)
    for ks, s in zip(sets, got, strict=True):
        np.testing.assert_allclose(s, ref.jointMarginalCovariance(ks).fullMatrix(),
                                   rtol=1e-7, atol=1e-12)


def test_a_singular_graph_is_refused_as_gtsam_refuses_it() -> None:
    g, v = _graph(3, 10, 2, False, prior=False)  # no prior: the gauge is free
    with pytest.raises(RuntimeError):
        gtsam.Marginals(g, v)
    with pytest.raises(RuntimeError):
        joint_covariances(g, v, [[0, 1]])


def test_loo_chi2_is_the_deleted_residual_of_linear_least_squares() -> None:
    """The ranking the snooping uses, from these joints, against the definition: drop the
    factor, solve the linearised rest, and test its residual against its covariance
    plus the rest's uncertainty between its keys (exact for a linear system)."""
    rng = np.random.default_rng(5)
    g = gtsam.NonlinearFactorGraph()
    g.add(gtsam.PriorFactorPose2(0, gtsam.Pose2(), gtsam.noiseModel.Isotropic.Sigma(3, 0.01)))
    v = gtsam.Values()
    for i in range(30):
        v.insert(i, gtsam.Pose2(3.0 * np.cos(i / 5), 3.0 * np.sin(i / 5), i / 5 + 1.57))
    noise = gtsam.noiseModel.Diagonal.Sigmas([0.05, 0.05, 0.02])
    pairs = [(i, i + 1) for i in range(29)] + [(0, 29), (3, 17), (8, 22), (11, 27), (5, 14)]
    for a, b in pairs:  # the truth's relative poses, nudged (a wrong one: (5, 14))
        d = rng.normal(0, [0.05, 0.05, 0.02]) * (20 if (a, b) == (5, 14) else 1)
        g.add(gtsam.BetweenFactorPose2(a, b, v.atPose2(a).between(v.atPose2(b))
                                       .compose(gtsam.Pose2(*d)), noise))
    params = gtsam.LevenbergMarquardtParams()
    params.setRelativeErrorTol(0.0)
    params.setAbsoluteErrorTol(0.0)
    params.setMaxIterations(50)  # to the optimum's rounding: the identity is exact there
    opt = gtsam.LevenbergMarquardtOptimizer(g, v, params).optimize()
    cands = {("f", i): g.at(i) for i in range(g.size()) if abs(np.diff(g.at(i).keys())).sum() > 1}
    loo = loo_chi2(g, opt, cands)
    assert max(loo, key=lambda c: loo[c]) == ("f", g.size() - 1)  # the nudged (5, 14)
    for (_, i), chi in loo.items():
        rest = gtsam.NonlinearFactorGraph()
        for j in range(g.size()):
            if j != i:
                rest.add(g.at(j))
        lin = rest.linearize(opt)
        delta = lin.optimize()
        a, b = g.at(i).linearize(opt).jacobian()
        keys = list(g.at(i).keys())
        dx = np.concatenate([delta.at(k) for k in keys])
        r = b - a @ dx  # the factor's whitened residual at the rest's linear solve
        s = gtsam.Marginals(rest, opt).jointMarginalCovariance(keys).fullMatrix()
        want = float(r @ np.linalg.solve(np.eye(len(r)) + a @ s @ a.T, r))
        assert chi == pytest.approx(want, rel=1e-6, abs=1e-9)


def test_a_constrained_prior_falls_back_to_gtsam() -> None:
    """A zero-sigma prior eliminates to a constrained conditional, which the pass does
    not read: every set is then gtsam's own answer, not an error."""
    g, v = _graph(5, 12, 3, False, prior=False)
    g.add(gtsam.PriorFactorPose2(0, gtsam.Pose2(), gtsam.noiseModel.Constrained.All(3)))
    sets = [[0, 1], [3, 4], [7]]
    with pytest.raises(clique_marginals._Unsupported):  # the pass itself does not read it
        clique_marginals._joint_covariances(g, v, sets)
    got = joint_covariances(g, v, sets)
    ref = gtsam.Marginals(g, v)
    for ks, s in zip(sets, got, strict=True):
        np.testing.assert_array_equal(s, ref.jointMarginalCovariance(ks).fullMatrix())


def _ais2klinik_prefix(shared_data: Path, n_poses: int) -> tuple[gtsam.NonlinearFactorGraph,
                                                                  gtsam.Values]:
    """The first n_poses of ais2klinik and their edges, held by a 1e-6 prior on pose 0
    (as bench/posegraph.py's reference is), at the file's own poses."""
    path = shared_data / "posegraph" / "ais2klinik.g2o"
    if not path.is_file():
        pytest.skip(f"{path} is missing (set DRONESWARM_SHARED_DATA)")
    d = read_g2o(path)
    g = gtsam.NonlinearFactorGraph()
    v = gtsam.Values()
    g.add(F.prior(0, d.poses[0], 1e-6, 1e-6, d.dim))
    for i, j, rel, cov in d.edges:
        if i < n_poses and j < n_poses:
            g.add(F.between(i, j, rel, F.gaussian(cov), d.dim))
    for i in range(n_poses):
        v.insert(i, to_gtsam(d.poses[i], d.dim))
    return g, v


def test_a_graph_cholesky_calls_indeterminate_is_answered_by_qr(shared_data: Path) -> None:
    """ais2klinik's first 10,400 poses are full rank, yet gtsam's Cholesky calls them
    indeterminate (the far poses are known to hundreds of metres against a 1e-6 prior):
    bench/posegraph.py's reference check crashed on it, and the merge's snooping gave up
    silently. QR of the same ordering answers, as gtsam's own joint of that tree does."""
    g, v = _ais2klinik_prefix(shared_data, 10_400)
    with pytest.raises(RuntimeError, match="Indeterminate"):
        gtsam.Marginals(g, v)
    factors = {("f", i): g.at(i) for i in range(g.size() - 40, g.size())}  # the far end
    sets = [list(f.keys()) for f in factors.values()] + [[0, 10_399]]  # and no clique
    got = joint_covariances(g, v, sets)
    tree = g.linearize(v).eliminateMultifrontal(gtsam.Ordering.OrderingType.COLAMD,
                                                gtsam.EliminateQR)
    for ks, s in zip(sets, got, strict=True):
        want = tree.jointMarginalCovariance(ks).fullMatrix()
        np.testing.assert_allclose(s, want, rtol=1e-5, atol=1e-6 * np.abs(want).max())
        w = np.linalg.eigvalsh(s)  # positive semi-definite, to rounding
        assert w.min() > -1e-12 * w.max()
    cov = clique_marginals.marginal_covariance(g, v)
    np.testing.assert_allclose(cov(10_399), got[-1][3:, 3:], rtol=1e-5)
    assert max(np.sqrt(cov(10_399)[0, 0]), np.sqrt(cov(10_399)[1, 1])) > 10.0  # weakly held
    loo = loo_chi2(g, v, factors)  # the reference check's question
    assert all(np.isfinite(c) and c >= 0 for c in loo.values())


def test_the_qr_fallback_still_refuses_a_free_gauge() -> None:
    """QR does not throw on a rank-deficient system; `eliminate` reads its diagonal, so a
    graph without a prior is refused through either factorisation."""
    g, v = _graph(3, 30, 5, True, prior=False)
    with pytest.raises(RuntimeError):
        clique_marginals.eliminate(g.linearize(v))
    with pytest.raises(RuntimeError):
        clique_marginals.marginal_covariance(g, v)
