"""Covariance intersection: conservative where correlation is unknown, and labelled."""

from __future__ import annotations

import numpy as np
import pytest

from droneswarm.fusion import (
    Contribution,
    FusionError,
    Ledger,
    covariance_intersection,
    fuse_information,
    to_information,
)

KEY = ("tag", 3)
MEAN = np.array([1.0, 2.0, -3.0])
COV = np.array([[0.5, 0.1, 0.0], [0.1, 0.8, 0.2], [0.0, 0.2, 0.3]])


def test_naive_self_fusion_halves_covariance_ci_does_not() -> None:
    part = to_information(MEAN, COV)
    y_mat, _ = fuse_information([part, part])
    naive = np.linalg.inv(y_mat)
    assert np.allclose(naive, COV / 2.0, rtol=1e-12)  # overconfident: "two" observations
    for criterion in ("trace", "det"):
        res = covariance_intersection([(MEAN, COV), (MEAN, COV)], criterion=criterion)
        assert np.allclose(res.cov, COV, rtol=1e-9)
        assert np.allclose(res.mean, MEAN, rtol=1e-12)
        assert res.rule == "covariance-intersection" and res.criterion == criterion


def test_ci_picks_the_better_axis_of_each_and_stays_consistent() -> None:
    pa, pb = np.diag([0.1, 4.0, 1.0]), np.diag([4.0, 0.1, 1.0])
    res = covariance_intersection([(np.zeros(3), pa), (np.ones(3), pb)])
    assert 0.0 < res.omegas[0] < 1.0 and sum(res.omegas) == pytest.approx(1.0)
    assert np.trace(res.cov) < min(np.trace(pa), np.trace(pb))
    # Consistent for every correlation: P_ci >= the true covariance of the CI estimate
    # when the two errors are fully correlated (the worst case).
    w = res.omegas[0]
    k_a = res.cov @ (w * np.linalg.inv(pa))
    k_b = res.cov @ ((1 - w) * np.linalg.inv(pb))
    sa, sb = np.linalg.cholesky(pa), np.linalg.cholesky(pb)
    true_cov = (k_a @ sa + k_b @ sb) @ (k_a @ sa + k_b @ sb).T  # errors e_a = sa u, e_b = sb u
    assert np.linalg.eigvalsh(res.cov - true_cov).min() > -1e-12
    det = covariance_intersection([(np.zeros(3), pa), (np.ones(3), pb)], criterion="det")
    assert np.linalg.det(det.cov) <= np.linalg.det(res.cov) + 1e-12


def test_ledger_records_the_rule_and_does_not_double_count_correlated() -> None:
    ledger = Ledger()
    ledger.add(Contribution.from_mean_cov(1, 0, 0, KEY, MEAN, COV))
    assert ledger.belief(KEY).rule == "information-sum"
    # The same information, re-observed through a pose fused from it: correlated.
    ledger.add(Contribution.from_mean_cov(2, 0, 0, KEY, MEAN, COV, correlated=True))
    b = ledger.belief(KEY)
    assert b.rule == "covariance-intersection"
    assert np.allclose(b.cov, COV, rtol=1e-9)  # not halved
    assert b.n_accepted == 2


def test_ci_bad_input_names_the_estimate() -> None:
    with pytest.raises(FusionError, match=r"estimates\[1\].cov is not positive definite"):
        covariance_intersection([(MEAN, COV), (MEAN, -COV)])
    with pytest.raises(FusionError, match="criterion"):
        covariance_intersection([(MEAN, COV)], criterion="max")
