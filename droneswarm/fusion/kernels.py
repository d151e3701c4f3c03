"""Compiled (numba) loops for the 3-D case (landmark positions), the ledger's hot path.

The numpy code in gating.py and symops.py is the reference: these kernels perform the same
floating-point operations in the same order (closed-form 3x3 inverse, LDL^T quadratic
form, sequential sums in canonical order), so their results are bit-identical to it, and
tests hold them to that. What they save is the interpreter and the temporaries: the gate
runs key by key with each key's rows in cache, instead of a dozen full-width numpy passes
per round. Compiled on first use and cached next to the module (cache=True).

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
def _quad_inv3(a00: float, a01: float, a02: float, a11: float, a12: float, a22: float,
               v0: float, v1: float, v2: float) -> tuple[float, bool]:
    """symops._quad_inv3 for one matrix: (v^T A^-1 v or 0.0, ok)."""
    l10 = a01 / a00
    l20 = a02 / a00
    d1 = a11 - l10 * a01
    e12 = a12 - l20 * a01
    l21 = e12 / d1
    d2 = a22 - l20 * a02 - l21 * e12
    z1 = v1 - l10 * v0
    z2 = v2 - l20 * v0 - l21 * z1
    ok = (a00 > 0) and (d1 > 1e-10 * a11) and (d2 > 1e-10 * a22)
    if not ok:
        return 0.0, False
    return v0 * v0 / a00 + z1 * z1 / d1 + z2 * z2 / d2, True


@njit(**_JIT)
def _matvec3(p0: float, p1: float, p2: float, p3: float, p4: float, p5: float,
             v0: float, v1: float, v2: float) -> tuple[float, float, float]:
    """symops.matvec for one packed matrix (Python's sum starts from 0)."""
    return (0.0 + p0 * v0 + p1 * v1 + p2 * v2,
            0.0 + p1 * v0 + p3 * v1 + p4 * v2,
            0.0 + p2 * v0 + p4 * v1 + p5 * v2)


@njit(**_JIT)
def _segment_sum(idx: np.ndarray, a: int, b: int, active: np.ndarray, rec: np.ndarray,
                 sy: np.ndarray, sv: np.ndarray, cnt: np.ndarray,
                 s: int) -> None:
    """Sequential sums of the active rows a..b (positions into idx) into column s."""
    t0 = t1 = t2 = t3 = t4 = t5 = 0.0
    u0 = u1 = u2 = 0.0
    n = 0
    for r in range(a, b):
        if active[r]:
            i = idx[r]
            t0 += rec[i, 0]
            t1 += rec[i, 1]
            t2 += rec[i, 2]
            t3 += rec[i, 3]
            t4 += rec[i, 4]
            t5 += rec[i, 5]
            u0 += rec[i, 6]
            u1 += rec[i, 7]
            u2 += rec[i, 8]
            n += 1
    sy[0, s], sy[1, s], sy[2, s], sy[3, s], sy[4, s], sy[5, s] = t0, t1, t2, t3, t4, t5
    sv[0, s], sv[1, s], sv[2, s] = u0, u1, u2
    cnt[s] = n


@njit(**_JIT)
def _distances(idx: np.ndarray, a: int, b: int, active: np.ndarray, rec: np.ndarray,
               sy: np.ndarray, sv: np.ndarray, cnt: np.ndarray, s: int, dd: np.ndarray,
               eligible: np.ndarray, readmitted: np.ndarray, thr: float, max_rounds: int,
               ) -> tuple[int, int, bool, bool]:
    """gating.distances for the rows a..b of segment s, into dd[a:b], and what the gate
    step needs from them: (active rows over thr, the last of the largest among active
    rows if it is over thr else -1, any rejected row to re-admit, any re-admission
    refused by max_rounds)."""
    q0, q1, q2, q3, q4, q5, ok_t = _inv3(sy[0, s], sy[1, s], sy[2, s], sy[3, s], sy[4, s],
                                          sy[5, s])
    x0, x1, x2 = _matvec3(q0, q1, q2, q3, q4, q5, sv[0, s], sv[1, s], sv[2, s])
    n = cnt[s]
    n_exceed = 0
    worst = -1
    segmax = -np.inf
    any_back = False
    capped = False
    for r in range(a, b):
        i = idx[r]
        act = active[r]
        usable = ok_t and (n - (1 if act else 0)) >= 1
        d2 = 0.0
        if usable:
            sign = -1.0 if act else 1.0
            d2, ok = _quad_inv3(rec[i, 9] + sign * q0, rec[i, 10] + sign * q1,
                                rec[i, 11] + sign * q2, rec[i, 12] + sign * q3,
                                rec[i, 13] + sign * q4, rec[i, 14] + sign * q5,
                                rec[i, 15] - x0, rec[i, 16] - x1, rec[i, 17] - x2)
            if not ok and act:
                # P_i - P_T lost its precision: the direct form with the others' information.
                o0, o1, o2, o3, o4, o5, ok_o = _inv3(
                    sy[0, s] - rec[i, 0], sy[1, s] - rec[i, 1], sy[2, s] - rec[i, 2],
                    sy[3, s] - rec[i, 3], sy[4, s] - rec[i, 4], sy[5, s] - rec[i, 5])
                w0, w1, w2 = _matvec3(o0, o1, o2, o3, o4, o5, sv[0, s] - rec[i, 6],
                                      sv[1, s] - rec[i, 7], sv[2, s] - rec[i, 8])
                d2s, ok_s = _quad_inv3(rec[i, 9] + o0, rec[i, 10] + o1, rec[i, 11] + o2,
                                       rec[i, 12] + o3, rec[i, 13] + o4, rec[i, 14] + o5,
                                       rec[i, 15] - w0, rec[i, 16] - w1, rec[i, 17] - w2)
                ok = ok_o and ok_s
                d2 = d2s if ok else 0.0
            if not ok:
                d2 = 0.0
        dd[r] = d2
        if act:
            if d2 >= segmax:  # the last of equal maxima (the larger id)
                segmax = d2
                worst = r if d2 > thr else -1
            if d2 > thr:
                n_exceed += 1
        elif eligible[r] and d2 <= thr and n > 0:
            if readmitted[r] >= max_rounds:
                capped = True
            else:
                any_back = True
    return n_exceed, worst, any_back, capped


@njit(**_JIT)
def gate3(idx: np.ndarray, starts: np.ndarray, ends: np.ndarray, rec: np.ndarray,
          eligible: np.ndarray,
          active: np.ndarray, skip: np.ndarray, thr: float, batch_min: int,
          max_rounds: int, prior_sy: np.ndarray, prior_sv: np.ndarray,
          prior_cnt: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """gating.gate for d = 3, one segment at a time.

    idx (m,): positions of the rows (canonical order) in rec (N, 18), whose columns are
    packed Y (6), y (3), packed P (6), x (3); segment s is rows starts[s]..ends[s]. eligible (m,);
    active (m,): the start set, updated in place; skip (S,): converged segments, whose
    sums are taken from prior_sy (6, S), prior_sv (3, S), prior_cnt (S,) when those have
    S columns (the caller vouches they are the sums of the start set). Returns
    sums Y (6, S), y (3, S), count (S,) of the active rows, and converged (S,).
    """
    nseg = starts.shape[0]
    m = idx.shape[0]
    sy = np.zeros((6, nseg))
    sv = np.zeros((3, nseg))
    cnt = np.zeros(nseg, dtype=np.int64)
    converged = np.ones(nseg, dtype=np.bool_)
    dd = np.zeros(m)
    readmitted = np.zeros(m, dtype=np.int64)
    for s in range(nseg):
        a, b = starts[s], ends[s]
        if b <= a:
            continue
        if skip[s] and prior_cnt.shape[0] == nseg:
            for c in range(6):
                sy[c, s] = prior_sy[c, s]
            for c in range(3):
                sv[c, s] = prior_sv[c, s]
            cnt[s] = prior_cnt[s]
            continue
        _segment_sum(idx, a, b, active, rec, sy, sv, cnt, s)
        if skip[s]:
            continue
        while True:
            n_exceed, worst, any_back, capped = _distances(
                idx, a, b, active, rec, sy, sv, cnt, s, dd, eligible, readmitted, thr,
                max_rounds)
            if capped:
                converged[s] = False
            if n_exceed == 0 and not any_back:
                break
            n_act = cnt[s]
            batch = n_exceed <= (n_act - 1) / 2 and n_act >= batch_min
            settle = n_exceed == 0 or batch
            changed = False
            for r in range(a, b):
                if active[r]:
                    if (dd[r] > thr and batch) or r == worst:
                        active[r] = False
                        changed = True
                elif (settle and eligible[r] and dd[r] <= thr and n_act > 0
                      and readmitted[r] < max_rounds):
                    active[r] = True
                    readmitted[r] += 1
                    changed = True
            if not changed:
                break
            _segment_sum(idx, a, b, active, rec, sy, sv, cnt, s)
    return sy, sv, cnt, converged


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


@njit(**_JIT)
def distinct_sources(seg: np.ndarray, src: np.ndarray, mask: np.ndarray,
                     nseg: int) -> np.ndarray:
    """gating.distinct_sources: (S,) distinct sources among masked rows per segment, for
    rows sorted by (seg, src)."""
    out = np.zeros(nseg, dtype=np.int64)
    last_seg = -1
    last_src = -1
    for r in range(seg.shape[0]):
        if mask[r]:
            s, c = seg[r], src[r]
            if s != last_seg or c != last_src:
                out[s] += 1
                last_seg, last_src = s, c
    return out


@njit(**_JIT)
def segment_stats(seg: np.ndarray, status: np.ndarray, idx: np.ndarray, time_us: np.ndarray,
                  nseg: int, accepted: int) -> tuple[np.ndarray, np.ndarray]:
    """Per segment: counts (S, 5) of each status code, and the latest time_us of an
    accepted row (int64 min where none). time_us is the store's (N,), rows at idx."""
    counts = np.zeros((nseg, 5), dtype=np.int64)
    t_max = np.full(nseg, np.iinfo(np.int64).min, dtype=np.int64)
    for r in range(seg.shape[0]):
        s = seg[r]
        counts[s, status[r]] += 1
        if status[r] == accepted:
            t = time_us[idx[r]]
            if t > t_max[s]:
                t_max[s] = t
    return counts, t_max


@njit(**_JIT)
def rejection_scan(src: np.ndarray, seq: np.ndarray, live: np.ndarray, status0: np.ndarray,
                   cleared: np.ndarray, n_src: int, accepted: int, rejected: int,
                   min_count: int, rate: float) -> tuple[np.ndarray, ...]:
    """trust.quarantine's prefix test in store order, for sources whose seqs arrived in
    increasing order (then store order is seq order).

    Counts, per source, the gated (accepted or rejected) rows with seq > cleared[source],
    and finds the first prefix with >= min_count rejections at a share >= rate. Returns
    per source: in_order (bool), crossed (bool), the prefix length k and rejections at
    the crossing, the seq there, total gated and total rejected.
    """
    in_order = np.ones(n_src, dtype=np.bool_)
    crossed = np.zeros(n_src, dtype=np.bool_)
    last = np.full(n_src, -1, dtype=np.int64)
    t = np.zeros(n_src, dtype=np.int64)
    rej = np.zeros(n_src, dtype=np.int64)
    at_t = np.zeros(n_src, dtype=np.int64)
    at_r = np.zeros(n_src, dtype=np.int64)
    at_seq = np.zeros(n_src, dtype=np.int64)
    for r in range(src.shape[0]):
        st = status0[r]
        if not live[r] or (st != accepted and st != rejected):
            continue
        c = src[r]
        q = seq[r]
        if q <= cleared[c]:
            continue
        if q < last[c]:
            in_order[c] = False
        last[c] = q
        t[c] += 1
        if st == rejected:
            rej[c] += 1
        if not crossed[c] and rej[c] >= min_count and rej[c] >= rate * t[c]:
            crossed[c] = True
            at_t[c], at_r[c], at_seq[c] = t[c], rej[c], q
    return in_order, crossed, at_t, at_r, at_seq, t, rej


@njit(**_JIT)
def canonical_rows(live: np.ndarray, keyc: np.ndarray, src: np.ndarray, seq: np.ndarray,
                   rank: np.ndarray, want: np.ndarray) -> tuple[np.ndarray, ...]:
    """The live rows of the wanted keys, ordered by (key code, source rank), by arrival.

    live, keyc, src, seq: the store's (n,) columns; rank (n_src,): each source code's
    canonical rank; want (n_keys,) bool. Two stable counting sorts (by rank, then key)
    leave each (key, source) run in arrival order, which is seq order when the source
    sent in order. Returns idx (m,), seg (m,), per segment its key code, start and end
    (S,), and the (start, end) positions (R, 2) of the runs that are not in seq order:
    the caller sorts those (see canonical_order).
    """
    n = live.shape[0]
    n_ranks = rank.shape[0]
    n_keys = want.shape[0]
    by_rank = np.zeros(n_ranks + 1, dtype=np.int64)
    m = 0
    for i in range(n):
        if live[i] and want[keyc[i]]:
            m += 1
            by_rank[rank[src[i]] + 1] += 1
    for r in range(n_ranks):
        by_rank[r + 1] += by_rank[r]
    tmp = np.empty(m, dtype=np.int64)
    for i in range(n):
        if live[i] and want[keyc[i]]:
            r = rank[src[i]]
            tmp[by_rank[r]] = i
            by_rank[r] += 1
    by_key = np.zeros(n_keys + 1, dtype=np.int64)
    for j in range(m):
        by_key[keyc[tmp[j]] + 1] += 1
    for k in range(n_keys):
        by_key[k + 1] += by_key[k]
    idx = np.empty(m, dtype=np.int64)
    for j in range(m):
        i = tmp[j]
        k = keyc[i]
        idx[by_key[k]] = i
        by_key[k] += 1
    seg = np.empty(m, dtype=np.int64)
    seg_codes = np.empty(m, dtype=np.int64)
    starts = np.empty(m, dtype=np.int64)
    ends = np.empty(m, dtype=np.int64)
    runs = np.empty((m, 2), dtype=np.int64)
    n_runs = 0
    s = -1
    run_start = 0
    run_unsorted = False
    for j in range(m):
        i = idx[j]
        k = keyc[i]
        new_key = j == 0 or keyc[idx[j - 1]] != k
        if new_key or src[idx[j - 1]] != src[i]:  # a new (key, source) run
            if run_unsorted:
                runs[n_runs, 0], runs[n_runs, 1] = run_start, j
                n_runs += 1
            run_start, run_unsorted = j, False
        elif seq[i] < seq[idx[j - 1]]:
            run_unsorted = True
        if new_key:
            s += 1
            seg_codes[s] = k
            starts[s] = j
            if s > 0:
                ends[s - 1] = j
        seg[j] = s
    if run_unsorted:
        runs[n_runs, 0], runs[n_runs, 1] = run_start, m
        n_runs += 1
    if s >= 0:
        ends[s] = m
    return idx, seg, seg_codes[: s + 1], starts[: s + 1], ends[: s + 1], runs[:n_runs]


def canonical_order(live: np.ndarray, keyc: np.ndarray, src: np.ndarray, seq: np.ndarray,
                    rank: np.ndarray, want: np.ndarray) -> tuple[np.ndarray, ...]:
    """canonical_rows with its unsorted runs sorted by seq: (key, source rank, seq) order,
    the same total order as numpy.lexsort ((key, rank, seq) is unique among live rows).
    Returns idx (m,), seg (m,), and per segment its key code, start and end (S,)."""
    idx, seg, seg_codes, starts, ends, runs = canonical_rows(live, keyc, src, seq, rank, want)
    for a, b in runs.tolist():
        run = idx[a:b]
        idx[a:b] = run[np.argsort(seq[run], kind="stable")]
    return idx, seg, seg_codes, starts, ends


def warm() -> None:
    """Compile every kernel now (about 5 s the first time, then loaded from the cache
    next to this module): `make` runs it at install so no flight pays it mid-air."""
    i64 = np.zeros(4, dtype=np.int64)
    ok = np.ones(4, dtype=np.bool_)
    canon3(np.ones((4, 3)), np.tile(np.eye(3), (4, 1, 1)), ok, 1e-9, 1e12)
    gate3(np.arange(4), np.zeros(1, dtype=np.int64), np.full(1, 4, dtype=np.int64),
          np.ones((4, 18)), ok, ok.copy(), np.zeros(1, dtype=np.bool_), 14.0, 8, 4,
          np.zeros((6, 0)), np.zeros((3, 0)), np.zeros(0, dtype=np.int64))
    canonical_order(ok, i64, i64, i64, np.zeros(1, dtype=np.int64), np.ones(1, dtype=np.bool_))
    segment_stats(i64, np.zeros(4, dtype=np.int8), i64, i64, 1, 0)
    distinct_sources(i64, i64, ok, 1)
    rejection_scan(i64, i64, ok, np.zeros(4, dtype=np.int8), np.full(1, -1, dtype=np.int64),
                   1, 0, 1, 5, 0.3)
