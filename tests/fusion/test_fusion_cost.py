"""Cost that does not grow with the flight, counted (bench/fusion.py times it): the gate's
step count does not grow with the outliers, and a query after one new contribution
evaluates that key only."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from droneswarm.fusion import Contribution, FusionConfig, Ledger, evaluation, levels, robust


def one_key_rows(n: int, outliers: float, seed: int) -> tuple[robust.Rows, np.ndarray]:
    rng = np.random.default_rng(seed)
    led = Ledger()
    var = rng.uniform(0.05, 1.0, (n, 3))
    means = rng.normal(size=(n, 3)) * np.sqrt(var)
    out = rng.random(n) < outliers
    means[out] += rng.normal(size=(int(out.sum()), 3)) * 30.0
    covs = np.zeros((n, 3, 3))
    covs[:, [0, 1, 2], [0, 1, 2]] = var
    led.add_arrays(np.arange(n) % 8 + 1, np.arange(n) // 8, 0, "k", means, covs)
    store = led._h.stores[3]  # noqa: SLF001 - the rows as the ledger holds them
    store.derive()
    ks = led._h.keys["k"]  # noqa: SLF001
    idx = ks.rows(store, led._h.src.rank, led._h.src.rank_version)  # noqa: SLF001
    src = store.src[idx]
    new = np.r_[True, src[1:] != src[:-1]]
    rows = robust.Rows(np.zeros(n, dtype=np.int64), 1, np.cumsum(new) - 1,
                       np.zeros(int(new.sum()), dtype=np.int64), idx, store.rec, 6, 3)
    return rows, out[idx]  # store rows are in arrival order: the outliers in row order


@pytest.mark.parametrize("outliers", [0.0, 0.05, 0.2, 0.4])
def test_gate_steps_do_not_grow_with_the_outliers(outliers: float) -> None:
    """The old gate removed one row per step while more than half failed (hundreds of
    steps at 5%); the robust start leaves a couple of batch steps whatever the share."""
    rows, out = one_key_rows(4000, outliers, seed=int(outliers * 100))
    res = robust.gate(rows, np.ones(rows.m, dtype=bool), 3, 0.9999, 8, 0.99999)
    assert res.converged and res.steps <= 3
    assert not res.active[out].any()  # every 30 m outlier is out
    assert res.active[~out].mean() > 0.99


def test_a_query_after_one_add_evaluates_only_that_key(monkeypatch: pytest.MonkeyPatch,
                                                      ) -> None:
    led = Ledger(FusionConfig())
    rng = np.random.default_rng(1)
    n = 20_000
    keys = [("tag", int(k)) for k in (np.arange(n) // 8) % 200]
    means = rng.normal(size=(n, 3))
    means[np.arange(n) % 8 == 7] += 5.0  # source 8 lies: one more trust level
    led.add_arrays(np.arange(n) % 8 + 1, np.arange(n) // 8, 0, keys, means,
                   np.tile(np.eye(3), (n, 1, 1)))
    led.beliefs()
    assert led.quarantined_sources() == [8]
    seen: list[int] = []
    real = evaluation.evaluate

    def spy(store: Any, specs: Any, *args: Any) -> Any:
        seen.append(sum(len(s[1]) for s in specs))
        return real(store, specs, *args)

    monkeypatch.setattr(levels, "evaluate", spy)
    led.add(Contribution.from_mean_std(1, 10**6, 0, ("tag", 3), [0.0, 0.0, 0.0], 1.0))
    led.belief(("tag", 3))
    # One evaluation per trust level, each of that key's rows only (not 20,001).
    m = keys.count(("tag", 3)) + 1
    assert m < 120 and seen == [m, m]
