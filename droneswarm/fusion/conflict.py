"""Conflict reports: two consistent clusters that disagree are reported, not averaged.

After the gate, the rejected rows of each key are gated again. If they hold a consistent
cluster that is far from the first (chi-squared on the two fusions), the clusters are
ranked (more sources, then more contributions, then the lowest id): a better supported
second cluster wins outright; one about as well supported (conflict_min_fraction,
conflict_min_sources) makes a ConflictReport and is neither fused nor blamed.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from droneswarm.fusion import symops
from droneswarm.fusion.config import FusionConfig
from droneswarm.fusion.gating import Rows, Sums, chi2_bound, distinct_sources, fused, gate
from droneswarm.fusion.results import Cluster, ConflictReport
from droneswarm.fusion.store import ACCEPTED, CONFLICTING, REJECTED

ClusterFn = Callable[[np.ndarray, np.ndarray, np.ndarray], Cluster]


def find_conflicts(rows: Rows, rest: np.ndarray, active: np.ndarray, sums: Sums, status: np.ndarray,
                   starts: np.ndarray, ends: np.ndarray, d: int, config: FusionConfig,
                   cluster: ClusterFn) -> dict[int, ConflictReport]:
    """Gate the rejected rows again (per segment). A second cluster that is better
    supported wins (its rows become accepted, the first's rejected); one about as well
    supported is a conflict, reported instead of averaged. Updates active, status and sums
    in place; cluster(x (d,), p (k,), row positions) builds a report's Cluster."""
    out: dict[int, ConflictReport] = {}
    if not rest.any():
        return out
    cfg = config
    # A second cluster can only matter (conflict, or outranking the first) where the
    # rejected rows are numerous enough or come from at least as many sources.
    n1, s1 = sums[2], distinct_sources(rows, active)
    n_rest = np.bincount(rows.seg, weights=rest, minlength=rows.nseg)
    s_rest = distinct_sources(rows, rest)
    need = (n_rest > 0) & ((n_rest >= cfg.conflict_min_fraction * n1) | (s_rest > s1)
                           | ((s_rest == s1) & (n_rest >= n1)))
    ri = np.flatnonzero(rest & need[rows.seg])
    if ri.size == 0:
        return out
    sub = rows.take(ri)
    second_sub, sums_b, _conv = gate(sub, np.ones(ri.size, dtype=bool), d, cfg)
    second = np.zeros(rows.m, dtype=bool)
    second[ri[second_sub]] = True
    n2, s2 = sums_b[2], distinct_sources(rows, second)
    p1, x1, ok1 = fused(sums[0], sums[1])
    p2, x2, ok2 = fused(sums_b[0], sums_b[1])
    dist, ok_s = symops.quad_inv(p1 + p2, x1 - x2)
    bound = chi2_bound(cfg.gate_confidence, d)
    apart = (n2 >= 1) & (n1 >= 1) & ok1 & ok2 & ok_s & (dist > bound)
    if not apart.any():
        return out
    first_a, first_b = _first_row(rows.seg, active, rows.nseg), _first_row(
        rows.seg, second, rows.nseg)
    # Rank clusters: more sources, then more contributions, then the lowest id.
    swap = apart & _lex_less((-s2, -n2, first_b), (-s1, -n1, first_a))
    major_n, minor_n = np.where(swap, n2, n1), np.where(swap, n1, n2)
    major_s, minor_s = np.where(swap, s2, s1), np.where(swap, s1, s2)
    conflict = apart & (minor_n >= cfg.conflict_min_fraction * major_n) & (
        (minor_s >= cfg.conflict_min_sources) | (minor_s >= major_s))
    sw_row = swap[rows.seg]
    a_rows, b_rows = active & apart[rows.seg], second & apart[rows.seg]
    minor_rows = np.where(sw_row, a_rows, b_rows)
    major_rows = np.where(sw_row, b_rows, a_rows)
    status[major_rows] = ACCEPTED
    status[minor_rows] = np.where(conflict[rows.seg], CONFLICTING, REJECTED)[minor_rows]
    active[major_rows], active[minor_rows] = True, False
    for s in np.flatnonzero(swap).tolist():
        sums[0][:, s], sums[1][:, s], sums[2][s] = sums_b[0][:, s], sums_b[1][:, s], n2[s]
    for s in np.flatnonzero(conflict).tolist():
        sl = slice(int(starts[s]), int(ends[s]))
        ma = np.flatnonzero(a_rows[sl]) + sl.start
        mb = np.flatnonzero(b_rows[sl]) + sl.start
        ca = cluster(x1[:, s], p1[:, s], ma)
        cb = cluster(x2[:, s], p2[:, s], mb)
        if swap[s]:
            ca, cb = cb, ca
        out[s] = ConflictReport((ca, cb), float(dist[s]), bound)
    return out


def _first_row(seg: np.ndarray, mask: np.ndarray, nseg: int) -> np.ndarray:
    """(S,) index of the first masked row per segment (a large number where none)."""
    out = np.full(nseg, np.iinfo(np.int64).max, dtype=np.int64)
    a = np.flatnonzero(mask)
    if a.size:
        s = seg[a]
        f = np.r_[True, s[1:] != s[:-1]]
        out[s[f]] = a[f]
    return out


def _lex_less(a: tuple[np.ndarray, ...], b: tuple[np.ndarray, ...]) -> np.ndarray:
    """Elementwise lexicographic a < b for tuples of equal-shape arrays."""
    less = np.zeros(a[0].shape, dtype=bool)
    equal = np.ones(a[0].shape, dtype=bool)
    for x, y in zip(a, b, strict=True):
        less |= equal & (x < y)
        equal &= x == y
    return less
