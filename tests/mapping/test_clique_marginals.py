"""joint_covariances (one Bayes-tree pass) against gtsam.Marginals, query by query.

The data snooping ranks every accepted closure by a deleted residual built on these
joints; a wrong block (a separator index off by one, a parent's joint freed too early,
the sign of the cross term) would rank the wrong closure. Random graphs in 2D and 3D,
every factor's keys, keys that share no clique, and a singular graph.
"""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from droneswarm.mapping import clique_marginals
from droneswarm.mapping.clique_marginals import joint_covariances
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
