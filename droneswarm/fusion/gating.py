"""Order-independent chi-squared gating, vectorized over many keys ("segments") at once.

Rows are contributions in canonical order (key, source, seq); `seg` says which key each
belongs to. Every contribution is tested against the fusion of the *others* in its key
(leave-one-out), d2 = (x_i - x_o)^T (P_i + P_o)^-1 (x_i - x_o), computed through the
identity d2 = (x_i - x_T)^T (P_i - P_T)^-1 (x_i - x_T) with the fusion T of the whole
active set (no per-row inverse of the others' information). Each step, per key: when at
most half of the survivors fail (and the key is large), all failures go at once and
rejected rows that pass against the survivors' fusion come back; otherwise only the
worst goes (ties: the larger id). Steps repeat until nothing changes. Sums are
sequential in canonical order over masked rows (adding 0.0 is exact) and every other
operation is elementwise per row or per key, so the accepted subset and the fused bits
are a function of the set: not of arrival order, nor of which keys are evaluated together.
"""

from __future__ import annotations

from functools import cache

import numpy as np
from scipy.stats import chi2

from droneswarm.fusion import symops
from droneswarm.fusion.config import FusionConfig

Sums = tuple[np.ndarray, np.ndarray, np.ndarray]  # Y (k, S), y (d, S), count (S,)


@cache
def chi2_bound(confidence: float, dim: int) -> float:
    """Squared Mahalanobis distance bound at `confidence` for a dim-dimensional residual."""
    return float(chi2.ppf(confidence, dim))


class Rows:
    """Contributions of several keys in canonical order, as positions into a record array.

    seg (m,): segment index, non-decreasing; src (m,): source rank (canonical), for
    distinct-source counts; idx (m,): each row's position in `rec` (N, 2k + 2d), whose
    columns are the packed information matrix Y (k), information vector y (d), packed
    covariance P = inv(Y) (k) and mean P y (d) (store.Store's layout). The compiled gate
    reads `rec` in place; the numpy path takes (k, m) / (d, m) copies (`yp`, `yv`, `pp`,
    `xv`) on first use.
    """

    __slots__ = ("seg", "nseg", "src", "idx", "rec", "k", "d", "_taken")

    def __init__(self, seg: np.ndarray, nseg: int, src: np.ndarray, idx: np.ndarray,
                 rec: np.ndarray, k: int, d: int) -> None:
        self.seg, self.nseg, self.src, self.idx = seg, nseg, src, idx
        self.rec, self.k, self.d = rec, k, d
        self._taken: tuple[np.ndarray, ...] | None = None

    @classmethod
    def of(cls, seg: np.ndarray, nseg: int, src: np.ndarray, yp: np.ndarray, yv: np.ndarray,
           pp: np.ndarray, xv: np.ndarray) -> Rows:
        """Rows holding exactly yp (k, m), yv (d, m), pp (k, m), xv (d, m)."""
        rec = np.ascontiguousarray(np.concatenate([yp, yv, pp, xv]).T)
        return cls(seg, nseg, src, np.arange(seg.shape[0]), rec, yp.shape[0], yv.shape[0])

    @property
    def m(self) -> int:
        return int(self.seg.shape[0])

    def _arrays(self) -> tuple[np.ndarray, ...]:
        if self._taken is None:
            k, d = self.k, self.d
            t = self.rec[self.idx].T
            self._taken = (t[:k], t[k: k + d], t[k + d: 2 * k + d], t[2 * k + d:])
        return self._taken

    @property
    def yp(self) -> np.ndarray:
        return self._arrays()[0]

    @property
    def yv(self) -> np.ndarray:
        return self._arrays()[1]

    @property
    def pp(self) -> np.ndarray:
        return self._arrays()[2]

    @property
    def xv(self) -> np.ndarray:
        return self._arrays()[3]

    def take(self, sel: np.ndarray) -> Rows:
        """The rows sel (sorted positions), keeping segment numbers."""
        return Rows(self.seg[sel], self.nseg, self.src[sel], self.idx[sel], self.rec,
                    self.k, self.d)


