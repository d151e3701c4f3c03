"""IdIndex: which composite ids (source code << 40 | seq) a ledger holds, and where.

Sources number their contributions 0, 1, 2, ...: so per source, ids whose seq is small
compared with how many that source has sent live in a dense array indexed by seq
(location, or -1), and a batch is looked up or added with one gather or scatter per
source, no sort. A seq far beyond the dense range (a source that starts at 10^6, a wild
value) goes to the sparse part: two sorted arrays, a large `main` and a small `recent`
that new ids are inserted into and that is merged into `main` when it grows. Either way
deduplicating a batch costs no Python loop over its items.
"""

from __future__ import annotations

import numpy as np

SHIFT = 40
LOW = (1 << SHIFT) - 1
DENSE_MIN = 1 << 16  # a source's seqs below this (or below twice its count) are dense


class IdIndex:
    """int64 ids (source code << 40 | seq) with an int64 location each."""

    def __init__(self) -> None:
        self._dense: dict[int, np.ndarray] = {}  # source code -> location by seq, -1 absent
        self._held: dict[int, int] = {}  # source code -> ids held in its dense array
        self._n = 0
        self._main = np.zeros(0, dtype=np.int64)
        self._main_loc = np.zeros(0, dtype=np.int64)
        self._recent = np.zeros(0, dtype=np.int64)
        self._recent_loc = np.zeros(0, dtype=np.int64)

    def __len__(self) -> int:
        return self._n

    @staticmethod
    def _by_source(keys: np.ndarray) -> list[tuple[int, np.ndarray | None]]:
        """[(source code, mask of its keys or None for all)] for the codes in keys."""
        codes = keys >> SHIFT
        present = np.flatnonzero(np.bincount(codes)).tolist() if keys.size else []
        if len(present) == 1:
            return [(present[0], None)]
        return [(c, codes == c) for c in present]

    @staticmethod
    def _find(ids: np.ndarray, keys: np.ndarray) -> np.ndarray:
        pos = np.searchsorted(ids, keys)
        hit = pos < ids.size
        hit[hit] = ids[pos[hit]] == keys[hit]
        return np.where(hit, pos, -1)

    def lookup(self, keys: np.ndarray) -> np.ndarray:
        """(n,) location of each key, -1 where absent."""
        out = np.full(keys.shape, -1, dtype=np.int64)
        if self._dense:
            for c, m in self._by_source(keys):
                arr = self._dense.get(c)
                if arr is None:
                    continue
                seqs = (keys if m is None else keys[m]) & LOW
                inside = seqs < arr.size
                got = np.full(seqs.shape, -1, dtype=np.int64)
                got[inside] = arr[seqs[inside]]
                if m is None:
                    out = got
                else:
                    out[m] = got
        if self._main.size or self._recent.size:
            miss = np.flatnonzero(out < 0)
            for ids, loc in ((self._main, self._main_loc), (self._recent, self._recent_loc)):
                if ids.size and miss.size:
                    p = self._find(ids, keys[miss])
                    found = p >= 0
                    out[miss[found]] = loc[p[found]]
        return out

    def add(self, keys: np.ndarray, locs: np.ndarray) -> None:
        """Insert new (absent, distinct) keys."""
        sparse: list[np.ndarray] = []
        for c, m in self._by_source(keys):
            k = keys if m is None else keys[m]
            v = locs if m is None else locs[m]
            seqs = k & LOW
            held = self._held.get(c, 0)
            dense = seqs < max(DENSE_MIN, 2 * (held + seqs.size))
            if not dense.all():
                sparse.append(np.flatnonzero(m)[~dense] if m is not None
                              else np.flatnonzero(~dense))
                seqs, v = seqs[dense], v[dense]
            if seqs.size == 0:
                continue
            arr = self._dense.get(c)
            top = int(seqs.max()) + 1
            if arr is None or arr.size < top:
                size = max(1024, arr.size if arr is not None else 0)
                while size < top:
                    size *= 2
                grown = np.full(size, -1, dtype=np.int64)
                if arr is not None:
                    grown[: arr.size] = arr
                arr = self._dense[c] = grown
            arr[seqs] = v
            self._held[c] = held + int(seqs.size)
        self._n += int(keys.size)
        if sparse:
            rows = np.concatenate(sparse)
            self._add_sparse(keys[rows], locs[rows])

    def _add_sparse(self, keys: np.ndarray, locs: np.ndarray) -> None:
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
        arr = self._dense.get(key >> SHIFT)
        seq = key & LOW
        if arr is not None and seq < arr.size and arr[seq] >= 0:
            arr[seq] = loc
            return
        for ids, locs in ((self._main, self._main_loc), (self._recent, self._recent_loc)):
            p = self._find(ids, np.array([key], dtype=np.int64))[0]
            if p >= 0:
                locs[p] = loc
                return
        raise KeyError(key)

    def items(self) -> tuple[np.ndarray, np.ndarray]:
        """(ids, locations), sorted by id."""
        ids = [self._main, self._recent]
        loc = [self._main_loc, self._recent_loc]
        for c, arr in self._dense.items():
            seqs = np.flatnonzero(arr >= 0)
            ids.append((np.int64(c) << SHIFT) | seqs.astype(np.int64))
            loc.append(arr[seqs])
        all_ids, all_loc = np.concatenate(ids), np.concatenate(loc)
        o = np.argsort(all_ids, kind="stable")
        return all_ids[o], all_loc[o]
