"""Which constraints agree with each of many candidate transforms, in one numpy pass.

The frame growth (droneswarm.mapping.alignment.grow_frames) scores every candidate
placement of a drone by how many constraints to the aligned drones agree with it. Asked
one (candidate, aligned drone) at a time, that is tens of thousands of agreeing_rows
calls on a few hundred rows each at 64 drones, and the cost is the calls, not the
arithmetic. Here every pair's rows are stacked once (`StackedPairs`), and one call tests
E entries (pair, r_from_s, anchors) at once over all their rows, flat.

The booleans are bit for bit those of `alignment.agreeing_rows` asked once per entry:
each step is the same IEEE operation on the same operands, only laid out flat
(elementwise arithmetic in the same order, norms reduced over the same last axis of 3,
per-row rotation products as the same stacked 3x3 BLAS products). The one step whose
rounding depends on the layout is the (n, 3) @ (3, 3) product of the rows with a
rotation (BLAS kernels pick their path by the matrix size), so it is made per pair,
stacked over that pair's entries, with each slice the same (n, 3) @ (3, 3) product on
the same rows as agreeing_rows. tests/mapping/test_agreement_batched.py holds the two
to each other on random input, rows on the gates included.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from droneswarm.mapping.config import MappingConfig
from droneswarm.mapping.consistency import PairNoise, drift_variances
from droneswarm.mapping.errors import MappingError
from droneswarm.rotations import rotation_angle

PairRows = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, PairNoise]


@dataclass(frozen=True)
class StackedPairs:
    """The rows of P pairs one after another (N rows in all): p (N, 3) (s side),
    q (N, 3) (r side), h (N, 4, 4), oriented (N,), var_t_m2 / var_r_rad2 (N,); per pair
    its first row start (P,), its rows n (P,), its drift rates rho (P, 4) (rho_t_r,
    rho_t_s, rho_r_r, rho_r_s). `pairs[i]` holds the arrays of pair i unstacked (the
    per-pair rotation product runs on those)."""

    p: np.ndarray
    q: np.ndarray
    h: np.ndarray
    oriented: np.ndarray
    var_t_m2: np.ndarray
    var_r_rad2: np.ndarray
    start: np.ndarray
    n: np.ndarray
    rho: np.ndarray
    pairs: tuple[PairRows, ...]

    @classmethod
    def of(cls, pairs: Sequence[PairRows]) -> StackedPairs:
        """Stack pairs given as (p (n, 3), q (n, 3), h (n, 4, 4), oriented (n,), noise)."""
        n = np.array([len(x[0]) for x in pairs], dtype=np.int64)
        start = np.concatenate([[0], np.cumsum(n)[:-1]]).astype(np.int64)

        def cat(i: int, shape: tuple[int, ...]) -> np.ndarray:
            parts = [np.asarray(x[i], dtype=float).reshape(-1, *shape) for x in pairs]
            return np.concatenate(parts) if parts else np.zeros((0, *shape))

        oriented = (np.concatenate([np.asarray(x[3], dtype=bool) for x in pairs])
                    if pairs else np.zeros(0, dtype=bool))

        def var(name: str) -> np.ndarray:
            parts = [np.broadcast_to(np.asarray(getattr(x[4], name), dtype=float), len(x[0]))
                     for x in pairs]
            return np.concatenate(parts) if parts else np.zeros(0)

        var_t, var_r = var("var_t_m2"), var("var_r_rad2")
        rho = np.array([[x[4].rho_t_r, x[4].rho_t_s, x[4].rho_r_r, x[4].rho_r_s]
                        for x in pairs], dtype=float).reshape(-1, 4)
        return cls(cat(0, (3,)), cat(1, (3,)), cat(2, (4, 4)), oriented, var_t, var_r, start,
                   n, rho, tuple(pairs))


@dataclass(frozen=True)
class Agreement:
    """The rows of E entries, flat (M rows): ok (M,) bool, entry (M,) (which entry the
    row belongs to, entries in the order given), row (M,) (its index in its pair)."""

    ok: np.ndarray
    entry: np.ndarray
    row: np.ndarray
    entries: int

    def counts(self) -> np.ndarray:
        """(E,) int64: how many rows of each entry agree."""
        return np.bincount(self.entry[self.ok], minlength=self.entries).astype(np.int64)

    def of_entry(self, e: int) -> np.ndarray:
        """(n,) bool of entry e, in its pair's row order."""
        sel = self.entry == e
        return self.ok[sel][np.argsort(self.row[sel], kind="stable")]