def segment_sums(rows: Rows, mask: np.ndarray) -> Sums:
    """Sequential per-segment sums of Y, y over rows where mask: (k, S), (d, S), count (S,)."""
    w = mask.astype(float)
    n = rows.nseg
    buf = np.empty_like(w)
    ys_mat = np.stack([np.bincount(rows.seg, weights=np.multiply(c, w, out=buf), minlength=n)
                       for c in rows.yp])
    ys_vec = np.stack([np.bincount(rows.seg, weights=np.multiply(c, w, out=buf), minlength=n)
                       for c in rows.yv])
    cnt = np.bincount(rows.seg, weights=w, minlength=n).astype(np.int64)
    return ys_mat, ys_vec, cnt


def fused(sums_mat: np.ndarray, sums_vec: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Covariance (k, S), mean (d, S) and ok (S,) from summed information."""
    p, ok = symops.inv(sums_mat)
    return p, symops.matvec(p, sums_vec), ok


CHUNK = 16384  # rows per elementwise pass: temporaries stay in cache


def distances(rows: Rows, active: np.ndarray, sums: Sums) -> np.ndarray:
    """(m,) squared distance of each row from the fusion of the other active rows."""
    ys_mat, ys_vec, cnt = sums
    p_t, x_t, ok_t = fused(ys_mat, ys_vec)
    out = np.empty(rows.m)
    for a in range(0, rows.m, CHUNK):
        sl = slice(a, a + CHUNK)
        out[sl] = _distances(rows, sl, active[sl], sums, p_t, x_t, ok_t, cnt)
    return out


def _distances(rows: Rows, sl: slice, active: np.ndarray, sums: Sums, p_t: np.ndarray,
               x_t: np.ndarray, ok_t: np.ndarray, cnt: np.ndarray) -> np.ndarray:
    seg = rows.seg[sl]
    pp, xv = rows.pp[:, sl], rows.xv[:, sl]
    sign = np.where(active, -1.0, 1.0)
    d2, ok = symops.quad_inv(pp + sign * p_t[:, seg], xv - x_t[:, seg])
    usable = ok_t[seg] & ((cnt[seg] - active) >= 1)
    # Where P_i - P_T lost its precision (one row holds nearly all the information), use
    # the direct form with the others' information.
    redo = np.flatnonzero(usable & ~ok & active)
    if redo.size:
        ys_mat, ys_vec, _cnt = sums
        s2 = seg[redo]
        yo = ys_mat[:, s2] - rows.yp[:, sl][:, redo]
        po, ok_o = symops.inv(yo)
        xo = symops.matvec(po, ys_vec[:, s2] - rows.yv[:, sl][:, redo])
        d2_sub, ok_s = symops.quad_inv(pp[:, redo] + po, xv[:, redo] - xo)
        d2[redo] = np.where(ok_o & ok_s, d2_sub, 0.0)
        ok[redo] = ok_o & ok_s
    return np.where(usable & ok, d2, 0.0)


def _last_per_segment(idx: np.ndarray, seg: np.ndarray) -> np.ndarray:
    if idx.size == 0:
        return idx
    s = seg[idx]
    return idx[np.r_[s[1:] != s[:-1], True]]


def _segments_of(seg: np.ndarray) -> np.ndarray:
    """Distinct values of a sorted segment array."""
    if seg.size == 0:
        return seg
    return seg[np.r_[True, seg[1:] != seg[:-1]]]


def gate(rows: Rows, eligible: np.ndarray, dim: int, config: FusionConfig,
         start: np.ndarray | None = None, skip: np.ndarray | None = None,
         prior: Sums | None = None) -> tuple[np.ndarray, Sums, np.ndarray]:
    """The consistent subset per segment (see module doc and gate_reference).

    d = 3 runs the compiled kernel (kernels.gate3, bit-identical to gate_reference).
    prior: per-segment sums (S columns) of the start set, known to the caller: skipped
    segments take theirs instead of summing again.
    """
    if rows.k != 6 or rows.m == 0:
        return gate_reference(rows, eligible, dim, config, start, skip)
    from droneswarm.fusion.kernels import gate3

    active = eligible.copy() if start is None else (start & eligible)
    bounds = np.arange(rows.nseg)
    starts = np.searchsorted(rows.seg, bounds, side="left")
    ends = np.searchsorted(rows.seg, bounds, side="right")
    skip_arr = np.zeros(rows.nseg, dtype=bool) if skip is None else skip
    sy, sv, cnt, converged = gate3(
        rows.idx, starts, ends, rows.rec,
        np.ascontiguousarray(eligible), active, np.ascontiguousarray(skip_arr),
        chi2_bound(config.gate_confidence, dim), config.gate_batch_min_count,
        config.gate_max_rounds, *(prior if prior is not None and skip is not None
                                  else _NO_PRIOR))
    return active, (sy, sv, cnt), converged


_NO_PRIOR = (np.zeros((6, 0)), np.zeros((3, 0)), np.zeros(0, dtype=np.int64))


def gate_reference(rows: Rows, eligible: np.ndarray, dim: int, config: FusionConfig,
                   start: np.ndarray | None = None, skip: np.ndarray | None = None,
                   ) -> tuple[np.ndarray, Sums, np.ndarray]:
    """The consistent subset per segment, in numpy (see module doc).

    start: initial active rows (default: every eligible row). skip (S,): segments known
    to be converged from `start`, not gated again. Each step removes failing survivors
    and re-admits rejected rows that pass against the survivors' fusion; a row is
    re-admitted at most gate_max_rounds times. Returns (active (m,), the active rows'
    sums per segment, converged (S,): False where that limit cut the search short).
    """
    thr = chi2_bound(config.gate_confidence, dim)
    active = eligible.copy() if start is None else (start & eligible)
    k, d = rows.k, rows.d
    converged = np.ones(rows.nseg, dtype=bool)
    if rows.m == 0:
        return active, (np.zeros((k, rows.nseg)), np.zeros((d, rows.nseg)),
                        np.zeros(rows.nseg, dtype=np.int64)), converged
    sums = segment_sums(rows, active)
    sel = np.arange(rows.m) if skip is None else np.flatnonzero(~skip[rows.seg])
    first = sel.size == rows.m  # the initial sums already cover every row
    readmitted = np.zeros(rows.m, dtype=np.int64)
    while sel.size:
        # Segments outside sel are converged: recomputing them changes nothing, so when
        # sel is most of the rows, work on all rows instead of copying a subset.
        in_sel = None
        if 2 * sel.size > rows.m:
            if sel.size != rows.m:
                in_sel = np.zeros(rows.m, dtype=bool)
                in_sel[sel] = True
            sel = np.arange(rows.m)
        sub = rows if sel.size == rows.m else rows.take(sel)
        act = active[sel]
        s_sub = sums if first else segment_sums(sub, act)
        first = False
        live = _segments_of(sub.seg)
        sums[0][:, live], sums[1][:, live], sums[2][live] = (
            s_sub[0][:, live], s_sub[1][:, live], s_sub[2][live])
        dd = distances(sub, act, s_sub)
        exceed = act & (dd > thr)
        back = (eligible[sel] & ~act & (dd <= thr) & (s_sub[2][sub.seg] > 0))
        if in_sel is not None:
            exceed &= in_sel
            back &= in_sel
        if skip is not None:
            back &= ~skip[sub.seg]
        capped = back & (readmitted[sel] >= config.gate_max_rounds)
        if capped.any():
            converged[sub.seg[capped]] = False
            back &= ~capped
        if not exceed.any() and not back.any():
            break
        n_exceed = np.bincount(sub.seg, weights=exceed, minlength=rows.nseg)
        n_act = s_sub[2]
        batch_seg = (n_exceed <= (n_act - 1) / 2) & (n_act >= config.gate_batch_min_count)
        masked = np.where(act, dd, -np.inf)
        starts = np.searchsorted(sub.seg, live)
        segmax = np.full(rows.nseg, -np.inf)
        segmax[live] = np.maximum.reduceat(masked, starts)
        worst = _last_per_segment(np.flatnonzero(exceed & (masked == segmax[sub.seg])),
                                  sub.seg)
        remove = exceed & batch_seg[sub.seg]
        remove[worst] = True
        # Re-admit only where the survivors are settled or the step is a batch step (the
        # fusion they were tested against is not dominated by what leaves).
        settle = (n_exceed == 0) | batch_seg
        back &= settle[sub.seg]
        active[sel[remove]] = False
        active[sel[back]] = True
        readmitted[sel[back]] += 1
        changed = np.zeros(rows.nseg, dtype=bool)
        changed[sub.seg[remove | back]] = True
        sel = sel[changed[sub.seg]]
    return active, sums, converged


def distinct_sources(rows: Rows, mask: np.ndarray) -> np.ndarray:
    """(S,) number of distinct sources among masked rows per segment."""
    from droneswarm.fusion.kernels import distinct_sources as count

    return count(rows.seg, rows.src, np.ascontiguousarray(mask), rows.nseg)
