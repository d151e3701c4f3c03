"""Compiled (numba) loops for the 3-D case (landmark positions), the ledger's hot path:
validation (canon3) and the source-level gate (gate3, block_test3, finish3).

The numpy code in contribution.py, robust.py and symops.py is the reference: these
kernels perform the same floating-point operations in the same order (closed-form 3x3
inverse, LDL^T quadratic form, sequential sums in canonical order, medians as the mean of
the two middle values), so their results are bit-identical to it, and tests hold them to
that. What they save is the interpreter and the temporaries: the gate runs key by key with
each key's rows in cache, instead of dozens of full-width numpy passes per step. The gate
reads the rows gathered component-major (gather3: cols (18, m), in canonical order), and
the per-row tests are branch-free (_quad3), so their loops compile to vector instructions
(several rows per instruction; IEEE operations round the same in vector and scalar form,
and numba does not contract a*b+c into fused multiply-adds). Compiled on first use and
cached next to the module (cache=True).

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


@njit(**_JIT)
def _select(v: np.ndarray, n: int, k: int) -> float:
    """The k-th smallest of v[:n], reordering v[:n] in place so that v[:k] <= v[k] <=
    v[k + 1:n] (quickselect, median-of-three pivots; a range that does not shrink fast
    enough is sorted instead, so an adversarial order costs O(n log n), not O(n^2))."""
    lo, hi = 0, n - 1
    budget = 16
    m = n
    while m > 1:
        m >>= 1
        budget += 2
    while hi > lo:
        budget -= 1
        if budget < 0:
            v[lo: hi + 1] = np.sort(v[lo: hi + 1])
            break
        mid = (lo + hi) >> 1
        a, b, c = v[lo], v[mid], v[hi]
        if a > b:
            a, b = b, a
        if b > c:
            b = c
        pivot = a if a > b else b
        i, j = lo, hi
        while i <= j:
            while v[i] < pivot:
                i += 1
            while v[j] > pivot:
                j -= 1
            if i <= j:
                v[i], v[j] = v[j], v[i]
                i += 1
                j -= 1
        if k <= j:
            hi = j
        elif k >= i:
            lo = i
        else:
            break
    return v[k]


@njit(**_JIT)
def _median(buf: np.ndarray, n: int) -> float:
    """robust.grouped_median of buf[:n] (reordered in place): the mean of the two middle
    values (selected, not sorted: the same two values)."""
    hi = n // 2
    top = _select(buf, n, hi)
    low = top
    if (n - 1) // 2 < hi:
        low = buf[0]
        for j in range(1, hi):
            if buf[j] > low:
                low = buf[j]
    return low * 0.5 + top * 0.5


@njit(**_JIT)
def _quad3(a00: float, a01: float, a02: float, a11: float, a12: float, a22: float,
           v0: float, v1: float, v2: float) -> tuple[float, bool]:
    """symops._quad_inv3 for one matrix, (v^T A^-1 v or 0.0, ok), without branches (every
    operation is done, the result then selected): the same bits, and a loop over rows of
    it compiles to vector instructions."""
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
    return (q if ok else 0.0), ok


@njit(**_JIT)
def gather3(idx: np.ndarray, rec: np.ndarray) -> np.ndarray:
    """cols (18, m): the records rec[idx] (N, 18) component-major, so the kernels below
    read each component of consecutive rows from consecutive memory."""
    m = idx.shape[0]
    cols = np.empty((18, m))
    for r in range(m):
        i = idx[r]
        for c in range(18):
            cols[c, r] = rec[i, c]
    return cols


@njit(**_JIT)
def fuse3(sy: np.ndarray, sv: np.ndarray, cnt: np.ndarray,
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """robust.fused for d = 3: covariance (6, G), mean (3, G), ok (G,) of sums Y (6, G),
    y (3, G), count (G,)."""
    g = cnt.shape[0]
    p = np.zeros((6, g))
    x = np.zeros((3, g))
    ok = np.zeros(g, dtype=np.bool_)
    for j in range(g):
        p0, p1, p2, p3, p4, p5, okj = _inv3(sy[0, j], sy[1, j], sy[2, j], sy[3, j],
                                            sy[4, j], sy[5, j])
        x[0, j], x[1, j], x[2, j] = _matvec3(p0, p1, p2, p3, p4, p5, sv[0, j], sv[1, j],
                                             sv[2, j])
        p[0, j], p[1, j], p[2, j], p[3, j], p[4, j], p[5, j] = p0, p1, p2, p3, p4, p5
        ok[j] = okj and cnt[j] >= 1
    return p, x, ok


@njit(**_JIT)
def estimates3(sy: np.ndarray, sv: np.ndarray, cnt: np.ndarray) -> tuple:  # type: ignore[type-arg]
    """What evaluation takes from each key's sums Y (6, G), y (3, G), count (G,): fuse3's
    covariance (6, G), mean (3, G) and ok (G,), then finite (G,) (every number of P, x,
    Y, y finite) and the unpacked covariances and information matrices (G, 3, 3)."""
    p, x, ok = fuse3(sy, sv, cnt)
    g = cnt.shape[0]
    finite = np.ones(g, dtype=np.bool_)
    covs = np.empty((g, 3, 3))
    ymats = np.empty((g, 3, 3))
    for j in range(g):
        f = True
        for c in range(6):
            f = f and np.isfinite(p[c, j]) and np.isfinite(sy[c, j])
        for c in range(3):
            f = f and np.isfinite(x[c, j]) and np.isfinite(sv[c, j])
        finite[j] = f
        for a, (i0, i1) in enumerate(((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))):
            covs[j, i0, i1] = covs[j, i1, i0] = p[a, j]
            ymats[j, i0, i1] = ymats[j, i1, i0] = sy[a, j]
    return p, x, ok, finite, covs, ymats


@njit(**_JIT)
def derive3(rec: np.ndarray, a: int, b: int) -> None:
    """store.Store.derive for d = 3, in place: rows a..b of rec (N, 18) get P = inv(Y)
    and x = P y from their (Y, y)."""
    for r in range(a, b):
        p0, p1, p2, p3, p4, p5, _ok = _inv3(rec[r, 0], rec[r, 1], rec[r, 2], rec[r, 3],
                                            rec[r, 4], rec[r, 5])
        x0, x1, x2 = _matvec3(p0, p1, p2, p3, p4, p5, rec[r, 6], rec[r, 7], rec[r, 8])
        rec[r, 9], rec[r, 10], rec[r, 11], rec[r, 12], rec[r, 13], rec[r, 14] = (
            p0, p1, p2, p3, p4, p5)
        rec[r, 15], rec[r, 16], rec[r, 17] = x0, x1, x2


@njit(**_JIT)
def digests(words: np.ndarray, nw: int, time_us: np.ndarray, corr: np.ndarray,
            key_digest: np.ndarray) -> np.ndarray:
    """store.Store.digests, compiled (uint64 arithmetic wraps as in numpy): words (m, >=
    nw) uint64, the first nw of each row mixed, then the time, the flag and the key's
    digest (FNV-1a), then a splitmix64 finaliser. (m,) uint64."""
    m = words.shape[0]
    out = np.empty(m, dtype=np.uint64)
    prime = np.uint64(0x100000001B3)
    for r in range(m):
        h = np.uint64(0xCBF29CE484222325)
        for c in range(nw):
            h = (h ^ words[r, c]) * prime
        h = (h ^ np.uint64(time_us[r])) * prime
        h = (h ^ np.uint64(corr[r])) * prime
        h = (h ^ key_digest[r]) * prime
        h ^= h >> np.uint64(30)
        h *= np.uint64(0xBF58476D1CE4E5B9)
        h ^= h >> np.uint64(27)
        h *= np.uint64(0x94D049BB133111EB)
        h ^= h >> np.uint64(31)
        out[r] = h
    return out


@njit(**_JIT)
def insert_cols(cols: np.ndarray, at: np.ndarray, new: np.ndarray, out: np.ndarray) -> None:
    """out (18, m + k) = np.insert(cols, at, new, axis=1) for cols (18, m), new (18, k),
    at (k,) non-decreasing; each component copied in runs (slice copies: memcpy speed)."""
    m = cols.shape[1]
    k = at.shape[0]
    for c in range(18):
        src = 0
        dst = 0
        for j in range(k):
            p = at[j]
            n = p - src
            out[c, dst: dst + n] = cols[c, src: p]
            src = p
            dst += n
            out[c, dst] = new[c, j]
            dst += 1
        out[c, dst: dst + m - src] = cols[c, src: m]


@njit(**_JIT)
def sorted_insert3(buf: np.ndarray, n: int, vals: np.ndarray,
                   ) -> tuple[float, float, float]:
    """Insert vals (3, k) into buf (3, >= n + k), whose first n values of each component
    are sorted, keeping them sorted; returns the median of each component as the gate's
    _median takes it (the mean of the two middle values) over the n + k values."""
    k = vals.shape[1]
    for j in range(3):
        m = n
        for i in range(k):
            v = vals[j, i]
            lo, hi = 0, m
            while lo < hi:
                mid = (lo + hi) >> 1
                if buf[j, mid] <= v:
                    lo = mid + 1
                else:
                    hi = mid
            for q in range(m, lo, -1):
                buf[j, q] = buf[j, q - 1]
            buf[j, lo] = v
            m += 1
    t = n + k
    a, b = (t - 1) // 2, t // 2
    return (buf[0, a] * 0.5 + buf[0, b] * 0.5, buf[1, a] * 0.5 + buf[1, b] * 0.5,
            buf[2, a] * 0.5 + buf[2, b] * 0.5)


@njit(**_JIT)
def layout(idx: np.ndarray, sizes: np.ndarray, src_all: np.ndarray, corr_all: np.ndarray,
           seq_all: np.ndarray, cleared: np.ndarray) -> tuple:  # type: ignore[type-arg]
    """The segments and blocks of rows idx (m,) (segment s: the next sizes[s] of them; a
    block: consecutive rows of one source in one segment), in one pass, any dimension.

    Returns src (m,), corr (m,), counted (m,) (testable and past the source's
    clearance: seq > cleared[source]), seg (m,), blk (m,), blk_first (B,), and the
    bounds of robust.Rows: r0, r1 (S,), b0, b1 (B,), s0, s1 (S,)."""
    m = idx.shape[0]
    nseg = sizes.shape[0]
    seg = np.empty(m, dtype=np.int64)
    src = np.empty(m, dtype=np.int64)
    blk = np.empty(m, dtype=np.int64)
    corr = np.empty(m, dtype=np.bool_)
    counted = np.empty(m, dtype=np.bool_)
    first = np.empty(m, dtype=np.int64)
    r0 = np.empty(nseg, dtype=np.int64)
    r1 = np.empty(nseg, dtype=np.int64)
    s0 = np.empty(nseg, dtype=np.int64)
    s1 = np.empty(nseg, dtype=np.int64)
    r = 0
    nb = 0
    for s in range(nseg):
        r0[s] = r
        s0[s] = nb
        for j in range(sizes[s]):
            i = idx[r]
            c = src_all[i]
            if j == 0 or c != src[r - 1]:
                first[nb] = r
                nb += 1
            seg[r], src[r], blk[r] = s, c, nb - 1
            corr[r] = corr_all[i]
            counted[r] = (not corr_all[i]) and seq_all[i] > cleared[c]
            r += 1
        r1[s] = r
        s1[s] = nb
    b0 = first[:nb].copy()
    b1 = np.empty(nb, dtype=np.int64)
    for b in range(nb):
        b1[b] = first[b + 1] if b + 1 < nb else m
    return src, corr, counted, seg, blk, b0, r0, r1, b0, b1, s0, s1


@njit(**_JIT)
def seg_summary(status: np.ndarray, idx: np.ndarray, time_all: np.ndarray,
                r0: np.ndarray, r1: np.ndarray, accepted: int, pending: int,
                quarantined: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per segment: the latest time of an accepted row (the int64 minimum if none),
    whether a row is pending, whether every row is quarantined (S,)."""
    nseg = r0.shape[0]
    t_max = np.full(nseg, np.iinfo(np.int64).min, dtype=np.int64)
    pend = np.zeros(nseg, dtype=np.bool_)
    all_q = np.ones(nseg, dtype=np.bool_)
    for s in range(nseg):
        for r in range(r0[s], r1[s]):
            st = status[r]
            if st == accepted:
                t = time_all[idx[r]]
                if t > t_max[s]:
                    t_max[s] = t
            pend[s] = pend[s] or st == pending
            all_q[s] = all_q[s] and st == quarantined
    return t_max, pend, all_q


