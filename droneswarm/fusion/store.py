"""Columnar storage of one dimension's contributions, in the canonical (Y, y) form.

Rows are appended in arrival order and never move; a key keeps its rows' indices sorted
in canonical (source rank, seq) order. Per row: packed Y (k,), y (d,), and the derived
covariance and mean computed once from them (so every replica derives the same bits).
"""

from __future__ import annotations

import numpy as np

from droneswarm.fusion import symops

# Row statuses after gating.
ACCEPTED, REJECTED, CONFLICTING, QUARANTINED, PENDING = 0, 1, 2, 3, 4
STATUS_NAMES = ("accepted", "rejected", "conflicting", "quarantined", "pending")
CHUNK = 16384  # rows per elementwise pass (temporaries stay in cache)


class Store:
    """Growable (component, row) arrays for contributions of dimension d."""

    def __init__(self, d: int) -> None:
        self.d = d
        self.k = symops.packed_size(d)
        self.n = 0
        self.derived = 0  # rows [0, derived) have pp and xv
        self._cap = 0
        self.src = np.zeros(0, dtype=np.int64)
        self.seq = np.zeros(0, dtype=np.int64)
        self.time_us = np.zeros(0, dtype=np.int64)
        self.keyc = np.zeros(0, dtype=np.int64)
        self.corr = np.zeros(0, dtype=bool)
        self.live = np.zeros(0, dtype=bool)
        self.status0 = np.zeros(0, dtype=np.int8)
        self.status = np.zeros(0, dtype=np.int8)
        self.yp = np.zeros((self.k, 0))
        self.yv = np.zeros((d, 0))
        self.pp = np.zeros((self.k, 0))
        self.xv = np.zeros((d, 0))

    def _grow(self, need: int) -> None:
        cap = max(64, self._cap)
        while cap < need:
            cap *= 2
        if cap == self._cap:
            return
        for name in ("src", "seq", "time_us", "keyc", "corr", "live", "status0", "status"):
            old = getattr(self, name)
            new = np.empty(cap, dtype=old.dtype)
            new[: self.n] = old[: self.n]
            setattr(self, name, new)
        for name in ("yp", "yv", "pp", "xv"):
            old = getattr(self, name)
            new = np.empty((old.shape[0], cap))
            new[:, : self.n] = old[:, : self.n]
            setattr(self, name, new)
        self._cap = cap

    def append(self, src: np.ndarray, seq: np.ndarray, time_us: np.ndarray, keyc: np.ndarray,
               corr: np.ndarray, yp: np.ndarray, yv: np.ndarray) -> np.ndarray:
        """Append m rows (yp (k, m), yv (d, m)); returns their row indices (m,)."""
        m = int(seq.shape[0])
        self._grow(self.n + m)
        sl = slice(self.n, self.n + m)
        self.src[sl], self.seq[sl], self.time_us[sl] = src, seq, time_us
        self.keyc[sl], self.corr[sl], self.live[sl] = keyc, corr, True
        self.status0[sl] = PENDING
        self.status[sl] = PENDING
        self.yp[:, sl], self.yv[:, sl] = yp, yv
        rows = np.arange(self.n, self.n + m)
        self.n += m
        return rows

    def derive(self) -> None:
        """Covariance and mean of the rows appended since the last call (one batch)."""
        for a in range(self.derived, self.n, CHUNK):
            sl = slice(a, min(a + CHUNK, self.n))
            pp, _ok = symops.inv(self.yp[:, sl])
            self.pp[:, sl] = pp
            self.xv[:, sl] = symops.matvec(pp, self.yv[:, sl])
        self.derived = self.n

    def content(self, row: int) -> bytes:
        """The stored bits of a row, to compare two contributions with the same id."""
        return (self.yp[:, row].tobytes() + self.yv[:, row].tobytes()
                + int(self.time_us[row]).to_bytes(8, "little", signed=True)
                + bytes([bool(self.corr[row])]))

    def copy(self) -> Store:
        new = Store(self.d)
        new._grow(self.n)
        for name in ("src", "seq", "time_us", "keyc", "corr", "live", "status0", "status"):
            getattr(new, name)[: self.n] = getattr(self, name)[: self.n]
        for name in ("yp", "yv", "pp", "xv"):
            getattr(new, name)[:, : self.n] = getattr(self, name)[:, : self.n]
        new.n = self.n
        new.derived = self.derived
        return new
