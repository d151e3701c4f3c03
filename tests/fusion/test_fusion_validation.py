"""One validation for every entry point: ranges checked, bad rows refused with their field,
nothing half-stored, non-finite fused results refused with a reason, canonical order."""

from __future__ import annotations

import numpy as np
import pytest

from droneswarm.fusion import (
    Contribution,
    InvalidContributionError,
    Ledger,
    NoEstimateError,
    TargetTracker,
)

KEY = ("tag", 1)
EYE = np.eye(3)


def arrays(n: int) -> tuple[np.ndarray, np.ndarray]:
    return np.zeros((n, 3)), np.tile(EYE, (n, 1, 1))


@pytest.mark.parametrize(("sources", "seqs", "times", "field"), [
    ([None, 2], [0, 0], 0, "source"),
    ([1.0, 2], [0, 0], 0, "source"),
    ([True, 2], [0, 0], 0, "source"),
    (np.array([2**64 - 1, 2], dtype=np.uint64), [0, 0], 0, "source"),
    ([1, 2], np.array([0.0, 1.5]), 0, "seq"),
    ([1, 2], np.array([2**64 - 1, 0], dtype=np.uint64), 0, "seq"),
    ([1, 2], [0, 2**40], 0, "seq"),
    ([1, 2], [0, 0], [2**63, 0], "time_us"),
    ([1, 2], [0, 0], np.array([0.5, 0.0]), "time_us"),
])
def test_add_arrays_refuses_every_out_of_range_column(sources: object, seqs: object,
                                                      times: object, field: str) -> None:
    led = Ledger()
    means, covs = arrays(2)
    res = led.add_arrays(sources, seqs, times, KEY, means, covs)  # type: ignore[arg-type]
    assert res.invalid >= 1 and {e.field for e in res.errors} == {field}
    assert res.accepted + res.invalid == 2
    assert len(led) == res.accepted and led.stats.invalid == res.invalid
    if res.accepted:
        assert led.belief(KEY).n_accepted == res.accepted
    assert all(isinstance(s, int | str) for s in led.trust())  # no wrapped -1, no None


def test_add_many_with_a_time_past_int64_loses_nothing_else() -> None:
    led = Ledger()
    good = Contribution.from_mean_std(1, 0, 0, KEY, [0, 0, 0], 1.0)
    bad = Contribution.from_mean_std(2, 0, 2**63, ("tag", 2), [0, 0, 0], 1.0)
    res = led.add_many([good, bad])
    assert (res.accepted, res.invalid) == (1, 1) and res.errors[0].field == "time_us"
    assert led.keys() == [KEY]  # no phantom key
    with pytest.raises(InvalidContributionError, match="now_us"):
        led.add(good, now_us=1.5)  # type: ignore[arg-type]


@pytest.mark.parametrize("key", [("tag", True), ("tag", 1.0), ("tag", float("nan")), None,
                                 ("tag", [1]), ("tag", {"a": 1}), 2.5])
def test_keys_with_bool_float_nan_or_other_parts_are_refused(key: object) -> None:
    led = Ledger()
    led.add(Contribution.from_mean_std(1, 0, 0, ("tag", 1), [0, 0, 0], 1.0))
    res = led.add(Contribution.from_mean_std(1, 1, 0, key, [0, 0, 0], 1.0))  # type: ignore[arg-type]
    assert res.status == "invalid" and res.error is not None and res.error.field == "key"
    means, covs = arrays(2)
    out = led.add_arrays(1, [5, 6], 0, [("tag", 3), key], means, covs)
    assert (out.accepted, out.invalid) == (1, 1) and out.errors[0].field == "key"
    assert led.keys() == [("tag", 1), ("tag", 3)]


def test_numpy_int_key_parts_are_normalised() -> None:
    a, b = Ledger(), Ledger()
    a.add(Contribution.from_mean_std(1, 0, 0, ("tag", np.int64(3)), [0, 0, 0], 1.0))
    b.add(Contribution.from_mean_std(1, 0, 0, ("tag", 3), [0, 0, 0], 1.0))
    assert a.keys() == [("tag", 3)] and type(a.keys()[0][1]) is int  # type: ignore[index]
    assert a.belief(("tag", 3)) == b.belief(("tag", 3))


def test_a_non_finite_fused_result_is_refused_with_a_reason() -> None:
    led = Ledger()
    for s in (1, 2):
        assert led.add(Contribution.from_mean_std(s, 0, 0, KEY, [1.5e308, 0, 0], 1.0)).ok
    with pytest.raises(NoEstimateError, match="not finite"):
        led.belief(KEY)
    assert KEY not in led.beliefs()


def test_beliefs_and_keys_are_in_canonical_order() -> None:
    keys = [("tag", 10), "b", 7, ("tag", 2), ("a", 1), "a", 3]
    one, two = Ledger(), Ledger()
    for i, k in enumerate(keys):
        one.add(Contribution.from_mean_std(1, i, 0, k, [0, 0, 0], 1.0))
    for i, k in reversed(list(enumerate(keys))):
        two.add(Contribution.from_mean_std(1, i, 0, k, [0, 0, 0], 1.0))
    want = [3, 7, "a", "b", ("a", 1), ("tag", 2), ("tag", 10)]
    assert one.keys() == two.keys() == want
    assert list(one.beliefs()) == list(two.beliefs()) == want


def test_shape_errors_raise_before_anything_is_stored() -> None:
    led = Ledger()
    means, covs = arrays(3)
    with pytest.raises(InvalidContributionError, match="shape"):
        led.add_arrays([1, 2, 3], [0, 1], 0, KEY, means, covs)
    with pytest.raises(InvalidContributionError, match="needs 3"):
        led.add_arrays([1, 2], [0, 1, 2], 0, KEY, means, covs)
    assert len(led) == 0 and led.keys() == []


def test_tracker_refuses_what_the_ledger_refuses() -> None:
    trk = TargetTracker()
    for bad in (Contribution.from_mean_std(1, 0, 2**63, "t", [0, 0, 0], 1.0),
                Contribution.from_mean_std(True, 0, 0, "t", [0, 0, 0], 1.0),  # type: ignore[arg-type]
                Contribution.from_mean_std(1, 0, 0, ("t", 1.5), [0, 0, 0], 1.0)):
        assert trk.add(bad).status == "invalid"
    assert trk.add("not a contribution").status == "invalid"  # type: ignore[arg-type]
    assert trk.invalid == 4 and len(trk) == 0