@njit(**_JIT)
def _masked_sum(cols: np.ndarray, a: int, b: int, mask: np.ndarray, t: np.ndarray) -> int:
    """t (9,) = sequential sums of (Y, y) over the masked rows a..b; returns their count."""
    for c in range(9):
        t[c] = 0.0
    n = 0
    for r in range(a, b):
        if mask[r]:
            for c in range(9):
                t[c] += cols[c, r]
            n += 1
    return n


@njit(**_JIT)
def _active_sums(cols: np.ndarray, s: int, b0: np.ndarray, b1: np.ndarray, ba: int,
                 bb: int, active: np.ndarray, sy: np.ndarray, sv: np.ndarray, cnt: np.ndarray,
                 bsy: np.ndarray, bsv: np.ndarray, bcnt: np.ndarray) -> None:
    """Sequential sums of (Y, y) over the active rows of segment s (blocks ba..bb), per
    block and for the segment, in one pass: each sum adds its rows in row order, so it
    has the bits of _masked_sum over the block or the segment."""
    g0 = g1 = g2 = g3 = g4 = g5 = g6 = g7 = g8 = 0.0
    gn = 0
    for b in range(ba, bb):
        a0 = a1 = a2 = a3 = a4 = a5 = a6 = a7 = a8 = 0.0
        an = 0
        for r in range(b0[b], b1[b]):
            if active[r]:
                v0, v1, v2 = cols[0, r], cols[1, r], cols[2, r]
                v3, v4, v5 = cols[3, r], cols[4, r], cols[5, r]
                v6, v7, v8 = cols[6, r], cols[7, r], cols[8, r]
                a0 += v0
                a1 += v1
                a2 += v2
                a3 += v3
                a4 += v4
                a5 += v5
                a6 += v6
                a7 += v7
                a8 += v8
                g0 += v0
                g1 += v1
                g2 += v2
                g3 += v3
                g4 += v4
                g5 += v5
                g6 += v6
                g7 += v7
                g8 += v8
                an += 1
        bsy[0, b], bsy[1, b], bsy[2, b], bsy[3, b], bsy[4, b], bsy[5, b] = a0, a1, a2, a3, a4, a5
        bsv[0, b], bsv[1, b], bsv[2, b] = a6, a7, a8
        bcnt[b] = an
        gn += an
    sy[0, s], sy[1, s], sy[2, s], sy[3, s], sy[4, s], sy[5, s] = g0, g1, g2, g3, g4, g5
    sv[0, s], sv[1, s], sv[2, s] = g6, g7, g8
    cnt[s] = gn


