"""The source-level gate: which contributions of a key are fused, decided from the set.

Rows are contributions of several keys ("segments") in canonical order (key, source rank,
seq); consecutive rows of one source in one key form a "block". A source cannot vouch
for itself: every row is tested against the fusion of the OTHER sources' accepted rows
(its own source's other rows only when no other source has any), and every block on the
key is tested as one estimate against the same fusion, so a small bias claimed precisely
fails on the block even where each row passes.

The search (a fixed number of batch steps, not one row per step):
 1. robust start: per block the component-wise median of its rows' means, per key the
    median of those over blocks (one vote per source); the rows within the chi-squared
    bound of that centre start accepted (if none, the rows of the block nearest to it);
 2. each step accepts exactly the eligible rows that pass the row test (fuse_confidence)
    and whose block passes the block test (gate_block_confidence) against the current
    accepted set; it stops when the set repeats, after gate_max_steps at most (a key
    whose accepted set would empty keeps its most consistent block).
Sums are sequential (np.bincount) in canonical order and every other operation is
elementwise per row, block or key, so the result is a function of the set of rows: not of
arrival order, nor of which keys are evaluated together.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from droneswarm.fusion import symops
from droneswarm.fusion.gating import chi2_bound

Sums = tuple[np.ndarray, np.ndarray, np.ndarray]  # Y (k, G), y (d, G), count (G,)


class Rows:
    """Segmented rows. seg (m,) and blk (m,) non-decreasing; blk_seg (B,) each block's
    segment; idx (m,): each row's position in the store's record array rec (N, 2k + 2d)
    (packed Y, y, packed P = inv(Y), mean x). `cols` (2k + 2d, m) is those records
    gathered component-major on first use (the compiled gate reads it; the numpy code
    reads its views yp (k, m), yv (d, m), pp (k, m), xv (d, m))."""

    __slots__ = ("seg", "nseg", "blk", "blk_seg", "idx", "rec", "k", "d", "_cols", "_taken",
                 "_bounds")

    def __init__(self, seg: np.ndarray, nseg: int, blk: np.ndarray, blk_seg: np.ndarray,
                 idx: np.ndarray, rec: np.ndarray, k: int, d: int,
                 cols: np.ndarray | None = None,
                 bounds: tuple[np.ndarray, ...] | None = None) -> None:
        self.seg, self.nseg, self.blk, self.blk_seg = seg, nseg, blk, blk_seg
        self.idx, self.rec, self.k, self.d = idx, rec, k, d
        self._cols = cols
        self._taken: tuple[np.ndarray, ...] | None = None
        self._bounds = bounds

    @property
    def cols(self) -> np.ndarray:
        if self._cols is None:
            if self.k == 6:
                from droneswarm.fusion.kernels import gather3

                self._cols = gather3(self.idx, self.rec)
            else:
                self._cols = np.ascontiguousarray(self.rec[self.idx].T)
        return self._cols

    @property
    def m(self) -> int:
        return int(self.seg.shape[0])

    @property
    def nblk(self) -> int:
        return int(self.blk_seg.shape[0])

    def _arrays(self) -> tuple[np.ndarray, ...]:
        if self._taken is None:
            k, d = self.k, self.d
            t = self.cols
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
        """Rows sel (sorted positions), keeping segment and block numbers."""
        cols = None if self._cols is None else self._cols[:, sel]
        return Rows(self.seg[sel], self.nseg, self.blk[sel], self.blk_seg, self.idx[sel],
                    self.rec, self.k, self.d, cols)

    def bounds(self) -> tuple[np.ndarray, ...]:
        """Row ranges of each segment and block, block ranges of each segment."""
        if self._bounds is not None:
            return self._bounds
        s = np.arange(self.nseg)
        b = np.arange(self.nblk)
        self._bounds = (
            np.searchsorted(self.seg, s), np.searchsorted(self.seg, s, side="right"),
            np.searchsorted(self.blk, b), np.searchsorted(self.blk, b, side="right"),
            np.searchsorted(self.blk_seg, s), np.searchsorted(self.blk_seg, s, side="right"))
        return self._bounds


def group_sums(rows: Rows, mask: np.ndarray, groups: np.ndarray, n: int) -> Sums:
    """Sequential sums over masked rows per group (seg or blk): (k, n), (d, n), (n,)."""
    w = mask.astype(float)
    buf = np.empty_like(w)
    ys_mat = np.stack([np.bincount(groups, weights=np.multiply(c, w, out=buf), minlength=n)
                       for c in rows.yp])
    ys_vec = np.stack([np.bincount(groups, weights=np.multiply(c, w, out=buf), minlength=n)
                       for c in rows.yv])
    cnt = np.bincount(groups, weights=w, minlength=n).astype(np.int64)
    return ys_mat, ys_vec, cnt


def fused(sums: Sums) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Covariance (k, G), mean (d, G) and ok (G,) (positive definite, count >= 1)."""
    p, ok = symops.inv(sums[0])
    return p, symops.matvec(p, sums[1]), ok & (sums[2] >= 1)


