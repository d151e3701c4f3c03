"""KeyRows: one key's rows in canonical order, kept up to date without touching the others.

A key holds the store rows filed under it, sorted by (source rank, seq) and merged with
new rows as they come (a searchsorted insert, O(rows of this key)), so evaluating one key
never scans the store. When a new source changes the ranks, the order is rebuilt on the
next use. It also caches the key's evaluations, one per set of excluded sources, and the
robust-start centre of each long source block (evaluation.evaluate), dropped when that
source's rows on the key change. A long key of 3-D rows also keeps its records gathered
component-major in canonical order (the gate's input, see kernels.gather3), updated by the
same inserts, so a query after one new contribution does not gather every row again.
A long source block of a long key also keeps its rows' means sorted per component (a function of the
block's rows), so new rows of that source are inserted there and the block's centre is
read from the middle instead of taking a median of every row again.
"""

from __future__ import annotations

from collections.abc import Hashable

import numpy as np

from droneswarm.fusion import evaluation
from droneswarm.fusion.evaluation import KeyEval
from droneswarm.fusion.store import Store

SHIFT = 40
COLS_MIN_ROWS = 512  # keys at least this long keep their gathered records


def _insert(a: np.ndarray, at: np.ndarray, values: np.ndarray) -> np.ndarray:
    """np.insert along the last axis; one concatenation when every value goes to one place
    (the usual case: new rows of one source, appended after its others)."""
    if at.size and at[0] == at[-1]:
        p = int(at[0])
        return np.concatenate((a[..., :p], values, a[..., p:]), axis=-1)
    return np.insert(a, at, values, axis=a.ndim - 1)


def _view(buf: np.ndarray, m: int) -> np.ndarray:
    """The first 18 m values of a 1-D buffer as a C-contiguous (18, m) array."""
    return buf[: 18 * m].reshape(18, m)


