"""Order-independent chi-squared gating, vectorized over many keys ("segments") at once.

Rows are contributions in canonical order (key, source, seq); `seg` says which key each
belongs to. Each step tests every contribution against the fusion of the *others* in its
key (leave-one-out): d2 = (x_i - x_o)^T (P_i + P_o)^-1 (x_i - x_o). Per key the worst
offender above the bound is removed (ties: the larger id goes), plus, in large keys, every
offender at least gate_batch_fraction as bad as the worst; repeat until every survivor
passes, then re-admit rejected rows that pass against the survivors' fusion, and repeat.
Sums are sequential in canonical order over masked rows (adding 0.0 is exact), so the
accepted set and the fused bits are a function of the set, not of arrival order.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np
from scipy.stats import chi2

from droneswarm.fusion import symops
from droneswarm.fusion.config import FusionConfig


@cache
def chi2_bound(confidence: float, dim: int) -> float:
    """Squared Mahalanobis distance bound at `confidence` for a dim-dimensional residual."""
    return float(chi2.ppf(confidence, dim))


@dataclass
class Rows:
    """Contributions of several keys in canonical order. Shapes: (m,), (k, m), (d, m)."""

    seg: np.ndarray  # (m,) segment index, non-decreasing
    nseg: int
    src: np.ndarray  # (m,) source rank (canonical), for distinct-source counts
    yp: np.ndarray  # (k, m) packed information matrices
    yv: np.ndarray  # (d, m) information vectors
    pp: np.ndarray  # (k, m) packed covariances, inv(yp)
    xv: np.ndarray  # (d, m) means, pp @ yv

    @property
    def m(self) -> int:
        return int(self.seg.shape[0])

    def starts(self) -> np.ndarray:
        return np.searchsorted(self.seg, np.arange(self.nseg))


def segment_sums(rows: Rows, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sequential per-segment sums of Y, y over rows where mask: (k, S), (d, S), count (S,)."""
    w = mask.astype(float)
    ys_mat = np.stack([np.bincount(rows.seg, weights=c * w, minlength=rows.nseg)
                       for c in rows.yp])
    ys_vec = np.stack([np.bincount(rows.seg, weights=c * w, minlength=rows.nseg)
                       for c in rows.yv])
    cnt = np.bincount(rows.seg, weights=w, minlength=rows.nseg).astype(np.int64)
    return ys_mat, ys_vec, cnt


def distances(rows: Rows, active: np.ndarray, sums: tuple[np.ndarray, np.ndarray, np.ndarray],
              ) -> np.ndarray:
    """(m,) squared distance of each row from the fusion of the other active rows."""
    ys_mat, ys_vec, cnt = sums
    own = active.astype(float)
    yo = ys_mat[:, rows.seg] - rows.yp * own
    vo = ys_vec[:, rows.seg] - rows.yv * own
    po, ok_o = symops.inv(yo)
    xo = symops.matvec(po, vo)
    s_inv, ok_s = symops.inv(rows.pp + po)
    d2 = symops.quad(s_inv, rows.xv - xo)
    usable = ok_o & ok_s & ((cnt[rows.seg] - active) >= 1)
    return np.where(usable, d2, 0.0)


def _last_per_segment(idx: np.ndarray, seg: np.ndarray) -> np.ndarray:
    if idx.size == 0:
        return idx
    s = seg[idx]
    return idx[np.r_[s[1:] != s[:-1], True]]


def gate(rows: Rows, eligible: np.ndarray, dim: int, config: FusionConfig,
         ) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Largest mutually consistent subset per segment (see module doc).

    Returns (active (m,), d2 (m,) against the final fusion, final sums).
    """
    thr = chi2_bound(config.gate_confidence, dim)
    active = eligible.copy()
    starts = rows.starts()
    d2 = np.zeros(rows.m)
    sums = segment_sums(rows, active)
    if rows.m == 0:
        return active, d2, sums
    for _round in range(config.gate_max_rounds):
        while True:
            sums = segment_sums(rows, active)
            d2 = distances(rows, active, sums)
            exceed = active & (d2 > thr)
            if not exceed.any():
                break
            masked = np.where(active, d2, -np.inf)
            segmax = np.maximum.reduceat(masked, starts)[rows.seg]
            worst = _last_per_segment(np.flatnonzero(exceed & (masked == segmax)), rows.seg)
            big = sums[2][rows.seg] >= config.gate_batch_min_count
            batch = exceed & big & (masked >= config.gate_batch_fraction * segmax)
            active[worst] = False
            active[batch] = False
        readmit = eligible & ~active & (d2 <= thr)
        if not readmit.any():
            break
        active |= readmit
    return active, d2, sums


def distinct_sources(rows: Rows, mask: np.ndarray) -> np.ndarray:
    """(S,) number of distinct sources among masked rows per segment."""
    a = np.flatnonzero(mask)
    if a.size == 0:
        return np.zeros(rows.nseg, dtype=np.int64)
    s, r = rows.seg[a], rows.src[a]
    first = np.r_[True, (s[1:] != s[:-1]) | (r[1:] != r[:-1])]
    return np.bincount(s[first], minlength=rows.nseg)


def fused(sums_mat: np.ndarray, sums_vec: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Covariance (k, S), mean (d, S) and ok (S,) from summed information."""
    p, ok = symops.inv(sums_mat)
    return p, symops.matvec(p, sums_vec), ok
