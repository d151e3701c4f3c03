"""Larger streams: the id index past its merge threshold, many keys, grouping of queries."""

from __future__ import annotations

import numpy as np
from fusion_data import landmark_stream

from droneswarm.fusion import Contribution, Ledger, SourceSummary


def test_many_ids_dedup_and_summary() -> None:
    rng = np.random.default_rng(4)
    n = 40_000
    seqs = rng.permutation(n + 500)[:n]  # 500 holes, arrival in random order
    means = rng.normal(size=(n, 3))
    covs = np.broadcast_to(np.eye(3), (n, 3, 3))
    keys = [("tag", int(k)) for k in rng.integers(0, 50, n)]
    ledger = Ledger()
    for a in range(0, n, 5000):
        res = ledger.add_arrays(3, seqs[a: a + 5000], 0, keys[a: a + 5000], means[a: a + 5000],
                                covs[a: a + 5000])
        assert res.accepted == len(seqs[a: a + 5000])
    again = ledger.add_arrays(3, seqs[:7000], 0, keys[:7000], means[:7000], covs[:7000])
    assert (again.accepted, again.duplicates) == (0, 7000)
    assert len(ledger) == n
    s = ledger.summary().sources[3]
    missing = sorted(set(range(int(seqs.max()) + 1)) - set(seqs.tolist()))
    assert s.max_seq == int(seqs.max()) and s.n_missing == len(missing)
    ref = SourceSummary.of(np.sort(seqs))
    assert (s.contiguous_through, s.max_seq, s.holes) == (ref.contiguous_through, ref.max_seq,
                                                          ref.holes)
    other = Ledger()
    other.add_many(ledger.missing_from(other.summary())[:100])
    assert len(ledger.missing_from(other.summary())) == n - 100


def test_query_grouping_does_not_change_any_bit() -> None:
    """Querying after every contribution (keys evaluated one by one) or once at the end
    (all keys evaluated together) gives the same beliefs and trust."""
    stream = landmark_stream(17, n_sources=5, per_source=30,
                             keys=tuple(("tag", i) for i in range(6)), liar=True)
    eager, lazy = Ledger(), Ledger()
    for i, c in enumerate(stream):
        eager.add(c)
        if i % 3 == 0:
            eager.beliefs()
        if i % 7 == 0:
            eager.trust()
    lazy.add_many(reversed(stream))
    assert eager.beliefs() == lazy.beliefs()
    assert eager.trust() == lazy.trust()
    assert "liar" in lazy.quarantined_sources()


def test_readme_example_runs() -> None:
    import droneswarm.fusion as fusion

    doc = fusion.__doc__ or ""
    code = "\n".join(line[4:] for line in doc.splitlines() if line.startswith("    "))
    assert code.count("\n") == 4, code  # five lines
    scope: dict[str, object] = {}
    exec(compile(code.replace("print(", "result = ("), "<readme>", "exec"), scope)
    belief, trust = scope["result"]  # type: ignore[misc]
    assert belief.n_accepted == 2 and not trust[1].faulty


def test_ids_arrive_as_other_form_and_bits_agree() -> None:
    """A contribution received from a replica (information form) fuses to the same bits."""
    c = Contribution.from_mean_cov(1, 0, 0, "k", [1.0, 2.0, 3.0],
                                   [[0.5, 0.1, 0.0], [0.1, 0.4, 0.05], [0.0, 0.05, 0.3]])
    a, b = Ledger(), Ledger()
    a.add(c)
    b.add_many(a.missing_from(b.summary()))
    assert a.belief("k") == b.belief("k")
    assert a.belief("k").mean.tobytes() == b.belief("k").mean.tobytes()
