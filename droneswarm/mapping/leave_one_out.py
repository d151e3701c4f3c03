"""Leave-one-out (deleted-residual) chi2 of accepted factors, from one factorization.

A constraint that is included can bend the estimate towards itself until its own residual
looks small: a wrong closure at a weakly held place passes any test at the optimum it
helped to make. The deleted residual asks instead how well the *other* factors predict
it. For a whitened linearised factor (A, b) with joint marginal covariance S of its keys at
the full solution, the leave-one-out chi2 is b^T (I - A S A^T)^-1 b (the standardized
deleted residual of linear least squares), exact at the linearisation point.
innovation_chi2 is the same question asked at a solve without the factor, where the
linearisation is the others' (b^T (I + A S A^T)^-1 b): first-order exact for a factor
whose error is far from linear at the solve that holds it.
"""

from __future__ import annotations

import gtsam
import numpy as np

from droneswarm.mapping.clique_marginals import joint_covariances


def loo_chi2(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
             factors: dict[tuple, gtsam.NonlinearFactor]) -> dict[tuple, float]:
    """Deleted-residual chi2 of each factor (already in graph) at values; inf if singular.
    The joint marginals come from one pass over one elimination (clique_marginals)."""
    items = list(factors.items())
    covs = joint_covariances(graph, values, [list(f.keys()) for _, f in items])
    out: dict[tuple, float] = {}
    for (cid, f), s in zip(items, covs, strict=True):
        lin = f.linearize(values)
        a, b = lin.jacobian()
        m = np.eye(len(b)) - a @ s @ a.T
        try:
            out[cid] = float(b @ np.linalg.solve(m, b))
        except np.linalg.LinAlgError:
            out[cid] = float("inf")
        if not out[cid] >= 0:
            out[cid] = float("inf")
    return out


def innovation_chi2(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
                    factor: gtsam.NonlinearFactor) -> float:
    """chi2 of a factor not in graph against values, graph's solve, with the joint
    marginal covariance S of its keys there: b^T (I + A S A^T)^-1 b (whitened A, b).
    Raises RuntimeError when graph has no marginals (singular)."""
    lin = factor.linearize(values)
    a, b = lin.jacobian()
    (s,) = joint_covariances(graph, values, [list(factor.keys())])
    return float(b @ np.linalg.solve(np.eye(len(b)) + a @ s @ a.T, b))
