"""KeyRows: one key's rows in canonical order, kept up to date without touching the others.

A key holds the store rows filed under it, sorted by (source rank, seq) and merged with
new rows as they come (a searchsorted insert, O(rows of this key)), so evaluating one key
never scans the store. When a new source changes the ranks, the order is rebuilt on the
next use. It also caches the key's evaluations, one per set of excluded sources, and the
robust-start centre of each long source block (evaluation.evaluate), dropped when that
source's rows on the key change.
"""

from __future__ import annotations

from collections.abc import Hashable

import numpy as np

from droneswarm.fusion.evaluation import KeyEval
from droneswarm.fusion.store import Store

SHIFT = 40


class KeyRows:
    """Rows of one key (dimension d) and its cached evaluations."""

    __slots__ = ("key", "code", "d", "srcs", "evals", "used", "centres", "_idx", "_comp",
                 "_pending", "_version")

    def __init__(self, key: Hashable, code: int, d: int) -> None:
        self.key, self.code, self.d = key, code, d
        self.srcs: frozenset[int] = frozenset()
        self.evals: dict[frozenset[int], KeyEval] = {}
        self.used: list[frozenset[int]] = []  # the excluded set used at each trust level
        self.centres: dict[int, tuple[float, float, float]] = {}  # source code -> centre
        self._idx = np.zeros(0, dtype=np.int64)
        self._comp = np.zeros(0, dtype=np.int64)
        self._pending: list[np.ndarray] = []
        self._version = -1

    def add(self, rows: np.ndarray, codes: list[int]) -> None:
        self._pending.append(rows)
        if self.centres:
            for c in codes:
                self.centres.pop(c, None)
        if not self.srcs.issuperset(codes):
            self.srcs = self.srcs | frozenset(codes)

    def rows(self, store: Store, rank: np.ndarray, version: int) -> np.ndarray:
        """Every row of the key (live or not) in canonical (source rank, seq) order."""
        if self._version != version:
            allr = np.concatenate([self._idx, *self._pending])
            comp = (rank[store.src[allr]] << SHIFT) | store.seq[allr]
            o = np.lexsort((store.digest[allr], comp))
            self._idx, self._comp = allr[o], comp[o]
            self._pending, self._version = [], version
        elif self._pending:
            new = np.concatenate(self._pending)
            comp = (rank[store.src[new]] << SHIFT) | store.seq[new]
            o = np.lexsort((store.digest[new], comp))
            new, comp = new[o], comp[o]
            at = np.searchsorted(self._comp, comp, side="right")
            self._idx = np.insert(self._idx, at, new)
            self._comp = np.insert(self._comp, at, comp)
            self._pending = []
        return self._idx

    def live_rows(self, store: Store, rank: np.ndarray, version: int) -> tuple[np.ndarray, int]:
        """(live rows in canonical order, how many held rows are equivocated)."""
        idx = self.rows(store, rank, version)
        live = store.live[idx]
        if live.all():
            return idx, 0
        return idx[live], int((store.held[idx] & ~live).sum())

    def changed(self, code: int) -> None:
        """A row of source `code` on this key left the fusion (an equivocation)."""
        self.centres.pop(code, None)

    def equivocated_rows(self, store: Store) -> np.ndarray:
        idx = self._idx if not self._pending else np.concatenate([self._idx, *self._pending])
        return idx[store.held[idx] & ~store.live[idx]]
