"""Incremental state never changes a result: a ledger built by many small adds and queried
between them equals a ledger built from the same set in one batch, bit for bit.

The ledger keeps these across queries: the robust-start centre of each long source block
on a key (evaluation.CENTRE_MIN_ROWS), dropped when that source's rows on the key change or
re-read from the block's sorted means (kept per long block, new means inserted), a long
key's records gathered for the gate (keys.COLS_MIN_ROWS), updated by inserts, and whether
a key ever held a row out of the fusion (its live filter skipped until then). The
hypothesis test lowers both thresholds so small sets reach them; the last test uses the
shipped thresholds on a key of thousands of rows. Equivocations, a liar
(quarantined part way), correlated rows and outliers all go through the cached paths.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from droneswarm.fusion import Contribution, Ledger, evaluation, keys


def _stream(seed: int, n_keys: int, n_src: int, per: int, outliers: float, liar: bool,
            n_equivocations: int, correlated: bool) -> list[Contribution]:
    rng = np.random.default_rng(seed)
    truths = rng.uniform(-20, 20, (n_keys, 3))
    out: list[Contribution] = []
    for s in range(1, n_src + 1):
        seq = 0
        for k in range(n_keys):
            for _ in range(int(rng.integers(1, per + 1))):
                a = rng.normal(size=(3, 3)) * 0.2
                cov = a @ a.T + np.diag(rng.uniform(0.05, 0.8, 3))
                mean = truths[k] + rng.multivariate_normal(np.zeros(3), cov)
                if rng.random() < outliers:
                    mean = mean + rng.normal(size=3) * 25.0
                if liar and s == n_src:
                    mean = truths[k] + np.array([4.0, 0.0, 0.0]) + rng.normal(size=3) * 0.05
                    cov = np.eye(3) * 0.01
                out.append(Contribution.from_mean_cov(s, seq, 1000 * seq, ("tag", k), mean,
                                                      cov))
                seq += 1
    for j in range(min(n_equivocations, len(out))):  # same id, other content (or key)
        x = out[int(rng.integers(0, len(out)))]
        key = ("tag", (x.key[1] + j) % n_keys)  # type: ignore[index]
        out.append(Contribution.from_mean_cov(x.source, x.seq, x.time_us, key,
                                              x.mean + 0.5 + j, x.cov))
    if correlated:
        for q, x in enumerate(out[:3]):
            out.append(Contribution.from_mean_cov("relay", q, 0, x.key, x.mean + 0.01, x.cov,
                                                  correlated=True))
    return out


def _incremental(stream: list[Contribution], rng: np.random.Generator) -> Ledger:
    """Add in a shuffled order, in small batches, querying caches into use in between."""
    ledger = Ledger()
    order = rng.permutation(len(stream))
    at = 0
    while at < len(order):
        step = int(rng.integers(1, 12))
        batch = [stream[i] for i in order[at: at + step]]
        at += step
        if len(batch) == 1:
            ledger.add(batch[0])
        else:
            ledger.add_many(batch)
        roll = rng.random()
        if roll < 0.5:
            key = batch[-1].key
            try:
                ledger.belief(key)
            except KeyError:
                pass
        elif roll < 0.7:
            ledger.beliefs()
        elif roll < 0.8:
            ledger.trust()
    return ledger


def _assert_centres_fresh(ledger: Ledger) -> None:
    """Every kept block centre is the median of that block's rows as they are now."""
    h = ledger._h
    for ks in h.key_list:
        if not ks.centres:
            continue
        store = h.stores[ks.d]
        rows = ks.rows(store, h.src.rank, h.src.rank_version)
        for code, centre in ks.centres.items():
            mine = rows[(store.src[rows] == code) & store.live[rows] & ~store.corr[rows]]
            assert mine.size, (ks.key, code)
            v = np.sort(store.xv[:, mine], axis=1)
            n = mine.size
            want = v[:, (n - 1) // 2] * 0.5 + v[:, n // 2] * 0.5
            assert np.array(centre).tobytes() == want.tobytes(), (ks.key, code)


def _assert_same(a: Ledger, b: Ledger) -> None:
    ba, bb = a.beliefs(), b.beliefs()
    assert list(ba) == list(bb)
    for k in ba:
        assert ba[k] == bb[k], k
        assert ba[k].mean.tobytes() == bb[k].mean.tobytes()
    assert a.quarantined_sources() == b.quarantined_sources()
    assert a.trust() == b.trust()
    assert a.equivocated_ids() == b.equivocated_ids()


@settings(max_examples=40, deadline=None, derandomize=True)
@given(seed=st.integers(0, 10_000), order_seed=st.integers(0, 10_000),
       n_keys=st.integers(1, 3), n_src=st.integers(2, 6), per=st.integers(2, 30),
       outliers=st.sampled_from([0.0, 0.05, 0.3]), liar=st.booleans(),
       n_equivocations=st.integers(0, 3), correlated=st.booleans())
def test_incremental_ledger_equals_batch_rebuild_bit_for_bit(
    seed: int, order_seed: int, n_keys: int, n_src: int, per: int, outliers: float,
    liar: bool, n_equivocations: int, correlated: bool,
) -> None:
    stream = _stream(seed, n_keys, n_src, per, outliers, liar, n_equivocations, correlated)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(evaluation, "CENTRE_MIN_ROWS", 2)
        mp.setattr(keys, "COLS_MIN_ROWS", 4)
        inc = _incremental(stream, np.random.default_rng(order_seed))
        _assert_centres_fresh(inc)
        batch = Ledger()
        batch.add_many(stream[::-1])
        _assert_same(inc, batch)
        # And caches built from scratch by a fresh batch agree with ones kept all along.
        again = Ledger()
        again.add_many(stream)
        _assert_same(inc, again)


def test_long_key_queried_after_each_add_equals_rebuild_with_shipped_thresholds() -> None:
    """One key of 2,400 rows from 8 sources (every block past CENTRE_MIN_ROWS, the key past
    COLS_MIN_ROWS), 5% outliers; 60 single adds (new ids of several sources, old seqs
    arriving late, one equivocation) with a query after each, against a rebuild."""
    rng = np.random.default_rng(3)
    n = 2400
    var = rng.uniform(0.05, 1.0, (n, 3))
    covs = np.zeros((n, 3, 3))
    covs[:, [0, 1, 2], [0, 1, 2]] = var
    means = rng.normal(size=(n, 3)) * np.sqrt(var)
    out = rng.random(n) < 0.05
    means[out] += rng.normal(size=(int(out.sum()), 3)) * 30.0
    src = np.arange(n) % 8 + 1
    seq = np.arange(n) // 8 * 2  # even seqs now, odd ones arrive later (inserts mid-block)
    assert n // 8 >= evaluation.CENTRE_MIN_ROWS and n >= keys.COLS_MIN_ROWS
    inc = Ledger()
    inc.add_arrays(src, seq, 0, ("tag", 0), means, covs)
    inc.belief(("tag", 0))
    late: list[Contribution] = []
    for q in range(60):
        s = int(rng.integers(1, 9))
        sq = int(rng.integers(0, n // 8)) * 2 + 1 if q % 3 else 10**6 + q
        c = Contribution.from_mean_std(s, sq, 0, ("tag", 0), rng.normal(size=3) * 0.5, 0.7)
        if q == 30:  # an equivocation of a stored id
            c = Contribution.from_mean_std(int(src[5]), int(seq[5]), 0, ("tag", 0),
                                           [1.0, 2.0, 3.0], 0.5)
        late.append(c)
        inc.add(c)
        inc.belief(("tag", 0))
    assert inc.equivocated_ids() == [(int(src[5]), int(seq[5]))]
    _assert_centres_fresh(inc)
    rebuilt = Ledger()
    rebuilt.add_many(late)
    rebuilt.add_arrays(src, seq, 0, ("tag", 0), means, covs)
    _assert_same(inc, rebuilt)