@njit(**_JIT)
def _cand_test(cols: np.ndarray, b: int, b0: np.ndarray, b1: np.ndarray, cand: np.ndarray,
               reuse: bool, bsy: np.ndarray, bsv: np.ndarray, bcnt: np.ndarray,
               op: np.ndarray, ox: np.ndarray, ook: np.ndarray, t: np.ndarray,
               ) -> tuple[float, bool, int]:
    """The block test for block b: its candidate rows fused, against the others' fusion
    (d2, tested, count). reuse: the candidates are the block's active rows, whose sums
    bsy, bsv, bcnt already hold (the same rows in the same order: the same bits)."""
    if reuse:
        n = bcnt[b]
        t0, t1, t2, t3, t4, t5 = bsy[0, b], bsy[1, b], bsy[2, b], bsy[3, b], bsy[4, b], bsy[5, b]
        t6, t7, t8 = bsv[0, b], bsv[1, b], bsv[2, b]
    else:
        n = _masked_sum(cols, b0[b], b1[b], cand, t)
        t0, t1, t2, t3, t4, t5, t6, t7, t8 = t[0], t[1], t[2], t[3], t[4], t[5], t[6], t[7], t[8]
    p0, p1, p2, p3, p4, p5, ok_c = _inv3(t0, t1, t2, t3, t4, t5)
    x0, x1, x2 = _matvec3(p0, p1, p2, p3, p4, p5, t6, t7, t8)
    q, ok = _quad3(p0 + op[0, b], p1 + op[1, b], p2 + op[2, b], p3 + op[3, b],
                   p4 + op[4, b], p5 + op[5, b], x0 - ox[0, b], x1 - ox[1, b],
                   x2 - ox[2, b])
    tested = ok and ok_c and n >= 1 and ook[b]
    return (q if tested else 0.0), tested, n


