"""Levels: the chain of trust levels and the refresh that settles it.

Level 0 evaluates every key with nobody quarantined; the per-source totals of a level are
integer sums of its keys' evidence (exact in any order). When a source's whole-history
test is significant there, the most significant one is quarantined and the next level
evaluates again without it; keys it does not touch reuse their evaluation (cached per key
and excluded set). When no source still in is significant, a quarantined source whose
own tests, re-run at that level (its rows tested against the fusion of the sources still
in), are no longer significant is released and the next level evaluates with it back in:
an honest drone that was out only because it disagreed with a liar quarantined after it
is re-tested without that liar and comes back (the chain is not a ratchet). A release
into a set the chain already left is not made (the chain ends at the larger set), so the
chain ends. The chain, and so its end (who is quarantined), is a function of the set.
A refresh only evaluates the keys touched since the last one, at every level, and
updates each level's totals by difference; the rest of the ledger is not visited unless
the chain itself changes.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from droneswarm.fusion import trust as trustlib
from droneswarm.fusion.config import FusionConfig
from droneswarm.fusion.contribution import Source
from droneswarm.fusion.evaluation import EVIDENCE, KeyEval, evaluate
from droneswarm.fusion.holdings import Holdings
from droneswarm.fusion.keys import KeyRows

MAX_LEVELS = 4  # per source: a bound on the chain's length (adds and releases)


class Levels:
    """The trust levels of one ledger's holdings."""

    def __init__(self, h: Holdings, config: FusionConfig) -> None:
        self.h = h
        self.config = config
        self.chain: list[frozenset[int]] = []  # the quarantined set of each level
        self.totals: list[np.ndarray] = []  # per level (n_src, len(EVIDENCE))
        self.tests: list[trustlib.SourceTests] = []  # at the last level (a quarantined
        # source's: at the level that quarantined it)

    def _cleared_codes(self, cleared_by_source: Mapping[Source, int]) -> np.ndarray:
        cleared = np.full(len(self.h.src), -1, dtype=np.int64)
        for s, v in cleared_by_source.items():
            c = self.h.src.code_of.get(s)
            if c is not None:
                cleared[c] = v
        return cleared

    def ensure(self, wanted: list[tuple[KeyRows, frozenset[int]]],
               cleared: Mapping[Source, int]) -> None:
        """Evaluate (key, excluded) pairs not cached yet, in one batch per dimension."""
        todo: dict[int, list[tuple[KeyRows, frozenset[int]]]] = {}
        for ks, sub in wanted:
            if sub not in ks.evals:
                todo.setdefault(ks.d, []).append((ks, sub))
        if not todo:
            return
        codes = self._cleared_codes(cleared)
        rank, version = self.h.src.rank, self.h.src.rank_version
        for d, items in todo.items():
            store = self.h.stores[d]
            store.derive()
            specs = []
            for ks, sub in items:
                live, n_eq = ks.live_rows(store, rank, version)
                specs.append((ks.key, live, sub, n_eq))
            cols = items[0][0].live_cols(store, specs[0][1]) if len(items) == 1 else None
            for (ks, sub), ev in zip(items, evaluate(store, specs, codes, rank,
                                                     self.h.src.names, self.config,
                                                     [ks.centres for ks, _sub in items],
                                                     cols),
                                     strict=True):
                ks.evals[sub] = ev

    def _level_totals(self, q: frozenset[int], keys: Sequence[KeyRows],
                      cleared: Mapping[Source, int]) -> np.ndarray:
        wanted = [(ks, q & ks.srcs) for ks in keys]
        self.ensure(wanted, cleared)
        tot = trustlib.totals(len(self.h.src))
        evs = [ks.evals[sub] for ks, sub in wanted]
        if evs:
            codes = np.concatenate([e.codes for e in evs])
            ev = np.concatenate([e.evidence for e in evs]) if codes.size else np.zeros(
                (0, len(EVIDENCE)), dtype=np.int64)
            np.add.at(tot, codes, ev)
        return tot

    def refresh(self, cleared: Mapping[Source, int], clearance_changed: bool) -> None:
        """Evaluate the dirty keys (every key if the clearances changed) at each level and
        settle the chain; clears the dirty set."""
        n_src = len(self.h.src)
        self.totals = [_pad(t, n_src) for t in self.totals]
        if clearance_changed:
            for ks in self.h.key_list:
                ks.evals.clear()
                ks.used = []
            self.chain, self.totals = [], []
            dirty = list(self.h.key_list)
        else:
            dirty = [self.h.key_list[c] for c in sorted(self.h.dirty)]
            for ks in dirty:
                for j, sub in enumerate(ks.used):
                    if j < len(self.totals) and sub in ks.evals:
                        e = ks.evals[sub]
                        np.subtract.at(self.totals[j], e.codes, e.evidence)
                ks.evals.clear()
                ks.used = []
        q: frozenset[int] = frozenset()
        j = 0
        changed = False
        decided: dict[int, trustlib.SourceTests] = {}  # a quarantined source's tests where it was
        visited = {q}
        while True:
            if j < len(self.chain) and self.chain[j] == q:
                self.totals[j] += self._level_totals(q, dirty, cleared)
            else:
                changed = True
                self.chain = self.chain[:j] + [q]
                self.totals = self.totals[:j] + [self._level_totals(q, self.h.key_list, cleared)]
            found = trustlib.tests(self.totals[j], self.h.equivocated[:n_src],
                                   self.h.n_ids[:n_src], self.config, q)
            step = trustlib.next_step(found, q, self.h.src.rank, self.config)
            nxt = None if step is None else q ^ {step}
            if nxt is not None and nxt in visited and nxt < q:
                nxt = None  # a release back into a set already left: stay (the larger)
            if nxt is None or j + 1 >= MAX_LEVELS * max(1, n_src):
                changed |= len(self.chain) > j + 1
                self.chain, self.totals = self.chain[: j + 1], self.totals[: j + 1]
                # a quarantined source is reported with the tests that quarantined it: at
                # the last level, without it, its own numbers no longer show why
                self.tests = [decided.get(c, t) if c in q else t for c, t in enumerate(found)]
                break
            if step is not None and step not in q:
                decided[step] = found[step]
            visited.add(nxt)
            q = nxt
            j += 1
        for ks in self.h.key_list if changed else dirty:
            subs = [c & ks.srcs for c in self.chain]
            ks.used = subs
            if len(ks.evals) > len(subs):
                keep = set(subs)
                for sub in [s for s in ks.evals if s not in keep]:
                    del ks.evals[sub]
        self.h.dirty.clear()

    @property
    def quarantined(self) -> frozenset[int]:
        return self.chain[-1] if self.chain else frozenset()

    def final(self, ks: KeyRows, cleared: Mapping[Source, int]) -> KeyEval:
        """A key's evaluation at the last level."""
        if not ks.used or ks.used[-1] not in ks.evals:  # a key only other levels touched
            sub = self.quarantined & ks.srcs
            self.ensure([(ks, sub)], cleared)
            return ks.evals[sub]
        return ks.evals[ks.used[-1]]



def _pad(t: np.ndarray, n: int) -> np.ndarray:
    if t.shape[0] >= n:
        return t
    return np.vstack([t, np.zeros((n - t.shape[0], t.shape[1]), dtype=t.dtype)])