def fused_fast(sums: Sums) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """fused, compiled for d = 3 (kernels.fuse3, the same bits)."""
    if sums[0].shape[0] == 6:
        from droneswarm.fusion.kernels import fuse3

        return fuse3(np.ascontiguousarray(sums[0]), np.ascontiguousarray(sums[1]),
                     np.ascontiguousarray(sums[2], dtype=np.int64))
    return fused(sums)


def grouped_median(values: np.ndarray, groups: np.ndarray, n: int,
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(n,) median of values per group (mean of the two middle ones), and has (n,)."""
    order = np.lexsort((values, groups))
    g, v = groups[order], values[order]
    cnt = np.bincount(g, minlength=n)
    start = np.cumsum(cnt) - cnt
    has = cnt > 0
    med = np.zeros(n)
    lo, hi = (start + (cnt - 1) // 2)[has], (start + cnt // 2)[has]
    med[has] = v[lo] * 0.5 + v[hi] * 0.5
    return med, has


@dataclass
class Verdict:
    """Each row tested against the others, given an accepted set.

    d2 (m,): squared distance of each row from its reference (0 where none); tested (m,):
    a reference existed; passed (m,); per block: others (P (k, B), x (d, B), ok (B,)),
    the fusion of the other sources' accepted rows."""

    d2: np.ndarray
    tested: np.ndarray
    passed: np.ndarray
    others_p: np.ndarray
    others_x: np.ndarray
    others_ok: np.ndarray


def verdict(rows: Rows, active: np.ndarray, thr: float) -> Verdict:
    """Row tests against the fusion of the other sources' active rows (own block's other
    rows where no other source has any)."""
    blk_sums = group_sums(rows, active, rows.blk, rows.nblk)
    seg_sums = group_sums(rows, active, rows.seg, rows.nseg)
    bs = rows.blk_seg
    y_o = seg_sums[0][:, bs] - blk_sums[0]
    v_o = seg_sums[1][:, bs] - blk_sums[1]
    c_o = seg_sums[2][bs] - blk_sums[2]
    p_o, ok_o = symops.inv(y_o)
    x_o = symops.matvec(p_o, v_o)
    ok_o &= c_o >= 1
    d2 = np.zeros(rows.m)
    tested = np.zeros(rows.m, dtype=bool)
    b = rows.blk
    use = ok_o[b]
    r = np.flatnonzero(use)
    if r.size:
        q, ok = symops.quad_inv(rows.pp[:, r] + p_o[:, b[r]], rows.xv[:, r] - x_o[:, b[r]])
        d2[r], tested[r] = np.where(ok, q, 0.0), ok
    r = np.flatnonzero(~use)
    if r.size:
        act = active[r]
        w = act.astype(float)
        y_r = blk_sums[0][:, b[r]] - rows.yp[:, r] * w
        v_r = blk_sums[1][:, b[r]] - rows.yv[:, r] * w
        c_r = blk_sums[2][b[r]] - act
        p_r, ok_r = symops.inv(y_r)
        x_r = symops.matvec(p_r, v_r)
        q, ok = symops.quad_inv(rows.pp[:, r] + p_r, rows.xv[:, r] - x_r)
        ok &= ok_r & (c_r >= 1)
        d2[r], tested[r] = np.where(ok, q, 0.0), ok
    passed = ~tested | (d2 <= thr)
    return Verdict(d2, tested, passed, p_o, x_o, ok_o)


def block_test(rows: Rows, cand: np.ndarray, v: Verdict,
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each block's candidate rows fused, against the others' fusion: d2 (B,), tested (B,),
    count (B,) of candidate rows. d = 3 runs the compiled kernel (kernels.block_test3)."""
    if rows.k == 6 and rows.m:
        from droneswarm.fusion.kernels import block_test3

        _r0, _r1, b0, b1, _s0, _s1 = rows.bounds()
        return block_test3(rows.cols, b0, b1, np.ascontiguousarray(cand),
                           v.others_p, v.others_x, v.others_ok)
    return block_test_reference(rows, cand, v)


def block_test_reference(rows: Rows, cand: np.ndarray, v: Verdict,
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """block_test in numpy."""
    sums = group_sums(rows, cand, rows.blk, rows.nblk)
    p_c, x_c, ok_c = fused(sums)
    q, ok = symops.quad_inv(p_c + v.others_p, x_c - v.others_x)
    tested = ok & ok_c & v.others_ok
    return np.where(tested, q, 0.0), tested, sums[2]


def robust_start(rows: Rows, eligible: np.ndarray, thr: float) -> np.ndarray:
    """(m,) the eligible rows within the bound of each key's median-of-source-medians."""
    d = rows.xv.shape[0]
    sel = np.flatnonzero(eligible)
    start = np.zeros(rows.m, dtype=bool)
    if sel.size == 0:
        return start
    blk_c = np.zeros((d, rows.nblk))
    has_b = np.zeros(rows.nblk, dtype=bool)
    for c in range(d):
        blk_c[c], has_b = grouped_median(rows.xv[c, sel], rows.blk[sel], rows.nblk)
    bsel = np.flatnonzero(has_b)
    seg_c = np.zeros((d, rows.nseg))
    for c in range(d):
        seg_c[c], _has = grouped_median(blk_c[c, bsel], rows.blk_seg[bsel], rows.nseg)
    q, ok = symops.quad_inv(rows.pp[:, sel], rows.xv[:, sel] - seg_c[:, rows.seg[sel]])
    start[sel] = ok & (q <= thr)
    # Keys where no row is near the centre start from the nearest block (lowest rank on ties).
    got = np.bincount(rows.seg, weights=start, minlength=rows.nseg) > 0
    want = np.bincount(rows.seg[sel], minlength=rows.nseg) > 0
    empty = np.flatnonzero(want & ~got)
    if empty.size:
        cand = bsel[np.isin(rows.blk_seg[bsel], empty)]
        dist = ((blk_c[:, cand] - seg_c[:, rows.blk_seg[cand]]) ** 2).sum(axis=0)
        order = np.lexsort((cand, dist, rows.blk_seg[cand]))
        s_sorted = rows.blk_seg[cand][order]
        first = cand[order][np.r_[True, s_sorted[1:] != s_sorted[:-1]]]
        pick = np.zeros(rows.nblk, dtype=bool)
        pick[first] = True
        start |= eligible & pick[rows.blk]
    return start


@dataclass
class GateResult:
    """active (m,): the accepted rows; sums of them per segment; the final verdict;
    steps taken; converged (False where gate_max_steps cut the search); the compiled
    gate also gives each block's robust-start centre (3, B) and whether it has one (B,),
    and the blocks' sums over `active` (Y (6, B), y (3, B), count (B,))."""

    active: np.ndarray
    sums: Sums
    verdict: Verdict
    steps: int
    converged: bool
    centres: tuple[np.ndarray, np.ndarray] | None = None
    block_sums: Sums | None = None


def gate(rows: Rows, eligible: np.ndarray, dim: int, confidence: float, max_steps: int,
         block_confidence: float, centres: tuple[np.ndarray, np.ndarray] | None = None,
         ) -> GateResult:
    """The accepted subset per segment (see the module doc). Rows are tested at
    `confidence`, blocks at `block_confidence`. d = 3 runs the compiled kernel
    (kernels.gate3, bit-identical to gate_reference); `centres` ((3, B) values, (B,)
    known) are block centres the caller kept from an earlier gate of the same rows of
    those blocks (the median is not taken again)."""
    if rows.k != 6 or rows.m == 0:
        return gate_reference(rows, eligible, dim, confidence, max_steps, block_confidence)
    from droneswarm.fusion.kernels import gate3

    r0, r1, b0, b1, s0, s1 = rows.bounds()
    if centres is None:
        centres = (np.zeros((3, rows.nblk)), np.zeros(rows.nblk, dtype=bool))
    (active, sy, sv, cnt, d2, tested, passed, op, ox, ook, steps, conv, bc, bhas, bsy, bsv,
     bcnt) = gate3(
        rows.cols, r0, r1, b0, b1, s0, s1, np.ascontiguousarray(eligible),
        chi2_bound(confidence, dim), chi2_bound(block_confidence, dim), max_steps,
        centres[0], centres[1])
    return GateResult(active, (sy, sv, cnt), Verdict(d2, tested, passed, op, ox, ook),
                      int(steps), bool(conv), (bc, bhas), (bsy, bsv, bcnt))


def gate_reference(rows: Rows, eligible: np.ndarray, dim: int, confidence: float,
                   max_steps: int, block_confidence: float) -> GateResult:
    """gate in numpy, any dimension."""
    thr = chi2_bound(confidence, dim)
    thr_b = chi2_bound(block_confidence, dim)
    active = robust_start(rows, eligible, thr)
    v = verdict(rows, active, thr)
    steps, converged = 0, False
    while steps < max_steps:
        steps += 1
        cand = eligible & v.passed
        d2b, tested_b, _cnt = block_test_reference(rows, cand, v)
        new = cand & ~(tested_b & (d2b > thr_b))[rows.blk]
        new = _keep_nonempty(rows, active, new, d2b)
        if np.array_equal(new, active):
            converged = True
            break
        active = new
        v = verdict(rows, active, thr)
    sums = group_sums(rows, active, rows.seg, rows.nseg)
    return GateResult(active, sums, v, steps, converged)


def _keep_nonempty(rows: Rows, active: np.ndarray, new: np.ndarray, d2b: np.ndarray,
                   ) -> np.ndarray:
    """Where a step would empty a key, keep its active block with the smallest block
    distance (the most consistent source), lowest rank on ties."""
    had = np.bincount(rows.seg, weights=active, minlength=rows.nseg) > 0
    has = np.bincount(rows.seg, weights=new, minlength=rows.nseg) > 0
    lost = had & ~has
    if not lost.any():
        return new
    act_b = np.bincount(rows.blk, weights=active, minlength=rows.nblk) > 0
    cand = np.flatnonzero(act_b & lost[rows.blk_seg])
    order = np.lexsort((cand, d2b[cand], rows.blk_seg[cand]))
    s_sorted = rows.blk_seg[cand][order]
    first = cand[order][np.r_[True, s_sorted[1:] != s_sorted[:-1]]]
    keep = np.zeros(rows.nblk, dtype=bool)
    keep[first] = True
    return new | (active & keep[rows.blk])