@njit(**_JIT)
def _verdict(cols: np.ndarray, s: int, b0: np.ndarray, b1: np.ndarray, ba: int, bb: int,
             active: np.ndarray, eligible: np.ndarray, thr: float, sy: np.ndarray,
             sv: np.ndarray, cnt: np.ndarray, bsy: np.ndarray, bsv: np.ndarray,
             bcnt: np.ndarray, op: np.ndarray, ox: np.ndarray, ook: np.ndarray,
             d2: np.ndarray, tested: np.ndarray, passed: np.ndarray, cand: np.ndarray,
             d2b: np.ndarray, tb: np.ndarray, nb: np.ndarray, t: np.ndarray) -> None:
    """robust.verdict for segment s (blocks ba..bb) given the active sums (_active_sums),
    with the next step's block test folded in: cand = eligible & passed, and each block's
    candidates tested against the others (d2b, tb, nb: robust.block_test_reference)."""
    for b in range(ba, bb):
        q0, q1, q2, q3, q4, q5, ok = _inv3(
            sy[0, s] - bsy[0, b], sy[1, s] - bsy[1, b], sy[2, s] - bsy[2, b],
            sy[3, s] - bsy[3, b], sy[4, s] - bsy[4, b], sy[5, s] - bsy[5, b])
        x0, x1, x2 = _matvec3(q0, q1, q2, q3, q4, q5, sv[0, s] - bsv[0, b],
                              sv[1, s] - bsv[1, b], sv[2, s] - bsv[2, b])
        op[0, b], op[1, b], op[2, b], op[3, b], op[4, b], op[5, b] = q0, q1, q2, q3, q4, q5
        ox[0, b], ox[1, b], ox[2, b] = x0, x1, x2
        ook[b] = ok and (cnt[s] - bcnt[b]) >= 1
        if ook[b]:  # the float loop alone (it compiles to vector instructions), flags after
            for r in range(b0[b], b1[b]):
                q, okq = _quad3(cols[9, r] + q0, cols[10, r] + q1, cols[11, r] + q2,
                                cols[12, r] + q3, cols[13, r] + q4, cols[14, r] + q5,
                                cols[15, r] - x0, cols[16, r] - x1, cols[17, r] - x2)
                d2[r] = q
                tested[r] = okq
                passed[r] = (not okq) | (q <= thr)
        else:
            for r in range(b0[b], b1[b]):
                w = 1.0 if active[r] else 0.0
                p0, p1, p2, p3, p4, p5, ok_r = _inv3(
                    bsy[0, b] - cols[0, r] * w, bsy[1, b] - cols[1, r] * w,
                    bsy[2, b] - cols[2, r] * w, bsy[3, b] - cols[3, r] * w,
                    bsy[4, b] - cols[4, r] * w, bsy[5, b] - cols[5, r] * w)
                y0, y1, y2 = _matvec3(p0, p1, p2, p3, p4, p5, bsv[0, b] - cols[6, r] * w,
                                      bsv[1, b] - cols[7, r] * w, bsv[2, b] - cols[8, r] * w)
                q, okq = _quad3(cols[9, r] + p0, cols[10, r] + p1, cols[11, r] + p2,
                                cols[12, r] + p3, cols[13, r] + p4, cols[14, r] + p5,
                                cols[15, r] - y0, cols[16, r] - y1, cols[17, r] - y2)
                okq = okq and ok_r and (bcnt[b] - (1 if active[r] else 0)) >= 1
                if not okq:
                    q = 0.0
                d2[r] = q
                tested[r] = okq
                passed[r] = (not okq) or q <= thr
        n_diff = 0
        for r in range(b0[b], b1[b]):
            c = eligible[r] & passed[r]
            cand[r] = c
            n_diff += c != active[r]
        diff = n_diff > 0
        d2b[b], tb[b], nb[b] = _cand_test(cols, b, b0, b1, cand, not diff, bsy, bsv, bcnt,
                                          op, ox, ook, t)


