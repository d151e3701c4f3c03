"""Robust before precise: the confident liar, trust and quarantine, conflict reports."""

from __future__ import annotations

import numpy as np
import pytest
from fusion_data import landmark_stream
from test_fusion_information import COVS, KEY, TRUTH, textbook_observations

from droneswarm.fusion import (
    Contribution,
    FusionConfig,
    Ledger,
    NoEstimateError,
    chi2_bound,
    fuse_information,
    to_information,
)


def test_chi2_bound_default() -> None:
    assert FusionConfig().gate_confidence == 0.997
    assert chi2_bound(0.997, 3) == pytest.approx(13.931, abs=1e-3)


def test_confident_liar_is_rejected_and_error_comes_back() -> None:
    zs = textbook_observations()
    liar_mean = TRUTH + np.array([10.0, 0.0, 0.0])
    liar_cov = np.diag([0.01, 0.01, 0.01])
    # The plain sum (the textbook code) is dragged to the liar.
    parts = [to_information(z, p) for z, p in zip(zs, COVS, strict=True)]
    honest = np.linalg.solve(*fuse_information(parts))
    plain = np.linalg.solve(*fuse_information(parts + [to_information(liar_mean, liar_cov)]))
    honest_err = float(np.linalg.norm(honest - TRUTH))
    plain_err = float(np.linalg.norm(plain - TRUTH))
    ledger = Ledger()
    for i, (z, p) in enumerate(zip(zs, COVS, strict=True)):
        ledger.add(Contribution.from_mean_cov(i + 1, 0, 0, KEY, z, p))
    ledger.add(Contribution.from_mean_cov(5, 0, 0, KEY, liar_mean, liar_cov))
    b = ledger.belief(KEY)
    gated_err = float(np.linalg.norm(b.mean - TRUTH))
    assert plain_err > 9.0  # the liar owns the plain sum
    assert abs(gated_err - honest_err) <= 0.05 * honest_err
    assert b.rejected_ids == ((5, 0),)
    assert b.accepted_ids == ((1, 0), (2, 0), (3, 0), (4, 0))
    assert b.conflict is None


def test_persistent_liar_is_quarantined_and_reported_until_cleared() -> None:
    stream = landmark_stream(21, n_sources=4, per_source=10, liar=True)
    ledger = Ledger()
    ledger.add_many(stream)
    trust = ledger.trust()
    assert trust["liar"].faulty and trust["liar"].rejected == 10
    assert "quarantined" in trust["liar"].evidence and "chi-squared" in trust["liar"].evidence
    assert not any(t.faulty for s, t in trust.items() if s != "liar")
    for b in ledger.beliefs().values():
        assert b.quarantined_sources == ("liar",)
        assert "rejected by the chi-squared gate" in b.quarantine_evidence[0]
        assert b.n_quarantined == 5 and b.n_accepted == 20
        assert all(s != "liar" for s, _ in b.accepted_ids)
    ledger.clear_quarantine("liar")
    assert not ledger.trust()["liar"].faulty
    assert ledger.trust()["liar"].cleared_through == 9
    b = ledger.beliefs()[("tag", 1)]
    assert b.quarantined_sources == () and b.n_rejected == 5  # gated again, not quarantined
    # It keeps lying: quarantined again on the new evidence.
    truth_offset = [8.0, 0.0, 0.0]
    ledger.add_many(Contribution.from_mean_cov(
        "liar", q, 0, ("tag", 1), ledger.belief(("tag", 1)).mean + truth_offset,
        np.eye(3) * 0.01) for q in range(10, 16))
    assert ledger.trust()["liar"].faulty


def test_two_consistent_clusters_are_reported_not_averaged() -> None:
    rng = np.random.default_rng(3)
    here, there = np.array([0.0, 0.0, 0.0]), np.array([6.0, 0.0, 0.0])
    ledger = Ledger()
    for q in range(10):
        ledger.add(Contribution.from_mean_std(1, q, 0, KEY, here + rng.normal(0, 0.3, 3), 0.3))
        ledger.add(Contribution.from_mean_std(2, q, 0, KEY, there + rng.normal(0, 0.3, 3),
                                              0.3))
    b = ledger.belief(KEY)
    assert b.in_conflict and b.conflict is not None
    a, c = b.conflict.clusters
    assert {a.sources, c.sources} == {(1,), (2,)}
    # The belief is one of the places somebody saw, never the midpoint.
    assert min(np.linalg.norm(b.mean - here), np.linalg.norm(b.mean - there)) < 0.5
    assert b.n_accepted == 10 and b.n_conflicting == 10 and b.n_rejected == 0
    assert "two clusters disagree" in b.conflict.describe()
    assert not any(t.faulty for t in ledger.trust().values())  # nobody is blamed


def test_one_liar_against_a_consensus_is_not_a_conflict() -> None:
    stream = landmark_stream(8, n_sources=4, per_source=4, keys=(KEY,), liar=True)
    ledger = Ledger(FusionConfig(trust_min_gated=100))
    ledger.add_many(stream)
    b = ledger.belief(KEY)
    assert b.conflict is None
    assert {s for s, _ in b.rejected_ids} == {"liar"}


def test_everything_quarantined_means_no_estimate() -> None:
    ledger = Ledger(FusionConfig(trust_min_gated=3))
    ledger.add_many(landmark_stream(2, n_sources=3, per_source=4, keys=(KEY,)))
    ledger.add(Contribution.from_mean_std("liar", 100, 0, ("tag", 9), [0, 0, 0], 0.1))
    assert ledger.trust()["liar"].rejected == 4 and ledger.trust()["liar"].accepted == 1
    assert "liar" in ledger.quarantined_sources()
    with pytest.raises(NoEstimateError, match="quarantined"):
        ledger.belief(("tag", 9))
    assert ("tag", 9) not in ledger.beliefs()
    with pytest.raises(NoEstimateError, match="no contribution"):
        ledger.belief(("tag", 404))
