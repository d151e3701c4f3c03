"""The exactly-once ledger: duplicates, gaps, summaries, exchange and merge."""

from __future__ import annotations

import numpy as np
from fusion_data import landmark_stream

from droneswarm.fusion import Contribution, Ledger, LedgerSummary

KEY = ("tag", 1)


def c(source: int | str, seq: int, x: float = 0.0) -> Contribution:
    return Contribution.from_mean_std(source, seq, seq * 1000, KEY, [x, 0.0, 0.0], 1.0)


def test_duplicates_are_dropped_and_counted() -> None:
    ledger = Ledger()
    assert ledger.add(c(1, 0)).status == "accepted"
    assert ledger.add(c(1, 0)).status == "duplicate"
    res = ledger.add_many([c(1, 0), c(1, 1), c(1, 1), c(2, 0)])
    assert (res.accepted, res.duplicates, res.invalid) == (2, 2, 0)
    assert len(ledger) == 3
    assert ledger.stats.duplicates == 3
    assert ledger.belief(KEY).n_accepted == 3


def test_same_id_different_content_is_an_equivocation_whatever_the_order() -> None:
    a, b = c(1, 0, 0.0), c(1, 0, 0.5)
    one, two = Ledger(), Ledger()
    one.add_many([a, c(2, 0)])
    assert one.add(b).status == "equivocation" and one.add(b).status == "duplicate"
    two.add_many([c(2, 0), b, a])  # inside one batch
    for led in (one, two):
        assert len(led) == 2
        bel = led.belief(KEY)
        assert bel.n_accepted == 1 and bel.equivocated_ids == ((1, 0),)
        assert led.trust()[1].equivocated == 1 and led.equivocated_ids() == [(1, 0)]
    assert one.belief(KEY) == two.belief(KEY)
    assert one.stats.equivocations >= 1 and two.stats.equivocations >= 1  # local counters
    assert one.summary() == two.summary()


def test_gaps_are_visible_in_the_summary() -> None:
    ledger = Ledger()
    ledger.add_many([c(1, q) for q in (0, 1, 2, 5, 6, 9)] + [c("b", 3), c("b", 4)])
    s = ledger.summary()
    one, two = s.sources[1], s.sources["b"]
    assert (one.contiguous_through, one.max_seq, one.holes) == (2, 9, ((3, 4), (7, 8)))
    assert (two.contiguous_through, two.max_seq, two.holes) == (-1, 4, ((0, 2),))
    assert len(one.digests) == 6 * 8 and len(two.digests) == 2 * 8  # 8 bytes per id
    assert ledger.stats.gaps == {1: 4, "b": 3}
    assert LedgerSummary.from_bytes(s.to_bytes()) == s
    assert len(s.to_bytes()) < 100 + 12 * 8


def test_exchange_sends_only_what_the_other_lacks() -> None:
    stream = landmark_stream(3)
    a, b = Ledger(), Ledger()
    a.add_many(stream[::2])
    b.add_many(stream[1::3])
    need = a.missing_from(b.summary())
    held_by_b = {x.id for x in stream[1::3]}
    assert {x.id for x in need} == {x.id for x in stream[::2]} - held_by_b
    b.add_many(need)
    assert b.add_many(a.missing_from(b.summary())).accepted == 0
    assert a.missing_from(b.summary()) == []
    a.add_many(b.missing_from(a.summary()))
    assert len(a) == len(b) == len({x.id for x in stream[::2]} | held_by_b)
    assert a.beliefs() == b.beliefs()


def test_merge_is_commutative_associative_idempotent() -> None:
    stream = landmark_stream(11)
    rng = np.random.default_rng(0)
    parts = [[x for x in stream if rng.random() < 0.5] for _ in range(3)]
    la, lb, lc = (Ledger() for _ in range(3))
    for led, part in zip((la, lb, lc), parts, strict=True):
        led.add_many(part)
    ab, ba = la.merge(lb), lb.merge(la)
    assert ab.beliefs() == ba.beliefs() and ab.summary() == ba.summary()
    left, right = la.merge(lb).merge(lc), la.merge(lb.merge(lc))
    assert left.beliefs() == right.beliefs() and left.summary() == right.summary()
    assert la.merge(la).beliefs() == la.beliefs() and len(la.merge(la)) == len(la)
    assert la.merge(lb).merge(lb).beliefs() == ab.beliefs()


def test_beliefs_are_cached_until_something_changes() -> None:
    ledger = Ledger()
    ledger.add_many([c(1, q, 0.01 * q) for q in range(10)])
    first = ledger.beliefs()[KEY]
    assert ledger.beliefs()[KEY] is first
    ledger.add(c(2, 0))
    assert ledger.beliefs()[KEY] is not first
    assert ledger.beliefs()[KEY].n_accepted == 11


def test_add_arrays_matches_add_many() -> None:
    rng = np.random.default_rng(5)
    means = rng.normal(size=(50, 3))
    covs = np.stack([np.eye(3) * v for v in rng.uniform(0.5, 2.0, 50)])
    keys = [("tag", i % 4) for i in range(50)]
    a, b = Ledger(), Ledger()
    res = a.add_arrays(7, np.arange(50), np.arange(50) * 10, keys, means, covs)
    assert (res.accepted, res.invalid) == (50, 0)
    b.add_many(Contribution.from_mean_cov(7, i, i * 10, keys[i], means[i], covs[i])
               for i in range(50))
    assert a.beliefs() == b.beliefs()