class KeyRows:
    """Rows of one key (dimension d) and its cached evaluations."""

    __slots__ = ("key", "code", "d", "srcs", "evals", "used", "centres", "all_live", "_idx",
                 "_comp", "_pending", "_version", "_cols", "_spare", "_sorted")

    def __init__(self, key: Hashable, code: int, d: int) -> None:
        self.key, self.code, self.d = key, code, d
        self.srcs: frozenset[int] = frozenset()
        self.evals: dict[frozenset[int], KeyEval] = {}
        self.used: list[frozenset[int]] = []  # the excluded set used at each trust level
        self.centres: dict[int, tuple[float, float, float]] = {}  # source code -> centre
        self.all_live = True  # no row of the key was ever held out of the fusion
        self._idx = np.zeros(0, dtype=np.int64)
        self._comp = np.zeros(0, dtype=np.int64)
        self._pending: list[np.ndarray] = []
        self._version = -1
        self._cols: np.ndarray | None = None  # (18, len(_idx)), aligned with _idx
        self._spare = np.zeros(0)  # the other buffer an insert writes into (no allocation)
        self._sorted: dict[int, tuple[np.ndarray, int]] = {}  # source code -> (buffer
        # (3, capacity), n): its rows' means, the first n of each component sorted (a long
        # block of 3-D rows, none correlated or held out)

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
            new = np.concatenate(self._pending) if self._pending else np.zeros(0, np.int64)
            allr = np.concatenate([self._idx, new])
            comp = (rank[store.src[allr]] << SHIFT) | store.seq[allr]
            o = np.lexsort((store.digest[allr], comp))
            self._idx, self._comp = allr[o], comp[o]
            self._pending, self._version = [], version
            self._cols = None
            self._track_centres(store, new, rank)
        elif self._pending:
            new = np.concatenate(self._pending)
            comp = (rank[store.src[new]] << SHIFT) | store.seq[new]
            o = np.lexsort((store.digest[new], comp))
            new, comp = new[o], comp[o]
            at = np.searchsorted(self._comp, comp, side="right")
            self._idx = _insert(self._idx, at, new)
            self._comp = _insert(self._comp, at, comp)
            if self._cols is not None:
                self._insert_cols(store, at, new)
            self._pending = []
            self._track_centres(store, new, rank)
        return self._idx

    def _track_centres(self, store: Store, new: np.ndarray, rank: np.ndarray) -> None:
        """After new rows came in: each long block they belong to gets its sorted means
        (built once, then the new means inserted) and its robust-start centre from them,
        the median as the gate takes it (the mean of the two middle values)."""
        if self.d != 3 or new.size == 0:
            return
        if not self.all_live or int(new.max()) >= store.derived:
            self._sorted.clear()  # rows held out, or means not derived yet: the gate's way
            return
        from droneswarm.fusion.kernels import sorted_insert3

        least = evaluation.CENTRE_MIN_ROWS
        if self._idx.size < max(least, COLS_MIN_ROWS):  # a short key: medians are cheap
            return
        codes = store.src[new]
        todo = [int(codes[0])] if new.size == 1 else np.unique(codes).tolist()
        if not self._sorted:  # which blocks are long, all at once
            r = rank[np.array(todo, dtype=np.int64)] << SHIFT
            a_all = np.searchsorted(self._comp, r)
            b_all = np.searchsorted(self._comp, r + (1 << SHIFT))
            todo = [c for c, n_c in zip(todo, (b_all - a_all).tolist(), strict=True)
                    if n_c >= least]
        for c in todo:
            kept = self._sorted.get(c)
            if kept is None:
                r0 = int(rank[c]) << SHIFT
                a, b = np.searchsorted(self._comp, [r0, r0 + (1 << SHIFT)])
                mine = self._idx[a:b]
                if mine.size < least or store.corr[mine].any():
                    continue
                buf, n = np.zeros((3, mine.size + mine.size // 4 + 16)), 0
            else:
                buf, n = kept
                mine = new if new.size == 1 else new[codes == c]
                if store.corr[mine].any():
                    del self._sorted[c]
                    continue
            vals = np.ascontiguousarray(store.rec[mine, 15:18].T)
            if n + mine.size > buf.shape[1]:
                grown = np.zeros((3, 2 * (n + mine.size)))
                grown[:, :n] = buf[:, :n]
                buf = grown
            if mine.size > 32:  # many at once (or the first time): sort, not insert
                buf[:, : n + mine.size] = np.sort(np.concatenate((buf[:, :n], vals), axis=1),
                                                  axis=1)
                n, vals = n + mine.size, vals[:, :0]
            self.centres[c] = sorted_insert3(buf, n, vals)
            self._sorted[c] = (buf, n + vals.shape[1])

    def live_cols(self, store: Store, live: np.ndarray) -> np.ndarray | None:
        """The records of `live` (what live_rows just returned) gathered component-major
        (18, m), for a long key of 3-D rows whose rows are all live (else None). Call
        after Store.derive."""
        if (self.d != 3 or live is not self._idx or self._idx.size < COLS_MIN_ROWS
                or self._pending):
            return None
        from droneswarm.fusion.kernels import gather3

        if self._cols is None:
            if int(self._idx.max()) >= store.derived:
                return None
            m = self._idx.size
            self._cols = _view(np.empty(18 * (m + m // 4 + 64)), m)
            self._cols[...] = gather3(self._idx, store.rec)
        return self._cols

    def _insert_cols(self, store: Store, at: np.ndarray, new: np.ndarray) -> None:
        """Keep the gathered records aligned with _idx after inserting rows `new` at `at`."""
        from droneswarm.fusion.kernels import gather3, insert_cols

        if self._cols is None or int(new.max()) >= store.derived:
            self._cols = None
            return
        m = self._cols.shape[1] + new.size
        if self._spare.size < 18 * m:
            self._spare = np.empty(18 * (m + m // 4 + 64))
        out = _view(self._spare, m)
        insert_cols(self._cols, at, gather3(new, store.rec), out)
        base = self._cols.base
        self._spare = base if isinstance(base, np.ndarray) else np.zeros(0)
        self._cols = out

    def live_rows(self, store: Store, rank: np.ndarray, version: int) -> tuple[np.ndarray, int]:
        """(live rows in canonical order, how many held rows are equivocated)."""
        idx = self.rows(store, rank, version)
        if self.all_live:
            return idx, 0
        live = store.live[idx]
        if live.all():
            return idx, 0
        return idx[live], int((store.held[idx] & ~live).sum())

    def changed(self, code: int) -> None:
        """A row of source `code` on this key left the fusion (an equivocation), or came
        in held out of it."""
        self.centres.pop(code, None)
        self._sorted.pop(code, None)
        self.all_live = False

    def equivocated_rows(self, store: Store) -> np.ndarray:
        idx = self._idx if not self._pending else np.concatenate([self._idx, *self._pending])
        return idx[store.held[idx] & ~store.live[idx]]
