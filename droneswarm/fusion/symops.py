"""Batched small symmetric matrices, stored packed and component-major.

A batch of n symmetric d x d matrices is a (k, n) array, k = d(d+1)/2, holding the upper
triangle row by row; vectors are (d, n). Every operation is elementwise over the batch
(closed forms for d = 3, the landmark case), so the result for one matrix never depends
on its neighbours or on the batch size: the property that keeps beliefs bit-identical.
Other dimensions go through numpy.linalg per matrix.
"""

from __future__ import annotations

from functools import cache

import numpy as np


@cache
def tri_pairs(d: int) -> tuple[tuple[int, int], ...]:
    """(i, j) with i <= j in the packed order."""
    return tuple((i, j) for i in range(d) for j in range(i, d))


@cache
def _index(d: int) -> np.ndarray:
    """(d, d) array mapping a full position to its packed component."""
    idx = np.zeros((d, d), dtype=np.intp)
    for c, (i, j) in enumerate(tri_pairs(d)):
        idx[i, j] = idx[j, i] = c
    return idx


def packed_size(d: int) -> int:
    return d * (d + 1) // 2


@cache
def dim_of_packed(k: int) -> int:
    d = int(round((np.sqrt(8 * k + 1) - 1) / 2))
    return d


def pack(m: np.ndarray) -> np.ndarray:
    """(n, d, d) -> (k, n), the upper triangle."""
    d = m.shape[-1]
    rows = [i for i, _ in tri_pairs(d)]
    cols = [j for _, j in tri_pairs(d)]
    return np.ascontiguousarray(m[:, rows, cols].T)


def unpack(p: np.ndarray) -> np.ndarray:
    """(k, n) -> (n, d, d), exactly symmetric."""
    d = dim_of_packed(p.shape[0])
    return np.ascontiguousarray(p[_index(d)].transpose(2, 0, 1))


def inv(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of each matrix in (k, n). Returns (inverse (k, n), ok (n,) positive definite).

    Where ok is False the inverse is filled with zeros.
    """
    k, n = a.shape
    if k == 6:
        a00, a01, a02, a11, a12, a22 = a
        c00 = a11 * a22 - a12 * a12
        c01 = a02 * a12 - a01 * a22
        c02 = a01 * a12 - a02 * a11
        c11 = a00 * a22 - a02 * a02
        c12 = a01 * a02 - a00 * a12
        c22 = a00 * a11 - a01 * a01
        det = a00 * c00 + a01 * c01 + a02 * c02
        ok = (a00 > 0) & (c22 > 0) & (det > 0)
        safe = np.where(ok, det, 1.0)
        out = np.stack([c00, c01, c02, c11, c12, c22]) / safe
        out[:, ~ok] = 0.0
        return out, ok
    full = unpack(a)
    if n == 0:
        return np.zeros((k, 0)), np.zeros(0, dtype=bool)
    finite = np.isfinite(full).all(axis=(1, 2))
    full[~finite] = np.eye(full.shape[-1])
    ok = finite & (np.linalg.eigvalsh(full)[:, 0] > 0)
    full[~ok] = np.eye(full.shape[-1])
    out = pack(np.linalg.inv(full))
    out[:, ~ok] = 0.0
    return out, ok


def matvec(a: np.ndarray, v: np.ndarray) -> np.ndarray:
    """A v for (k, n) matrices and (d, n) vectors -> (d, n)."""
    d = v.shape[0]
    idx = _index(d)
    return np.stack([sum(a[idx[i, j]] * v[j] for j in range(d)) for i in range(d)])


def quad(a: np.ndarray, v: np.ndarray) -> np.ndarray:
    """v^T A v for (k, n) matrices and (d, n) vectors -> (n,)."""
    return np.asarray(np.sum(v * matvec(a, v), axis=0))


def min_eig_ratio(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(smallest eigenvalue, largest / smallest) of each matrix in (k, n); validation only."""
    ev = np.linalg.eigvalsh(unpack(a))
    lo, hi = ev[:, 0], ev[:, -1]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(lo > 0, hi / np.where(lo > 0, lo, 1.0), np.inf)
    return lo, ratio


def quad_inv(a: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """v^T A^-1 v for (k, n) matrices, (d, n) vectors -> ((n,), ok (n,) positive definite).

    d = 3: an LDL^T factorisation in closed form, ok where every pivot is positive and not
    lost to cancellation (pivot > 1e-10 of its diagonal entry).
    """
    if a.shape[0] == 6:
        with np.errstate(all="ignore"):  # failed pivots are masked by ok
            return _quad_inv3(a, v)
    inv_a, ok = inv(a)
    return quad(inv_a, v), ok


def _quad_inv3(a: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a00, a01, a02, a11, a12, a22 = a
    v0, v1, v2 = v
    l10 = a01 / a00
    l20 = a02 / a00
    d1 = a11 - l10 * a01
    e12 = a12 - l20 * a01
    l21 = e12 / d1
    d2 = a22 - l20 * a02 - l21 * e12
    z1 = v1 - l10 * v0
    z2 = v2 - l20 * v0 - l21 * z1
    ok = (a00 > 0) & (d1 > 1e-10 * a11) & (d2 > 1e-10 * a22)
    q = v0 * v0 / a00 + z1 * z1 / d1 + z2 * z2 / d2
    return np.where(ok, q, 0.0), ok
