"""Trust is a function of the set, and evidence can clear: an honest drone quarantined
because it disagreed with a liar is released once the liar is out; the consistency
test's allowance is the fleet's own, not a fixed factor."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from droneswarm.fusion import FusionConfig, Ledger
from droneswarm.fusion import trust as trustlib

Rows = list[tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]  # src, seq, lm, means, covs
HONEST, LIAR = 2, 9


def _rows(src: int, keys: list[int], reps: int, truth: np.ndarray, bias: np.ndarray | float,
          std_m: float, rng: np.random.Generator, seq0: int) -> tuple[int, np.ndarray,
                                                                       np.ndarray, np.ndarray,
                                                                       np.ndarray]:
    lm = np.tile(np.array(keys), reps)
    means = truth[lm] + bias + rng.normal(size=(lm.size, 3)) * std_m
    covs = np.tile(np.eye(3) * std_m ** 2, (lm.size, 1, 1))
    return src, seq0 + np.arange(lm.size), lm, means, covs


def release_case() -> tuple[np.ndarray, Rows, Rows]:
    """Early window: tags 0-19 seen only by the honest drone 2 (6 passes) and the liar 9
    (2 passes, 1.5 m off): 2 looks the worse of the two there. Later: tags 20-59 seen by
    drones 1, 3, 2 and the liar, which is 0.4 m off there (claiming 0.3 m)."""
    rng = np.random.default_rng(0)
    truth = rng.uniform(-50, 50, (60, 3))
    early, late = list(range(20)), list(range(20, 60))
    first = [_rows(HONEST, early, 6, truth, 0.0, 0.3, rng, 0),
             _rows(LIAR, early, 2, truth, np.array([1.5, 0.0, 0.0]), 0.3, rng, 0)]
    then = [_rows(1, late, 2, truth, 0.0, 0.3, rng, 0),
            _rows(3, late, 2, truth, 0.0, 0.3, rng, 0),
            _rows(HONEST, late, 2, truth, 0.0, 0.3, rng, 120),
            _rows(LIAR, late, 2, truth, np.array([0.0, 0.4, 0.0]), 0.3, rng, 40)]
    return truth, first, then


def _add(led: Ledger, rows: Rows) -> None:
    for src, seq, lm, means, covs in rows:
        led.add_arrays(src, seq, seq * 1000, [("tag", int(k)) for k in lm], means, covs)


def test_an_honest_drone_quarantined_for_a_liar_is_released_once_the_liar_is_out() -> None:
    truth, first, then = release_case()
    led = Ledger()
    _add(led, first)
    # One against one on the early tags: drone 2 is the more significant, it goes first;
    # without it the liar has nobody to disagree with.
    assert led.quarantined_sources() == [HONEST]
    early_err = np.linalg.norm(led.belief(("tag", 0)).mean - truth[0])
    assert early_err > 1.0  # the liar's 1.5 m offset is what is published
    _add(led, then)
    # With the rest of the flight the liar is found (against drones 1 and 3), and drone 2,
    # re-tested without it, is clean: released, its data fused again.
    t = led.trust()
    assert led.quarantined_sources() == [LIAR], {s: (r.reason, r.log10_p) for s, r in t.items()}
    assert not t[HONEST].faulty and min(t[HONEST].log10_p) > -4
    assert t[LIAR].faulty and t[LIAR].reason and "quarantined:" in t[LIAR].evidence
    b = led.belief(("tag", 0))
    assert b.quarantined_sources == (LIAR,) and b.n_accepted == 6
    errs = [np.linalg.norm(led.belief(("tag", k)).mean - truth[k]) for k in range(20)]
    assert max(errs) < 0.6, errs  # drone 2's 6 passes, not the liar's offset
    # The same set in one batch: the same decision (the chain is a function of the set).
    once = Ledger()
    _add(once, then + first)
    assert once.quarantined_sources() == [LIAR]
    assert {s: r.log10_p for s, r in once.trust().items()} == {
        s: r.log10_p for s, r in t.items()}


def test_a_real_liar_is_not_released_by_its_own_quarantine() -> None:
    """Released only when its own tests, re-run without it, clear: the liar's do not."""
    _truth, first, then = release_case()
    led = Ledger()
    _add(led, first + then)
    t = led.trust()[LIAR]
    assert t.faulty and min(t.log10_p) < -4


def _split(rows: Rows, order: list[int], cuts: list[int]) -> list[Rows]:
    """The rows one by one in `order`, cut into batches at `cuts`."""
    flat = [(src, seq[i: i + 1], lm[i: i + 1], means[i: i + 1], covs[i: i + 1])
            for src, seq, lm, means, covs in rows for i in range(seq.size)]
    flat = [flat[i] for i in order]
    edges = [0, *sorted(set(c % (len(flat) + 1) for c in cuts)), len(flat)]
    return [_by_source(flat[a:b]) for a, b in zip(edges[:-1], edges[1:], strict=True) if b > a]


def _by_source(rows: Rows) -> Rows:
    """One add_arrays per source (in the batch's order of first appearance)."""
    srcs = list(dict.fromkeys(r[0] for r in rows))
    return [(src, *(np.concatenate([r[j] for r in rows if r[0] == src]) for j in (1, 2, 3, 4)))
            for src in srcs]