def agreeing(stack: StackedPairs, pair: np.ndarray, r_from_s: np.ndarray,
             anchor_p: np.ndarray, anchor_q: np.ndarray, config: MappingConfig) -> Agreement:
    """For each entry e: which rows of pair[e] agree with r_from_s[e] (E, 4, 4), fitted at
    anchor_p[e] (s side) / anchor_q[e] (r side) (E, 3): agreeing_rows on that pair."""
    pair = np.asarray(pair, dtype=np.int64)
    n_entries = len(pair)
    if (pair.shape != (n_entries,) or r_from_s.shape != (n_entries, 4, 4)
            or anchor_p.shape != (n_entries, 3) or anchor_q.shape != (n_entries, 3)):
        raise MappingError(f"agreeing: pair {pair.shape}, r_from_s {r_from_s.shape}, anchors "
                           f"{anchor_p.shape} / {anchor_q.shape}; want (E,), (E, 4, 4), (E, 3)")
    if n_entries and not (0 <= pair.min() and pair.max() < len(stack.n)):
        raise MappingError(f"agreeing: pair indices {pair.min()}..{pair.max()} outside the "
                           f"{len(stack.n)} stacked pairs")
    order = np.argsort(pair, kind="stable")  # entries of one pair side by side
    sp, t = pair[order], r_from_s[order]
    ne = stack.n[sp]
    m = int(ne.sum())
    e_sorted = np.repeat(np.arange(n_entries), ne)
    first = np.concatenate([[0], np.cumsum(ne)[:-1]]).astype(np.int64)
    row = np.arange(m, dtype=np.int64) - first[e_sorted]
    rows = stack.start[sp][e_sorted] + row
    ap, aq = anchor_p[order][e_sorted], anchor_q[order][e_sorted]
    lp = np.linalg.norm(stack.p[rows] - ap, axis=-1)
    lq = np.linalg.norm(stack.q[rows] - aq, axis=-1)
    rho_t_r, rho_t_s, rho_r_r, rho_r_s = stack.rho[sp][e_sorted].T
    var_t, var_r = drift_variances(2.0 * stack.var_t_m2[rows], 2.0 * stack.var_r_rad2[rows],
                                   (rho_t_r, rho_t_s, rho_r_r, rho_r_s), lp, lq)
    k = config.pcm_k_sigma
    gate_t = np.maximum(k * np.sqrt(var_t), config.pcm_gate_m)
    pred = np.empty((m, 3))
    runs = np.flatnonzero(np.r_[True, sp[1:] != sp[:-1]]).tolist() if n_entries else []
    for a, b in zip(runs, [*runs[1:], n_entries][:len(runs)], strict=True):
        lo, hi = int(first[a]), int(first[b - 1] + ne[b - 1])
        p = stack.pairs[int(sp[a])][0]
        rot = t[a:b, :3, :3]
        pred[lo:hi] = (p @ np.swapaxes(rot, 1, 2) + t[a:b, None, :3, 3]).reshape(-1, 3)
    ok = np.linalg.norm(pred - stack.q[rows], axis=-1) < gate_t
    o = np.flatnonzero(stack.oriented[rows])
    if len(o):
        gate_r = np.maximum(k * np.sqrt(var_r[o]), config.pcm_gate_rad)
        ang = rotation_angle(np.swapaxes(stack.h[rows[o], :3, :3], 1, 2)
                             @ t[e_sorted[o], :3, :3])
        ok[o] &= ang < gate_r
    return Agreement(ok, order[e_sorted], row, n_entries)
