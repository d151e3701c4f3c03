"""IdIndex: which composite ids (source code << 40 | seq) a ledger holds, and where.

Two sorted arrays, a large `main` and a small `recent` that new ids are inserted into and
that is merged into `main` when it grows; lookups are two binary searches per batch, so
deduplicating a batch costs no Python loop.
"""

from __future__ import annotations

import numpy as np


class IdIndex:
    """Sorted int64 ids with an int64 location each."""

    def __init__(self) -> None:
        self._main = np.zeros(0, dtype=np.int64)
        self._main_loc = np.zeros(0, dtype=np.int64)
        self._recent = np.zeros(0, dtype=np.int64)
        self._recent_loc = np.zeros(0, dtype=np.int64)

    def __len__(self) -> int:
        return int(self._main.size + self._recent.size)

    @staticmethod
    def _find(ids: np.ndarray, keys: np.ndarray) -> np.ndarray:
        pos = np.searchsorted(ids, keys)
        hit = pos < ids.size
        hit[hit] = ids[pos[hit]] == keys[hit]
        return np.where(hit, pos, -1)

    def lookup(self, keys: np.ndarray) -> np.ndarray:
        """(n,) location of each key, -1 where absent."""
        out = np.full(keys.shape, -1, dtype=np.int64)
        for ids, loc in ((self._main, self._main_loc), (self._recent, self._recent_loc)):
            if ids.size:
                p = self._find(ids, keys)
                found = p >= 0
                out[found] = loc[p[found]]
        return out

    def add(self, keys: np.ndarray, locs: np.ndarray) -> None:
        """Insert new (absent, distinct) keys."""
        if keys.size > 1:
            o = np.argsort(keys, kind="stable")
            keys, locs = keys[o], locs[o]
        at = np.searchsorted(self._recent, keys)
        self._recent = np.insert(self._recent, at, keys)
        self._recent_loc = np.insert(self._recent_loc, at, locs)
        if self._recent.size > max(16384, self._main.size // 8):
            at = np.searchsorted(self._main, self._recent)
            self._main = np.insert(self._main, at, self._recent)
            self._main_loc = np.insert(self._main_loc, at, self._recent_loc)
            self._recent = np.zeros(0, dtype=np.int64)
            self._recent_loc = np.zeros(0, dtype=np.int64)

    def set(self, key: int, loc: int) -> None:
        """Change the location of a held key."""
        for ids, locs in ((self._main, self._main_loc), (self._recent, self._recent_loc)):
            p = self._find(ids, np.array([key], dtype=np.int64))[0]
            if p >= 0:
                locs[p] = loc
                return
        raise KeyError(key)

    def items(self) -> tuple[np.ndarray, np.ndarray]:
        """(ids, locations), sorted by id."""
        ids = np.concatenate([self._main, self._recent])
        loc = np.concatenate([self._main_loc, self._recent_loc])
        o = np.argsort(ids, kind="stable")
        return ids[o], loc[o]
