"""Columnar storage of one dimension's contributions, in the canonical (Y, y) form.

Rows are appended in arrival order and never move. Per row: packed Y (k,), y (d,), and the
derived covariance and mean computed once from them (so every replica derives the same
bits). The four live side by side in one row-major record array `rec` (N, 2k + 2d), so
the compiled gate, which visits rows key by key (not in arrival order), reads each row
from one or two cache lines; `yp`, `yv`, `pp`, `xv` are component-major views of it
((k, N), (d, N), (k, N), (d, N)) for the numpy code.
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
        self.live = np.zeros(0, dtype=bool)  # fused and gated (held, not equivocated)
        self.held = np.zeros(0, dtype=bool)  # kept and passed on to replicas
        self.digest = np.zeros(0, dtype=np.uint64)  # content digest (see digests)
        self.width = 2 * self.k + 2 * d
        self.rec = np.zeros((0, self.width))

    @property
    def yp(self) -> np.ndarray:
        """(k, N) packed information matrices (a view)."""
        return self.rec[:, : self.k].T

    @property
    def yv(self) -> np.ndarray:
        """(d, N) information vectors (a view)."""
        return self.rec[:, self.k: self.k + self.d].T

    @property
    def pp(self) -> np.ndarray:
        """(k, N) packed covariances inv(Y) (a view)."""
        return self.rec[:, self.k + self.d: 2 * self.k + self.d].T

    @property
    def xv(self) -> np.ndarray:
        """(d, N) means P y (a view)."""
        return self.rec[:, 2 * self.k + self.d:].T

    def _grow(self, need: int) -> None:
        # Grow 8x while small: np.empty only reserves address space (pages are touched
        # as rows arrive), so a generous capacity is cheap, and every growth copies and
        # touches the whole store again.
        cap = max(64, self._cap)
        while cap < need:
            cap *= 8 if cap < (1 << 20) else 2
        if cap == self._cap:
            return
        for name in ("src", "seq", "time_us", "keyc", "corr", "live", "held", "digest"):
            old = getattr(self, name)
            new = np.empty(cap, dtype=old.dtype)
            new[: self.n] = old[: self.n]
            setattr(self, name, new)
        rec = np.empty((cap, self.width))
        rec[: self.n] = self.rec[: self.n]
        self.rec = rec
        self._cap = cap

    def records(self, yp: np.ndarray, yv: np.ndarray) -> np.ndarray:
        """(m, width) records holding yp (k, m) and yv (d, m); P and x not derived yet."""
        rec = np.zeros((yv.shape[1], self.width))
        rec[:, : self.k] = yp.T
        rec[:, self.k: self.k + self.d] = yv.T
        return rec

    def append(self, src: np.ndarray, seq: np.ndarray, time_us: np.ndarray, keyc: np.ndarray,
               corr: np.ndarray, rec: np.ndarray, derived: bool, digest: np.ndarray,
               live: np.ndarray | bool = True) -> np.ndarray:
        """Append m rows, rec (m, width) (see `records`; `derived`: P and x are filled in
        too). Returns their row indices (m,)."""
        m = int(seq.shape[0])
        self._grow(self.n + m)
        sl = slice(self.n, self.n + m)
        self.src[sl], self.seq[sl], self.time_us[sl] = src, seq, time_us
        self.keyc[sl], self.corr[sl], self.live[sl] = keyc, corr, live
        self.held[sl] = True
        self.digest[sl] = digest
        self.rec[sl] = rec
        if derived and self.derived == self.n:
            self.derived = self.n + m
        rows = np.arange(self.n, self.n + m)
        self.n += m
        return rows

    def derive(self) -> None:
        """Covariance and mean of the rows appended since the last call (one batch)."""
        if self.d == 3 and self.n > self.derived:
            from droneswarm.fusion.kernels import derive3

            derive3(self.rec, self.derived, self.n)
            self.derived = self.n
            return
        for a in range(self.derived, self.n, CHUNK):
            sl = slice(a, min(a + CHUNK, self.n))
            pp, _ok = symops.inv(self.yp[:, sl])
            self.pp[:, sl] = pp
            self.xv[:, sl] = symops.matvec(pp, self.yv[:, sl])
        self.derived = self.n

    def digests(self, rec: np.ndarray, time_us: np.ndarray, corr: np.ndarray,
                key_digest: np.ndarray) -> np.ndarray:
        """(m,) uint64 content digests of rows rec (m, width): the stored (Y, y) bits, the
        time, the correlated flag and the key's digest, mixed (FNV-1a over 64-bit words,
        then a splitmix64 finaliser). Equal on every replica for equal content."""
        if rec.flags.c_contiguous and rec.dtype == np.float64:
            from droneswarm.fusion import kernels

            return kernels.digests(rec.view(np.uint64), self.k + self.d,
                                   np.ascontiguousarray(time_us, dtype=np.int64),
                                   np.ascontiguousarray(corr, dtype=bool),
                                   np.ascontiguousarray(key_digest, dtype=np.uint64))
        return self.digests_reference(rec, time_us, corr, key_digest)

    def digests_reference(self, rec: np.ndarray, time_us: np.ndarray, corr: np.ndarray,
                          key_digest: np.ndarray) -> np.ndarray:
        """digests in numpy (kernels.digests is the compiled twin)."""
        words = np.ascontiguousarray(rec[:, : self.k + self.d]).view(np.uint64)
        h = np.full(words.shape[0], 0xCBF29CE484222325, dtype=np.uint64)
        prime = np.uint64(0x100000001B3)
        cols = [words[:, i] for i in range(words.shape[1])]
        cols += [time_us.astype(np.int64).view(np.uint64), corr.astype(np.uint64),
                 key_digest.astype(np.uint64)]
        for w in cols:
            h = (h ^ w) * prime
        h ^= h >> np.uint64(30)
        h *= np.uint64(0xBF58476D1CE4E5B9)
        h ^= h >> np.uint64(27)
        h *= np.uint64(0x94D049BB133111EB)
        h ^= h >> np.uint64(31)
        return h

    def copy(self) -> Store:
        new = Store(self.d)
        new._grow(self.n)
        for name in ("src", "seq", "time_us", "keyc", "corr", "live", "held", "digest"):
            getattr(new, name)[: self.n] = getattr(self, name)[: self.n]
        new.rec[: self.n] = self.rec[: self.n]
        new.n = self.n
        new.derived = self.derived
        return new