def _decision(led: Ledger) -> tuple[list[object], dict[object, tuple[float, ...]]]:
    return led.quarantined_sources(), {s: r.log10_p for s, r in led.trust().items()}


_TRUTH, _FIRST, _THEN = release_case()
_ALL = _FIRST + _THEN
_N = sum(r[1].size for r in _ALL)
_REFERENCE = None


def _reference() -> tuple[list[object], dict[object, tuple[float, ...]]]:
    global _REFERENCE
    if _REFERENCE is None:
        led = Ledger()
        _add(led, _ALL)
        _REFERENCE = _decision(led)
    return _REFERENCE


@settings(derandomize=True, max_examples=12, deadline=None)
@given(seed=st.integers(0, 2 ** 31 - 1), cuts=st.lists(st.integers(0, 10 ** 6), max_size=5))
def test_the_trust_decision_is_a_function_of_the_set(seed: int, cuts: list[int]) -> None:
    """Any order and any partition into batches, with a query after each batch (so the
    chain is settled on every prefix, releases included): the same quarantine and the
    same numbers as the whole set at once."""
    order = np.random.default_rng(seed).permutation(_N).tolist()
    led = Ledger()
    batches = _split(_ALL, order, cuts)
    for batch in batches:
        _add(led, batch)
        led.trust()
    assert _decision(led) == _reference()
    # Replicas holding alternate batches, each settled on its part, then merged.
    parts = (Ledger(), Ledger())
    for i, batch in enumerate(batches):
        _add(parts[i % 2], batch)
        parts[i % 2].trust()
    assert _decision(parts[0].merge(parts[1])) == _reference()
    assert _decision(parts[1].merge(parts[0])) == _reference()


def test_the_allowance_is_the_fleets_own_mis_modelling() -> None:
    """Every drone claims 0.8 of its noise std (the same detector, the same noise model): the
    fleet's pooled ratio is the allowance, so nobody is quarantined; a drifting liar among
    honest drones (2 observations per tag, 0 -> 1.5 m) is found, which a fixed 1.5 missed."""
    rng = np.random.default_rng(7)
    truth = rng.uniform(-50, 50, (50, 3))
    shared = Ledger()
    for d in range(1, 6):
        src, seq, lm, means, covs = _rows(d, list(range(50)), 2, truth, 0.0, 0.45, rng, 0)
        _add(shared, [(src, seq, lm, means, covs * 0.8 ** 2)])
    t = shared.trust()
    assert shared.quarantined_sources() == []
    pooled = sum(r.consistency_d2 for r in t.values()) / sum(r.consistency_dof for r in t.values())
    assert pooled > 1.4  # 1.56 expected: a fixed allowance of 1.5 quarantines some of them
    drift = Ledger()
    for d in range(1, 6):
        bias = (np.linspace(0, 1.5, 100)[:, None] * np.array([0.0, 0.0, 1.0])) if d == 5 else 0.0
        _add(drift, [_rows(d, list(range(50)), 2, truth, bias, 0.45, rng, 0)])
    assert drift.quarantined_sources() == [5], {
        s: r.log10_p for s, r in drift.trust().items()}
    ev = drift.trust()[5].evidence
    allowed = float(ev.split("allowance ")[1].split(" ")[0])
    assert 1.0 <= allowed < 1.3, ev  # the honest drones' own pooled ratio


def _tests(lp: float) -> trustlib.SourceTests:
    return trustlib.SourceTests(10, 0, 10, 0, 0.0, 0, 1.0, 0, 0, 0, 0, 0, (lp, 0.0, 0.0, 0.0))


def test_next_step_adds_before_it_releases_and_releases_the_clearest() -> None:
    cfg = FusionConfig()
    rank = np.arange(5)
    found = [_tests(lp) for lp in (-0.5, -9.0, -2.0, -6.0, -1.0)]
    # 3 is in and significant: it goes out first, whatever is releasable
    assert trustlib.next_step(found, frozenset({0, 1, 2}), rank, cfg) == 3
    # nobody in is significant: of the quarantined, 1 is still significant, 0 and 2 are
    # not; 0 (log10 p -0.5) is the clearest
    assert trustlib.next_step(found, frozenset({0, 1, 2, 3}), rank, cfg) == 0
    assert trustlib.next_step(found, frozenset({1, 3}), rank, cfg) is None
    # ties: the lowest rank
    same = [_tests(-1.0) for _ in range(3)]
    assert trustlib.next_step(same, frozenset({1, 2}), np.array([0, 2, 1]), cfg) == 2


def test_the_allowance_leaves_out_the_source_itself_and_the_quarantined() -> None:
    d2 = np.array([300.0, 150.0, 150.0, 3000.0])
    dof = np.array([150, 150, 150, 150])
    a = trustlib.allowance(d2, dof, frozenset({3}), 1.0)
    assert a[0] == 1.0 and a[1] == pytest.approx(450 / 300) and a[3] == pytest.approx(600 / 450)
    assert trustlib.allowance(d2 / 10, dof, frozenset(), 1.0).tolist() == [1.0] * 4  # floor
