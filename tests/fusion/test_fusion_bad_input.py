"""Bad input: a clear error naming the field and the source, counted; belief unchanged."""

from __future__ import annotations

import numpy as np
import pytest

from droneswarm.fusion import Contribution, InvalidContributionError, Ledger

KEY = ("tag", 4)
GOOD = Contribution.from_mean_std(1, 0, 0, KEY, [1.0, 2.0, 3.0], 0.5)

BAD = [
    (Contribution.from_mean_cov(7, 1, 0, KEY, [np.nan, 0, 0], np.eye(3)), "mean", "NaN"),
    (Contribution.from_mean_cov(7, 2, 0, KEY, [0, 0, 0], np.diag([np.inf, 1.0, 1.0])),
     "cov", "NaN"),
    (Contribution.from_mean_cov(7, 3, 0, KEY, [0, 0, 0], [[1, 0.5, 0], [0, 1, 0], [0, 0, 1]]),
     "cov", "not symmetric"),
    (Contribution.from_mean_cov(7, 4, 0, KEY, [0, 0, 0], [[1, 2, 0], [2, 1, 0], [0, 0, 1]]),
     "cov", "not positive definite"),
    (Contribution.from_mean_cov(7, 5, 0, KEY, [0, 0, 0], np.diag([1.0, 0.0, 1.0])),
     "cov", "std <= 0"),
    (Contribution.from_mean_std(7, 6, 0, KEY, [0, 0, 0], [1.0, -1.0, 1.0]), "std", "> 0"),
    (Contribution.from_mean_std(7, 7, 0, KEY, [0, 0, 0], 0.0), "std", "> 0"),
    (Contribution.from_mean_cov(7, 8, 0, KEY, [0, 0], np.eye(2)), "mean", "dimension 2"),
    (Contribution.from_mean_cov(7, 9, 0, KEY, [0, 0, 0], np.eye(2)), "cov", "shape"),
    (Contribution.from_mean_cov(7, 10, 10**12, KEY, [0, 0, 0], np.eye(3)), "time_us",
     "future"),
    (Contribution.from_mean_cov(7, -1, 0, KEY, [0, 0, 0], np.eye(3)), "seq", "2^40"),
    (Contribution.from_information(7, 11, 0, KEY, np.diag([1.0, 1e-14, 1.0]), [0, 0, 0]),
     "Y", "ill-conditioned"),
    (Contribution.from_mean_cov(7, 12, 0, KEY, ["a", 0, 0], np.eye(3)), "mean",
     "not an array of numbers"),
    (Contribution.from_mean_cov(None, 13, 0, KEY, [0, 0, 0], np.eye(3)),  # type: ignore[arg-type]
     "source", "int or a str"),
    # Finite on the way in, but the mean x = Y^-1 y the store derives would be infinite.
    (Contribution.from_information(7, 14, 0, KEY, np.eye(3) * 1e-3, [1e306, 0, 0]),
     "Y", "overflows"),
    (Contribution.from_mean_cov(7, 15, 0, KEY, [1e306, 0, 0], np.eye(3) * 1e-3),
     "cov", "overflows"),
]


@pytest.mark.parametrize(("bad", "field", "text"), BAD)
def test_bad_contribution_is_named_counted_and_changes_nothing(
    bad: Contribution, field: str, text: str,
) -> None:
    ledger = Ledger()
    ledger.add(GOOD)
    before = ledger.belief(KEY)
    res = ledger.add(bad, now_us=0)
    assert res.status == "invalid" and res.error is not None
    assert res.error.field == field and res.error.source == bad.source
    assert text in str(res.error) and repr(bad.source) in str(res.error)
    with pytest.raises(InvalidContributionError):
        res.raise_for_error()
    after = ledger.belief(KEY)
    assert after == before and np.isfinite(after.mean).all() and np.isfinite(after.cov).all()
    assert ledger.stats.invalid == 1 and ledger.stats.invalid_by_field == {field: 1}
    assert len(ledger) == 1


def test_bad_items_in_a_batch_do_not_stop_the_good_ones() -> None:
    ledger = Ledger()
    batch = [GOOD] + [b for b, _, _ in BAD] + [
        Contribution.from_mean_std(2, 0, 0, KEY, [1.1, 2.0, 3.0], 0.5)]
    res = ledger.add_many(batch, now_us=0)
    assert (res.accepted, res.invalid) == (2, len(BAD))
    assert ledger.belief(KEY).n_accepted == 2
    assert ledger.trust()[7].invalid == len(BAD) - 1  # one of them has source None


def test_validate_raises_at_the_boundary() -> None:
    with pytest.raises(InvalidContributionError, match="field 'cov'"):
        BAD[1][0].validate()
    GOOD.validate()
    assert np.allclose(GOOD.Y, np.eye(3) * 4.0)


def test_add_arrays_reports_each_bad_row() -> None:
    ledger = Ledger()
    means = np.zeros((4, 3))
    covs = np.stack([np.eye(3)] * 4)
    means[1, 0] = np.nan
    covs[2, 1, 1] = -1.0
    res = ledger.add_arrays([1, 2, 3, 4], [0, 0, 0, 0], [0, 0, 0, 99_000_000], KEY, means, covs,
                            now_us=0)
    assert (res.accepted, res.invalid) == (1, 3)
    assert sorted((e.source, e.field) for e in res.errors) == [
        (2, "mean"), (3, "cov"), (4, "time_us")]


def test_add_arrays_with_an_int_array_of_sources_names_the_source() -> None:
    ledger = Ledger()
    means = np.zeros((3, 3))
    means[2, 1] = np.inf
    res = ledger.add_arrays(np.array([5, 6, 7]), np.arange(3), 0, [KEY, KEY, ("tag", 9)],
                            means, np.stack([np.eye(3)] * 3))
    assert (res.accepted, res.invalid) == (2, 1)
    err = res.errors[0]
    assert (err.source, err.seq, err.key, err.field) == (7, 2, ("tag", 9), "mean")
    assert isinstance(err.source, int) and sorted(ledger.trust()) == [5, 6, 7]
