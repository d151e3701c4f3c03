"""The information-form algebra: the textbook four-robot case and the 1/K law."""

from __future__ import annotations

import numpy as np
import pytest

from droneswarm.fusion import (
    Contribution,
    FusionError,
    Ledger,
    drones_needed_for_std,
    fuse_information,
    fused_std,
    to_information,
)

TRUTH = np.array([4.0, -2.0, 1.0])
COVS = [np.diag(v) for v in ([0.50, 0.80, 0.30], [1.20, 0.40, 0.90],
                             [0.70, 1.50, 0.60], [2.00, 1.80, 2.20])]
KEY = ("tag", 1)


def textbook_observations() -> list[np.ndarray]:
    rng = np.random.default_rng(7)
    return [rng.multivariate_normal(TRUTH, p) for p in COVS]


def test_textbook_four_robots_match_centralized_weighted_least_squares() -> None:
    zs = textbook_observations()
    assert [round(float(np.trace(p)), 2) for p in COVS] == [1.60, 2.50, 2.80, 6.00]
    ledger = Ledger()
    for i, (z, p) in enumerate(zip(zs, COVS, strict=True)):
        assert ledger.add(Contribution.from_mean_cov(i + 1, 0, 0, KEY, z, p)).ok
    b = ledger.belief(KEY)
    assert round(float(np.trace(b.cov)), 3) == 0.563
    assert np.trace(b.cov) < min(np.trace(p) for p in COVS)
    assert (np.diag(b.cov) < np.min([np.diag(p) for p in COVS], axis=0)).all()
    # Centralized weighted least squares over all 12 scalar observations.
    h = np.vstack([np.eye(3)] * 4)
    w = np.linalg.inv(np.block([[COVS[i] if i == j else np.zeros((3, 3)) for j in range(4)]
                                for i in range(4)]))
    cov_wls = np.linalg.inv(h.T @ w @ h)
    mean_wls = cov_wls @ h.T @ w @ np.concatenate(zs)
    assert np.abs(b.mean - mean_wls).max() < 1e-12
    assert np.abs(b.cov - cov_wls).max() < 1e-12
    assert b.rule == "information-sum" and b.n_accepted == 4 and b.n_rejected == 0


def test_information_sum_is_the_fusion() -> None:
    zs = textbook_observations()
    parts = [to_information(z, p) for z, p in zip(zs, COVS, strict=True)]
    y_mat, y_vec = fuse_information(parts)
    b = Ledger()
    for i, (z, p) in enumerate(zip(zs, COVS, strict=True)):
        b.add(Contribution.from_mean_cov(i, 0, 0, KEY, z, p))
    belief = b.belief(KEY)
    assert np.allclose(belief.Y, y_mat, rtol=1e-14, atol=0)
    assert np.allclose(belief.y, y_vec, rtol=1e-14, atol=1e-14)
    assert np.allclose(belief.mean, np.linalg.solve(y_mat, y_vec), rtol=1e-13)


@pytest.mark.parametrize("k", [1, 2, 5, 16, 100])
def test_one_over_k_law(k: int) -> None:
    sigma = 0.8
    ledger = Ledger()
    rng = np.random.default_rng(k)
    for i in range(k):
        z = TRUTH + rng.normal(0, sigma, 3)
        ledger.add(Contribution.from_mean_std(i, 0, 0, KEY, z, sigma))
    b = ledger.belief(KEY)
    assert np.allclose(np.diag(b.cov), sigma ** 2 / k, rtol=1e-12)
    assert fused_std(sigma, k) == pytest.approx(float(np.sqrt(b.cov[0, 0])), rel=1e-12)


def test_drones_needed_for_std() -> None:
    assert drones_needed_for_std(1.0, 1.0) == 1
    assert drones_needed_for_std(1.0, 0.5) == 4
    assert drones_needed_for_std(0.8, 0.2) == 16
    assert drones_needed_for_std(1.0, 0.3) == 12  # 11.1 -> 12
    assert drones_needed_for_std(0.2, 1.0) == 1
    for sigma, target in [(0.8, 0.2), (1.0, 0.3), (2.5, 0.7)]:
        k = drones_needed_for_std(sigma, target)
        assert fused_std(sigma, k) <= target < fused_std(sigma, k - 1) if k > 1 else True
    with pytest.raises(FusionError, match="target_std_m"):
        drones_needed_for_std(1.0, 0.0)
    with pytest.raises(FusionError, match="sigma_single_m"):
        drones_needed_for_std(float("nan"), 1.0)


def test_config_overrides_by_name() -> None:
    from droneswarm.errors import ConfigError
    from droneswarm.fusion import FusionConfig

    cfg = FusionConfig().with_overrides({"gate_confidence": "0.99", "trust_min_gated": "7"})
    assert cfg.gate_confidence == 0.99 and cfg.trust_min_gated == 7
    assert FusionConfig().with_overrides({"ci_criterion": "det"}).ci_criterion == "det"
    with pytest.raises(ConfigError, match="fusion.gate_confidence"):
        FusionConfig().with_overrides({"gate_confidence": "1.5"})
    with pytest.raises(ConfigError, match="not a setting"):
        FusionConfig().with_overrides({"gate_confidance": "0.9"})
    with pytest.raises(ConfigError, match="is not of type int"):
        FusionConfig().with_overrides({"trust_min_gated": "many"})
