"""A belief is a pure function of the set: shuffles, duplicates and merge groupings agree
bit for bit (compared with ==, never a tolerance)."""

from __future__ import annotations

import numpy as np
from fusion_data import landmark_stream
from hypothesis import given, settings
from hypothesis import strategies as st

from droneswarm.fusion import Belief, Contribution, Ledger


def bits(beliefs: dict[object, Belief]) -> dict[object, bytes]:
    return {k: b.mean.tobytes() + b.cov.tobytes() + b.Y.tobytes() + b.y.tobytes()
            for k, b in beliefs.items()}


def reference(stream: list[Contribution]) -> Ledger:
    ledger = Ledger()
    for x in stream:
        ledger.add(x)
    return ledger


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), shuffle_seed=st.integers(0, 10_000),
       n_replicas=st.integers(1, 4), liar=st.booleans(), correlated=st.booleans())
def test_shuffled_duplicated_split_streams_give_identical_beliefs(
    seed: int, shuffle_seed: int, n_replicas: int, liar: bool, correlated: bool,
) -> None:
    stream = landmark_stream(seed, n_sources=4, per_source=8, liar=liar)
    if correlated:  # re-observations through fused poses: fused by covariance intersection
        stream += [Contribution.from_mean_cov("relay", q, 0, x.key, x.mean + 0.01, x.cov,
                                              correlated=True) for q, x in enumerate(stream[:3])]
    ref = reference(stream)
    rng = np.random.default_rng(shuffle_seed)
    # Every contribution reaches at least one replica, some reach several, some twice.
    replicas = [Ledger() for _ in range(n_replicas)]
    for x in stream:
        owners = {int(rng.integers(n_replicas))} | {
            i for i in range(n_replicas) if rng.random() < 0.3}
        for i in owners:
            replicas[i].add(x) if rng.random() < 0.5 else replicas[i].add_many([x, x])
    # Merge in a random grouping: repeatedly merge two random ledgers into one.
    pool = list(replicas)
    while len(pool) > 1:
        i, j = sorted(rng.choice(len(pool), size=2, replace=False).tolist())
        b = pool.pop(j)
        a = pool.pop(i)
        pool.append(a.merge(b) if rng.random() < 0.5 else b.merge(a))
    merged = pool[0]
    # A ledger fed the shuffled stream in batches of random size.
    order = rng.permutation(len(stream))
    batched = Ledger()
    k = 0
    while k < len(order):
        step = int(rng.integers(1, 9))
        batched.add_many(stream[i] for i in order[k: k + step])
        k += step
    if correlated:
        assert any(b.rule == "covariance-intersection" for b in ref.beliefs().values())
    for other in (merged, batched):
        assert other.beliefs() == ref.beliefs()
        assert bits(other.beliefs()) == bits(ref.beliefs())
        assert {s: (t.accepted, t.rejected, t.faulty) for s, t in other.trust().items()} == {
            s: (t.accepted, t.rejected, t.faulty) for s, t in ref.trust().items()}


def test_plain_arrival_order_sums_are_not_order_independent() -> None:
    """Why the canonical order matters: the textbook running sum differs in the last bits."""
    rng = np.random.default_rng(1)
    values = rng.normal(size=200) * 10.0 ** rng.integers(-3, 4, 200)
    sums = {float(np.cumsum(rng.permutation(values))[-1]) for _ in range(20)}
    assert len(sums) > 1
