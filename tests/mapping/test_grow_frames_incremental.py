"""grow_frames scores each candidate hypothesis incrementally, and decides exactly as the
definition: every round, every candidate's support re-counted against every aligned drone.

The incremental form adds, per round, only the terms of the drones aligned since the
candidate was last scored (its placement is fixed once its other end is aligned). At 64
drones the re-counting was 97% of a background merge. grow_frames counts those terms of
a round in one batched pass (alignment._supports, droneswarm.mapping.agreement); the
oracle below is the former loop, kept as the definition, and counts with `_support`, one
agreeing_rows call per aligned drone. The inputs are captured from real merges of seeded
synthetic swarms (with and without GPS frame priors, with a drone that mislabels tags).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from synthetic import make_world

from droneswarm.mapping import MapMerger, MappingConfig
from droneswarm.mapping import alignment as A
from droneswarm.mapping import problem as P
from droneswarm.mapping.geometry import inverse


def grow_frames_by_definition(drones, corr, noise, fits, links, priors, config) -> A.Frames:
    """The former loop: each round re-scores every candidate against all aligned drones
    (the start, root and candidates, is grow_frames' own `growth_start`)."""
    if not drones:
        return A.Frames({}, {}, {}, A.WORLD, [])
    frames, root, cands = A.growth_start(drones, corr, fits, links, priors)
    reasons: dict[int, str] = {}
    tree: list[Any] = []
    while True:
        best: tuple | None = None
        per_drone: dict[int, list[tuple[int, np.ndarray]]] = {}
        for n, (a, b, t, ap, aq, hyp) in enumerate(cands):
            if (a in frames) == (b in frames):
                continue
            new, w = (b, frames[a] @ t) if a in frames else (a, frames[b] @ inverse(t))
            if isinstance(hyp, A.Link):
                score = (1, 0)
            else:
                anchor_new = ap if new == b else aq
                score = (0, A._support(new, w, anchor_new, frames.items(), corr, noise, config))
            per_drone.setdefault(new, []).append((score[1] if not score[0] else -1, w))
            own = hyp.support if isinstance(hyp, A.PairAlignment) else 0
            rank = (-score[0], -score[1], -own, new, n)
            if best is None or rank < best[0]:
                best = (rank, new, w, hyp)
        if best is None:
            break
        _, new, w, hyp = best
        frames[new] = w
        tree.append(hyp)
        if not isinstance(hyp, A.Link):
            top = [s for s, _ in per_drone[new] if s == -best[0][1]]
            if len(top) > 1 and A._distinct(per_drone[new], -best[0][1], w):
                reasons[new] = (f"aligned by one of {len(top)} hypotheses with equal support "
                                f"({-best[0][1]} constraints): ambiguous")
    known = {d: d in frames for d in drones}
    for d in drones:
        if not known[d]:
            reasons[d] = "no consistent constraint links it to an aligned drone"
    return A.Frames({d: frames.get(d, np.eye(4)) for d in drones}, known, reasons, root, tree)


def _captured(monkeypatch: pytest.MonkeyPatch, seed: int, n_drones: int, priors: int,
              wrong: int | None) -> list[tuple]:
    """The arguments of every grow_frames call of one merge."""
    calls: list[tuple] = []
    real = P.grow_frames

    def spy(*args: Any) -> A.Frames:
        calls.append(args)
        return real(*args)

    monkeypatch.setattr(P, "grow_frames", spy)
    w = make_world(seed=seed, n_drones=n_drones, duration_s=30.0, wrong_tags_drone=wrong)
    m = MapMerger(MappingConfig())
    for d in sorted(w.maps):
        w.maps[d].flush()
        m.add_submap(w.maps[d].submap().to_bytes())
    for d in sorted(w.drones)[:priors]:
        m.set_frame_prior(d, w.drones[d].world_from_local, 0.5, 0.05)
    m.optimize(incremental=False)
    monkeypatch.setattr(P, "grow_frames", real)
    assert calls
    return calls


def _same(a: A.Frames, b: A.Frames) -> None:
    assert a.root == b.root and a.known == b.known and a.reasons == b.reasons
    assert sorted(a.frames) == sorted(b.frames)
    for d in a.frames:
        assert np.array_equal(a.frames[d], b.frames[d]), d
    assert len(a.tree) == len(b.tree)
    for ha, hb in zip(a.tree, b.tree, strict=True):
        if isinstance(ha, A.Link):  # a GPS prior's link is made afresh by each
            assert isinstance(hb, A.Link) and (ha.r, ha.s) == (hb.r, hb.s)
            assert np.array_equal(ha.r_from_s, hb.r_from_s)
        else:
            assert ha is hb  # the same fitted hypothesis chosen


@pytest.mark.parametrize(("seed", "n_drones", "priors", "wrong"), [
    (0, 4, 0, None), (1, 6, 0, None), (2, 8, 0, 3), (3, 6, 2, None), (4, 8, 1, 5),
])
def test_incremental_scores_decide_as_the_definition(
        monkeypatch: pytest.MonkeyPatch, seed: int, n_drones: int, priors: int,
        wrong: int | None) -> None:
    for args in _captured(monkeypatch, seed, n_drones, priors, wrong):
        got = A.grow_frames(*args)
        want = grow_frames_by_definition(*args)
        _same(got, want)
        assert sum(got.known.values()) >= 2  # the case is not trivial: frames were grown


def test_the_oracle_can_tell_a_different_decision(monkeypatch: pytest.MonkeyPatch) -> None:
    """The comparison can fail: with supports that stop counting after the first aligned
    drone (what an incremental count that never adds the new terms would do), some
    decision or frame of these merges differs."""
    cases = [args for seed, n, pri, wrong in [(2, 8, 0, 3), (1, 6, 0, None), (4, 8, 1, 5)]
             for args in _captured(monkeypatch, seed, n, pri, wrong)]
    real_support = A._support

    def stale(new, w, anchor_new, aligned, corr, noise, config) -> int:
        return real_support(new, w, anchor_new, list(aligned)[:2], corr, noise, config)

    wants = [grow_frames_by_definition(*args) for args in cases]
    monkeypatch.setattr(A, "_support", stale)
    differs = 0
    for args, want in zip(cases, wants, strict=True):
        try:
            _same(grow_frames_by_definition(*args), want)
        except AssertionError:
            differs += 1
    assert differs >= 1


def test_the_comparison_sees_a_wrong_batched_count(monkeypatch: pytest.MonkeyPatch) -> None:
    """The batched counts are what the comparison checks: with _supports missing the terms
    of the last aligned drone of each term (a batching that drops an entry), grow_frames
    decides differently from the definition on some of these merges."""
    cases = [args for seed, n, pri, wrong in [(2, 8, 0, 3), (1, 6, 0, None), (4, 8, 1, 5)]
             for args in _captured(monkeypatch, seed, n, pri, wrong)]
    wants = [grow_frames_by_definition(*args) for args in cases]
    real = A._supports

    def dropping(terms, stacked, config) -> list[int]:
        return real([(n, w, a, al[:-1]) for n, w, a, al in terms], stacked, config)

    monkeypatch.setattr(A, "_supports", dropping)
    differs = 0
    for args, want in zip(cases, wants, strict=True):
        try:
            _same(A.grow_frames(*args), want)
        except AssertionError:
            differs += 1
    assert differs >= 1
