"""Compiled (numba) validation for the 3-D case (landmark positions), the ingest hot path.

The numpy code in contribution.py and symops.py is the reference: canon3 performs the
same floating-point operations in the same order (closed-form 3x3 inverse), so its
results are bit-identical to it, and tests hold it to that. What it saves is the
interpreter and the temporaries of a dozen full-width numpy passes per batch. Compiled on
first use and cached next to the module (cache=True).

error_model="numpy": a division by zero gives inf or nan as in numpy, never an exception
(such values are masked by the same `ok` flags as in the reference).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

_JIT: dict[str, Any] = {"cache": True, "error_model": "numpy", "nogil": True}


@njit(**_JIT)
def _inv3(a00: float, a01: float, a02: float, a11: float, a12: float, a22: float,
          ) -> tuple[float, float, float, float, float, float, bool]:
    """symops.inv for one packed 3x3 matrix: (inverse packed..., ok); zeros where not ok."""
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    det = a00 * c00 + a01 * c01 + a02 * c02
    ok = (a00 > 0) and (c22 > 0) and (det > 0)
    if not ok:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False
    return c00 / det, c01 / det, c02 / det, c11 / det, c12 / det, c22 / det, True


@njit(**_JIT)
def _matvec3(p0: float, p1: float, p2: float, p3: float, p4: float, p5: float,
             v0: float, v1: float, v2: float) -> tuple[float, float, float]:
    """symops.matvec for one packed matrix (Python's sum starts from 0)."""
    return (0.0 + p0 * v0 + p1 * v1 + p2 * v2,
            0.0 + p1 * v0 + p3 * v1 + p4 * v2,
            0.0 + p2 * v0 + p4 * v1 + p5 * v2)


# canon3 outcome codes (the first failing check, in the order of contribution._canonicalize)
OK, BAD_VEC, BAD_MAT, ASYMMETRIC, BAD_DIAG, NOT_PD, SUSPECT, OVERFLOW = range(8)


@njit(**_JIT)
def canon3(vec: np.ndarray, mat: np.ndarray, is_cov: np.ndarray, symmetry_rtol: float,
           max_condition: float) -> tuple[np.ndarray, np.ndarray]:
    """contribution._canonicalize for d = 3, plus store.Store.derive, row by row.

    vec (n, 3), mat (n, 3, 3), is_cov (n,). Returns the store records (n, 18): packed Y,
    y, packed P = inv(Y), x = P y (valid where code is OK); and code (n,) int8: the first
    check that failed. SUSPECT means the trace bound could not rule out an eigenvalue
    ratio above max_condition (the caller confirms with an eigensolver); the record is
    filled and OVERFLOW (a non-finite number in the record) is not checked for it (the
    caller checks the record).
    """
    n = vec.shape[0]
    rec = np.zeros((n, 18))
    code = np.zeros(n, dtype=np.int8)
    for r in range(n):
        v0, v1, v2 = vec[r, 0], vec[r, 1], vec[r, 2]
        if not (np.isfinite(v0) and np.isfinite(v1) and np.isfinite(v2)):
            code[r] = BAD_VEC
            continue
        finite = True
        for i in range(3):
            for j in range(3):
                if not np.isfinite(mat[r, i, j]):
                    finite = False
        if not finite:
            code[r] = BAD_MAT
            continue
        a00, a01, a02 = mat[r, 0, 0], mat[r, 0, 1], mat[r, 0, 2]
        a11, a12, a22 = mat[r, 1, 1], mat[r, 1, 2], mat[r, 2, 2]
        scale = max(abs(a00), abs(a01), abs(a02), abs(a11), abs(a12), abs(a22))
        asym = max(0.0, abs(a01 - mat[r, 1, 0]), abs(a02 - mat[r, 2, 0]),
                   abs(a12 - mat[r, 2, 1]))
        if asym > symmetry_rtol * scale:
            code[r] = ASYMMETRIC
            continue
        if not (a00 > 0 and a11 > 0 and a22 > 0):
            code[r] = BAD_DIAG
            continue
        i0, i1, i2, i3, i4, i5, pd = _inv3(a00, a01, a02, a11, a12, a22)
        if not pd:
            code[r] = NOT_PD
            continue
        det = (a00 * (a11 * a22 - a12 * a12) - a01 * (a01 * a22 - a02 * a12)
               + a02 * (a01 * a12 - a02 * a11))
        tr = a00 + a11 + a22
        rough = tr ** 3 / (det if det > 0 else 1e-300)
        if is_cov[r]:
            y0, y1, y2, y3, y4, y5 = i0, i1, i2, i3, i4, i5
            u0, u1, u2 = _matvec3(i0, i1, i2, i3, i4, i5, v0, v1, v2)
        else:
            y0, y1, y2, y3, y4, y5 = a00, a01, a02, a11, a12, a22
            u0, u1, u2 = v0, v1, v2
        p0, p1, p2, p3, p4, p5, _ok = _inv3(y0, y1, y2, y3, y4, y5)
        x0, x1, x2 = _matvec3(p0, p1, p2, p3, p4, p5, u0, u1, u2)
        out = (y0, y1, y2, y3, y4, y5, u0, u1, u2, p0, p1, p2, p3, p4, p5, x0, x1, x2)
        for c in range(18):
            rec[r, c] = out[c]
        if rough > max_condition:
            code[r] = SUSPECT
            continue
        for c in range(18):  # (Y, y) and the (P, x) the store derives back from them
            if not np.isfinite(out[c]):
                code[r] = OVERFLOW
    return rec, code


def warm() -> None:
    """Compile every kernel now (about 5 s the first time, then loaded from the cache
    next to this module): `make` runs it at install so no flight pays it mid-air."""
    ok = np.ones(4, dtype=np.bool_)
    canon3(np.ones((4, 3)), np.tile(np.eye(3), (4, 1, 1)), ok, 1e-9, 1e12)
