"""Equivocation (one id, two contents) is evidence, resolved from the set: every version is
excluded and the source charged, whatever the order, the batches or the merges.

Merge is commutative, associative and idempotent for any multiset of versions: property
tests over random partitions, orders, duplicates and equivocations."""

from __future__ import annotations

import numpy as np
from fusion_data import landmark_stream
from hypothesis import given, settings
from hypothesis import strategies as st

from droneswarm.fusion import Contribution, Ledger

KEY = ("tag", 1)


def state(led: Ledger) -> tuple[object, ...]:
    trust = {s: (t.accepted, t.rejected, t.faulty, t.equivocated, t.log10_p)
             for s, t in led.trust().items()}
    return (led.beliefs(), trust, led.summary(), led.equivocated_ids(), len(led))


def versions(seed: int, n_forged: int) -> list[Contribution]:
    """An honest stream plus other contents for n_forged of its ids (some on other keys)."""
    stream = landmark_stream(seed, n_sources=4, per_source=8, liar=seed % 2 == 0)
    rng = np.random.default_rng(seed)
    forged = []
    for i in rng.choice(len(stream), n_forged, replace=False).tolist():
        x = stream[i]
        key = x.key if rng.random() < 0.7 else ("tag", 99)
        forged.append(Contribution.from_mean_cov(x.source, x.seq, x.time_us, key,
                                                 x.mean + rng.normal(0, 5, 3), x.cov))
        if rng.random() < 0.3:  # a third content for the same id
            forged.append(Contribution.from_mean_cov(x.source, x.seq, x.time_us, x.key,
                                                     x.mean - 3.0, x.cov))
    return stream + forged


@settings(max_examples=30, deadline=None, derandomize=True)
@given(seed=st.integers(0, 10_000), n_forged=st.integers(0, 6),
       n_replicas=st.integers(1, 4), order_seed=st.integers(0, 10_000))
def test_any_partition_order_and_grouping_converges(seed: int, n_forged: int,
                                                    n_replicas: int, order_seed: int) -> None:
    items = versions(seed, n_forged)
    ref = Ledger()
    ref.add_many(items)
    rng = np.random.default_rng(order_seed)
    replicas = [Ledger() for _ in range(n_replicas)]
    for i in rng.permutation(len(items)).tolist():  # every version reaches some replica
        for r in {int(rng.integers(n_replicas))} | {
                j for j in range(n_replicas) if rng.random() < 0.25}:
            if rng.random() < 0.5:
                replicas[r].add(items[i])
            else:
                replicas[r].add_many([items[i], items[i]])
    pool = list(replicas)
    while len(pool) > 1:
        i, j = sorted(rng.choice(len(pool), size=2, replace=False).tolist())
        b, a = pool.pop(j), pool.pop(i)
        pool.append(a.merge(b) if rng.random() < 0.5 else b.merge(a))
    assert state(pool[0]) == state(ref)
    one_by_one = Ledger()
    for i in rng.permutation(len(items)).tolist():
        one_by_one.add(items[i])
    assert state(one_by_one) == state(ref)


@settings(max_examples=20, deadline=None, derandomize=True)
@given(seed=st.integers(0, 10_000), n_forged=st.integers(1, 5))
def test_merge_is_commutative_associative_idempotent_with_equivocations(
        seed: int, n_forged: int) -> None:
    items = versions(seed, n_forged)
    rng = np.random.default_rng(seed)
    parts = [[x for x in items if rng.random() < 0.5] for _ in range(3)]
    la, lb, lc = (Ledger() for _ in range(3))
    for led, part in zip((la, lb, lc), parts, strict=True):
        led.add_many(part)
    assert state(la.merge(lb)) == state(lb.merge(la))
    assert state(la.merge(lb).merge(lc)) == state(la.merge(lb.merge(lc)))
    assert state(la.merge(la)) == state(la)
    assert state(la.merge(lb).merge(lb)) == state(la.merge(lb))


def test_replicas_holding_the_two_versions_both_see_the_equivocation() -> None:
    honest = Contribution.from_mean_std(1, 0, 0, KEY, [0.0, 0.0, 0.0], 1.0)
    forged = Contribution.from_mean_std(1, 0, 0, KEY, [30.0, 0.0, 0.0], 0.05)
    other = Contribution.from_mean_std(2, 0, 0, KEY, [0.1, 0.0, 0.0], 1.0)
    a, b = Ledger(), Ledger()
    a.add_many([honest, other])
    b.add_many([forged, other])
    assert a.summary() != b.summary()  # same ids, different digests
    res = a.update_from(b)
    assert res.equivocations == 1 and res.equivocated_ids == ((1, 0),)
    b.update_from(a)
    for led in (a, b):
        bel = led.belief(KEY)
        assert bel.equivocated_ids == ((1, 0),) and bel.accepted_ids == ((2, 0),)
    assert a.summary() == b.summary() and a.belief(KEY) == b.belief(KEY)
    assert a.missing_from(b.summary()) == [] and b.missing_from(a.summary()) == []


def test_a_forger_of_a_few_ids_does_not_get_its_victim_quarantined() -> None:
    """Five of an honest drone's 80 ids re-sent with outlier content: those ids are
    excluded and reported, the drone's other contributions still count."""
    stream = landmark_stream(5, n_sources=4, per_source=80,
                             keys=tuple(("tag", i) for i in range(10)), liar=False)
    forged = [Contribution.from_mean_std(1, q, 0, ("tag", q % 10), [99.0, 0.0, 0.0], 0.05)
              for q in range(5)]
    led = Ledger()
    res = led.add_many(stream + forged)
    assert res.equivocations == 10 and len(res.equivocated_ids) == 10  # both versions
    trust = led.trust()[1]
    assert not trust.faulty and trust.equivocated == 5
    assert "5 of 80 ids equivocated" in trust.evidence
    assert led.quarantined_sources() == []
    n_acc = sum(b.n_accepted for b in led.beliefs().values())
    assert n_acc >= 4 * 80 - 5 - 3  # only the forged ids (and gate false alarms) are lost


def test_an_equivocating_source_is_quarantined_when_most_of_its_ids_have_two_contents() -> None:
    stream = landmark_stream(6, n_sources=4, per_source=30,
                             keys=tuple(("tag", i) for i in range(5)), liar=False)
    twins = [Contribution.from_mean_cov(x.source, x.seq, x.time_us, x.key, x.mean + 0.01,
                                        x.cov) for x in stream if x.source == 4]
    led = Ledger()
    led.add_many(stream + twins)
    t = led.trust()[4]
    assert t.faulty and t.reason == "equivocation" and t.equivocated == 30
    assert t.log10_p[3] < -4 and "equivocation test is significant" in t.evidence