@njit(**_JIT)
def block_test3(cols: np.ndarray, b0: np.ndarray, b1: np.ndarray,
                cand: np.ndarray, op: np.ndarray, ox: np.ndarray, ook: np.ndarray,
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """robust.block_test for d = 3: d2 (B,), tested (B,), count (B,) (_cand_test of every
    block on its candidates, no sums reused)."""
    nbk = b0.shape[0]
    d2b = np.zeros(nbk)
    tb = np.zeros(nbk, dtype=np.bool_)
    nb = np.zeros(nbk, dtype=np.int64)
    t = np.zeros(9)
    no_sy, no_sv, no_cnt = np.zeros((6, 0)), np.zeros((3, 0)), np.zeros(0, dtype=np.int64)
    for b in range(nbk):
        d2b[b], tb[b], nb[b] = _cand_test(cols, b, b0, b1, cand, False, no_sy, no_sv, no_cnt,
                                          op, ox, ook, t)
    return d2b, tb, nb


@njit(**_JIT)
def finish3(cols: np.ndarray, b0: np.ndarray, b1: np.ndarray, s0: np.ndarray,
            s1: np.ndarray, active: np.ndarray, excluded: np.ndarray, corr: np.ndarray,
            minor_c: np.ndarray, counted: np.ndarray, d2: np.ndarray, tested: np.ndarray,
            op: np.ndarray, ox: np.ndarray, ook: np.ndarray, thr_e: float, thr_b: float,
            bsy: np.ndarray, bsv: np.ndarray, bcnt: np.ndarray, sums_of_active: bool,
            idx: np.ndarray, time_all: np.ndarray, plain: bool = False,
            ) -> tuple:  # type: ignore[type-arg]
    """evaluation.finish_reference and seg_summary for d = 3, one pass per block:
    statuses (m,), counts (B, 6), evidence block test d2 (B,), tested (B,); per segment
    the latest accepted time (the int64 minimum if none), a pending row, every row
    quarantined (S,), and the rows of each status (S, 5). bsy (6, B), bsv (3, B), bcnt
    (B,): the blocks' sums over `active` if sums_of_active (gate3 returns them), reused
    where a block's evidence candidates are its active rows. plain: no row is excluded,
    correlated or minority and every row is counted (the usual key): a shorter loop."""
    m = cols.shape[1]
    nbk = b0.shape[0]
    nseg = s0.shape[0]
    status = np.empty(m, dtype=np.int8)
    cnts = np.zeros((nbk, 6), dtype=np.int64)
    cand = np.zeros(m, dtype=np.bool_)
    d2b = np.zeros(nbk)
    tb = np.zeros(nbk, dtype=np.bool_)
    t = np.zeros(9)
    t_max = np.full(nseg, np.iinfo(np.int64).min, dtype=np.int64)
    pend = np.zeros(nseg, dtype=np.bool_)
    all_q = np.ones(nseg, dtype=np.bool_)
    per = np.zeros((nseg, 5), dtype=np.int64)
    for s in range(nseg):
        for b in range(s0[s], s1[s]):
            n_te = 0
            n_rej = 0
            n_cm = 0
            n_mc = 0
            act_b = False
            any_c = False
            diff = False
            if plain:  # status accepted or rejected, candidates = active rows
                n_acc = 0
                for r in range(b0[b], b1[b]):
                    a = active[r]
                    status[r] = 0 if a else 1
                    cand[r] = a
                    if a:
                        n_acc += 1
                        tm = time_all[idx[r]]
                        if tm > t_max[s]:
                            t_max[s] = tm
                    t_e = tested[r]
                    n_te += t_e
                    n_rej += t_e and (d2[r] > thr_e or not a)
                n_cm = b1[b] - b0[b]
                per[s, 0] += n_acc
                per[s, 1] += n_cm - n_acc
                act_b = n_acc > 0
                any_c = n_cm > 0
                if any_c:
                    all_q[s] = False
            for r in range(b0[b], b1[b] if not plain else b0[b]):
                a, ex, co, mi, cn = active[r], excluded[r], corr[r], minor_c[r], counted[r]
                st = 0 if a else 1
                if mi and not ex and not co:
                    st = 2
                if ex:
                    st = 3
                if co:
                    st = 4
                status[r] = st
                per[s, st] += 1
                if st == 0:
                    tm = time_all[idx[r]]
                    if tm > t_max[s]:
                        t_max[s] = tm
                elif st == 4:
                    pend[s] = True
                if st != 3:
                    all_q[s] = False
                c = cn and (a or (ex and d2[r] <= thr_e)) and not mi
                cand[r] = c
                diff = diff or c != a
                t_e = cn and tested[r] and not mi
                n_te += t_e
                n_rej += t_e and (d2[r] > thr_e or (not ex and not a))
                n_cm += cn and not mi
                n_mc += mi and cn
                act_b = act_b or a
                any_c = any_c or cn
            d2b[b], tb[b], _n = _cand_test(cols, b, b0, b1, cand, sums_of_active and not diff,
                                           bsy, bsv, bcnt, op, ox, ook, t)
            rej = n_te if (tb[b] and d2b[b] > thr_b) else n_rej
            cnts[b, 0] = n_te
            cnts[b, 1] = rej
            cnts[b, 2] = n_cm - rej
            cnts[b, 3] = n_mc
            cnts[b, 4] = 1 if (n_mc > 0 and not act_b) else 0
            cnts[b, 5] = 1 if any_c else 0
    return status, cnts, d2b, tb, t_max, pend, all_q, per


@njit(**_JIT)
def _start(cols: np.ndarray, s: int, r0: np.ndarray, r1: np.ndarray,
           b0: np.ndarray, b1: np.ndarray, ba: int, bb: int, eligible: np.ndarray,
           thr: float, active: np.ndarray, bmed: np.ndarray, bmed_ok: np.ndarray,
           bcent: np.ndarray, bhas: np.ndarray) -> None:
    """robust.robust_start for segment s. A block's centre (the component-wise median of
    its eligible rows' means) is taken from bmed (3, B) where bmed_ok says it is known;
    every block's centre and whether it has one go out in bcent (3, B), bhas (B,)."""
    buf = np.empty(max(1, r1[s] - r0[s]))
    nbl = bb - ba
    bc = np.zeros((3, nbl))
    has = np.zeros(nbl, dtype=np.bool_)
    any_b = False
    for b in range(ba, bb):
        n_el = 0
        for r in range(b0[b], b1[b]):
            n_el += eligible[r]
        if n_el == 0:
            continue
        has[b - ba] = True
        any_b = True
        for c in range(3):
            if bmed_ok[b]:
                bc[c, b - ba] = bmed[c, b]
                continue
            n = 0
            for r in range(b0[b], b1[b]):
                if eligible[r]:
                    buf[n] = cols[15 + c, r]
                    n += 1
            bc[c, b - ba] = _median(buf, n)
    for j in range(nbl):
        bhas[ba + j] = has[j]
        for c in range(3):
            bcent[c, ba + j] = bc[c, j]
    if not any_b:
        return
    sc = np.zeros(3)
    for c in range(3):
        n = 0
        for j in range(nbl):
            if has[j]:
                buf[n] = bc[c, j]
                n += 1
        sc[c] = _median(buf, n)
    c0, c1, c2 = sc[0], sc[1], sc[2]
    got = False
    for r in range(r0[s], r1[s]):
        q, ok = _quad3(cols[9, r], cols[10, r], cols[11, r], cols[12, r], cols[13, r],
                       cols[14, r], cols[15, r] - c0, cols[16, r] - c1, cols[17, r] - c2)
        a = eligible[r] & ok & (q <= thr)
        active[r] = a
        got = got | a
    if got:
        return
    best = -1
    best_d = np.inf
    for j in range(nbl):
        if has[j]:
            e0, e1, e2 = bc[0, j] - sc[0], bc[1, j] - sc[1], bc[2, j] - sc[2]
            dist = (e0 * e0 + e1 * e1) + e2 * e2
            if best < 0 or dist < best_d:
                best, best_d = j, dist
    b = ba + best
    for r in range(b0[b], b1[b]):
        if eligible[r]:
            active[r] = True


@njit(**_JIT)
def gate3(cols: np.ndarray, r0: np.ndarray, r1: np.ndarray, b0: np.ndarray,
          b1: np.ndarray, s0: np.ndarray, s1: np.ndarray, eligible: np.ndarray, thr: float,
          thr_b: float, max_steps: int, bmed: np.ndarray, bmed_ok: np.ndarray,
          ) -> tuple:  # type: ignore[type-arg]
    """robust.gate_reference for d = 3, one segment at a time (segments are independent).

    cols (18, m): the rows' records component-major (packed Y, y, packed P, x; see
    gather3); segment s is rows r0[s]..r1[s] and blocks s0[s]..s1[s]; block b is rows
    b0[b]..b1[b]; bmed (3, B), bmed_ok (B,): block centres already known (see _start).
    Returns active (m,), sums Y (6, S), y (3, S), count (S,), the final verdict (d2,
    tested, passed (m,), others P (6, B), x (3, B), ok (B,)), the steps taken, converged,
    the block centres (3, B) with whether each block has one (B,), and the blocks' sums
    over the final active rows Y (6, B), y (3, B), count (B,).

    Per step: one pass summing the active rows (blocks and segment together), one pass
    testing each row against the others with the block test of the candidates folded in
    (a block whose candidates are its active rows reuses their sums), one pass of flags."""
    m = cols.shape[1]
    nseg = r0.shape[0]
    nbk = b0.shape[0]
    active = np.zeros(m, dtype=np.bool_)
    new = np.zeros(m, dtype=np.bool_)
    sy = np.zeros((6, nseg))
    sv = np.zeros((3, nseg))
    cnt = np.zeros(nseg, dtype=np.int64)
    bsy = np.zeros((6, nbk))
    bsv = np.zeros((3, nbk))
    bcnt = np.zeros(nbk, dtype=np.int64)
    op = np.zeros((6, nbk))
    ox = np.zeros((3, nbk))
    ook = np.zeros(nbk, dtype=np.bool_)
    d2 = np.zeros(m)
    tested = np.zeros(m, dtype=np.bool_)
    passed = np.ones(m, dtype=np.bool_)
    d2b = np.zeros(nbk)
    tb = np.zeros(nbk, dtype=np.bool_)
    nb = np.zeros(nbk, dtype=np.int64)
    cand = np.zeros(m, dtype=np.bool_)
    bcent = np.zeros((3, nbk))
    bhas = np.zeros(nbk, dtype=np.bool_)
    t = np.zeros(9)
    steps = 1 if nseg == 0 else 0
    converged = True
    for s in range(nseg):
        ba, bb = s0[s], s1[s]
        _start(cols, s, r0, r1, b0, b1, ba, bb, eligible, thr, active, bmed, bmed_ok, bcent,
               bhas)
        _active_sums(cols, s, b0, b1, ba, bb, active, sy, sv, cnt, bsy, bsv, bcnt)
        _verdict(cols, s, b0, b1, ba, bb, active, eligible, thr, sy, sv, cnt, bsy, bsv,
                 bcnt, op, ox, ook, d2, tested, passed, cand, d2b, tb, nb, t)
        k = 0
        done = False
        while k < max_steps:
            k += 1
            has = False
            same = True
            for b in range(ba, bb):
                out = tb[b] and d2b[b] > thr_b
                for r in range(b0[b], b1[b]):
                    nr = cand[r] and not out
                    new[r] = nr
                    has = has or nr
                    same = same and nr == active[r]
            if cnt[s] > 0 and not has:  # keep the most consistent active block
                best = -1
                for b in range(ba, bb):
                    if bcnt[b] > 0 and (best < 0 or d2b[b] < d2b[best]):
                        best = b
                for r in range(b0[best], b1[best]):
                    new[r] = new[r] or active[r]
                same = True
                for r in range(r0[s], r1[s]):
                    if new[r] != active[r]:
                        same = False
            if same:
                done = True
                break
            for r in range(r0[s], r1[s]):
                active[r] = new[r]
            _active_sums(cols, s, b0, b1, ba, bb, active, sy, sv, cnt, bsy, bsv, bcnt)
            _verdict(cols, s, b0, b1, ba, bb, active, eligible, thr, sy, sv, cnt, bsy,
                     bsv, bcnt, op, ox, ook, d2, tested, passed, cand, d2b, tb, nb, t)
        steps = max(steps, k)
        converged = converged and done
    return (active, sy, sv, cnt, d2, tested, passed, op, ox, ook, steps, converged, bcent,
            bhas, bsy, bsv, bcnt)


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
    rec, _code = canon3(np.ones((4, 3)), np.tile(np.eye(3), (4, 1, 1)), ok, 1e-9, 1e12)
    cols = gather3(np.arange(4, dtype=np.int64), rec)
    derive3(rec.copy(), 0, 4)
    fuse3(cols[:6], cols[6:9], np.ones(4, dtype=np.int64))
    estimates3(cols[:6], cols[6:9], np.ones(4, dtype=np.int64))
    insert_cols(cols, np.array([0, 2], dtype=np.int64), cols[:, :2].copy(), np.zeros((18, 6)))
    sorted_insert3(np.zeros((3, 8)), 0, np.ascontiguousarray(cols[15:18]))
    one = np.zeros(1, dtype=np.int64)
    four = np.full(1, 4, dtype=np.int64)
    z = np.zeros(4, dtype=np.int64)
    lay = layout(np.arange(4, dtype=np.int64), four, z, ~ok, z, z - 1)
    seg_summary(np.zeros(4, dtype=np.int8), z, z, lay[6], lay[7], 0, 4, 3)
    digests(rec.view(np.uint64), 9, z, ~ok, z.view(np.uint64))
    out = gate3(cols, one, four, one, four, one, one + 1, ok, 14.0, 25.0, 8,
                np.zeros((3, 1)), np.zeros(1, dtype=np.bool_))
    block_test3(cols, one, four, ok, out[7], out[8], out[9])
    finish3(cols, one, four, one, one + 1, ok, ~ok, ~ok, ~ok, ok, out[4], out[5], out[7],
            out[8], out[9], 14.0, 25.0, out[14], out[15], out[16], True, z, z)
