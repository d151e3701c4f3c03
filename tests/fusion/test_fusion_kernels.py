"""The compiled 3-D kernels agree bit for bit with the numpy reference they replace.

The ledger validates landmarks (d = 3) with kernels.canon3 and gates them with
kernels.gate3 / block_test3, every other dimension with the numpy code; beliefs are
compared with == across replicas, so a kernel that rounded differently from its reference
would be a silent fork. These tests hold each kernel to its reference on random inputs
built to reach every branch (liars, clusters, dominating rows, single-source keys, empty
keys, step caps, every invalid input class), and the id index to a dict.
"""

from __future__ import annotations

import numpy as np
import pytest

from droneswarm.fusion import Contribution, FusionConfig, Ledger, symops
from droneswarm.fusion.contribution import OVERFLOW_REASON, _canonicalize, canonicalize_arrays
from droneswarm.fusion.ids import IdIndex
from droneswarm.fusion.robust import Rows, block_test, block_test_reference, gate, gate_reference


def test_canon_kernel_matches_numpy_checks_bits_and_messages() -> None:
    rng = np.random.default_rng(11)
    n = 3000
    a = rng.normal(size=(n, 3, 3))
    mat = a @ a.transpose(0, 2, 1) + 0.05 * np.eye(3)
    vec = rng.normal(size=(n, 3)) * 10
    kind = rng.integers(0, 10, n)
    mat[kind == 1, 0, 0] = np.nan
    vec[kind == 2, 1] = np.inf
    mat[kind == 3, 0, 1] += 0.5
    mat[kind == 4, 1, 1] = -1.0
    mat[kind == 5] = [[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    mat[kind == 6] = np.diag([1e-14, 1.0, 1.0])  # ill-conditioned (confirmed by eig)
    mat[kind == 7] = np.diag([1e-5, 1.0, 1.0])  # suspect by the trace bound, but fine
    is_cov = rng.random(n) < 0.7
    mat[kind == 8] = np.eye(3) * 1e-3  # y = P^-1 x, or x = Y^-1 y, overflows
    vec[kind == 8] = 1e306
    cfg = FusionConfig()

    def describe(i: int) -> tuple[object, object, object]:
        return 1, i, "k"

    with np.errstate(all="ignore"):
        ref = _canonicalize(vec, mat, is_cov, cfg, None, describe)
    got = canonicalize_arrays(vec, mat, is_cov, cfg, describe=describe)
    assert got.rec is not None
    assert np.array_equal(got.ok, ref.ok)
    assert 0 < int(ref.ok.sum()) < n
    assert [(i, str(e)) for i, e in got.bad] == [(i, str(e)) for i, e in ref.bad]
    reasons = {e.reason for _i, e in got.bad}
    assert {"is not symmetric", "is not positive definite",
            OVERFLOW_REASON} <= reasons
    assert any(r.startswith("is ill-conditioned") for r in reasons)
    ok = ref.ok
    assert np.ascontiguousarray(got.yp[:, ok]).tobytes() == ref.yp[:, ok].tobytes()
    assert np.ascontiguousarray(got.yv[:, ok]).tobytes() == ref.yv[:, ok].tobytes()
    # The derived covariance and mean equal what Store.derive computes from (Y, y).
    pp, _pd = symops.inv(ref.yp[:, ok])
    xv = symops.matvec(pp, ref.yv[:, ok])
    assert np.ascontiguousarray(got.rec[ok, 9:15].T).tobytes() == pp.tobytes()
    assert np.ascontiguousarray(got.rec[ok, 15:18].T).tobytes() == xv.tobytes()


def test_single_and_batched_adds_store_the_same_bits() -> None:
    """add() (pure-Python fast path) and add_arrays() (kernel) give equal beliefs."""
    rng = np.random.default_rng(5)
    means = rng.normal(size=(30, 3))
    covs = np.array([np.diag(rng.uniform(0.1, 1.0, 3)) for _ in range(30)])
    covs[:, 0, 1] = covs[:, 1, 0] = 0.05
    one, batch = Ledger(), Ledger()
    for i in range(30):
        one.add(Contribution.from_mean_cov(i % 4, i, 0, "lm", means[i], covs[i]))
    batch.add_arrays(np.arange(30) % 4, np.arange(30), 0, "lm", means, covs)
    assert one.belief("lm") == batch.belief("lm")


def test_id_index_dense_and_sparse_ids_agree_with_a_dict() -> None:
    rng = np.random.default_rng(4)
    index = IdIndex()
    model: dict[int, int] = {}
    loc = 0
    for _batch in range(40):
        code = rng.integers(0, 5, 200)
        seq = np.where(rng.random(200) < 0.9, rng.integers(0, 3000, 200),
                       rng.integers(10**6, 10**12, 200))  # dense, and far beyond it
        ids = (code.astype(np.int64) << 40) | seq
        ids = np.unique(ids)
        got = index.lookup(ids)
        assert got.tolist() == [model.get(int(i), -1) for i in ids.tolist()]
        new = ids[got < 0]
        locs = np.arange(loc, loc + new.size)
        loc += new.size
        index.add(new, locs)
        model.update(zip(new.tolist(), locs.tolist(), strict=True))
        assert len(index) == len(model)
    some = list(model)[::7]
    for i in some:
        index.set(i, 10**7 + i % 3)
        model[i] = 10**7 + i % 3
    ids, locs = index.items()
    assert ids.tolist() == sorted(model)
    assert locs.tolist() == [model[i] for i in sorted(model)]
    with pytest.raises(KeyError):
        index.set((9 << 40) | 1, 0)


def _segmented_rows(rng: np.random.Generator) -> tuple[Rows, np.ndarray]:
    """Random keys of random sizes and sources, with liars, clusters and rows that hold
    nearly all the information of their key; rows scattered in a larger record array."""
    nseg = int(rng.integers(1, 8))
    seg_l: list[int] = []
    src_l: list[int] = []
    for s in range(nseg):
        n = int(rng.integers(0, 30))
        seg_l += [s] * n
        src_l += np.sort(rng.integers(0, 5, n)).tolist()
    seg, src = np.array(seg_l, dtype=np.int64), np.array(src_l, dtype=np.int64)
    m = seg.size
    new = np.r_[True, (seg[1:] != seg[:-1]) | (src[1:] != src[:-1])] if m else np.ones(0, bool)
    blk = np.cumsum(new) - 1
    truth = rng.uniform(-5, 5, (nseg, 3))
    a = rng.normal(size=(m, 3, 3)) * rng.uniform(0.05, 1, (m, 1, 1))
    cov = a @ a.transpose(0, 2, 1) + np.eye(3) * rng.uniform(1e-3, 0.5, (m, 1, 1))
    cov[rng.random(m) < 0.03] *= 1e-7
    x = truth[seg] + rng.normal(size=(m, 3)) * 0.5
    liar = rng.random(m) < rng.uniform(0, 0.6)
    x[liar] += rng.normal(size=(int(liar.sum()), 3)) * rng.uniform(0, 20)
    yp, _ok = symops.inv(symops.pack(cov))
    yv = symops.matvec(yp, x.T)
    pp, _ok = symops.inv(yp)
    rec = np.zeros((m + 5, 18))
    at = rng.permutation(m + 5)[:m].astype(np.int64)
    rec[at] = np.concatenate([yp, yv, pp, symops.matvec(pp, yv)]).T
    return Rows(seg, nseg, blk, seg[np.flatnonzero(new)], at, rec, 6, 3), rng.random(m) < 0.9


@pytest.mark.parametrize("seed", range(4))
def test_gate_kernel_is_bit_identical_to_numpy_reference(seed: int) -> None:
    rng = np.random.default_rng(seed)
    cases = 0
    for _trial in range(50):
        rows, eligible = _segmented_rows(rng)
        if rows.m == 0:
            continue
        steps = int(rng.integers(1, 9))
        got = gate(rows, eligible, 3, 0.9999, steps, 0.99999)
        want = gate_reference(rows, eligible, 3, 0.9999, steps, 0.99999)
        assert np.array_equal(got.active, want.active)
        assert (got.steps, got.converged) == (want.steps, want.converged)
        for g, w in zip(got.sums, want.sums, strict=True):
            assert g.dtype == w.dtype and g.tobytes() == w.tobytes()
        for name in ("d2", "tested", "passed", "others_p", "others_x", "others_ok"):
            g, w = getattr(got.verdict, name), getattr(want.verdict, name)
            assert g.dtype == w.dtype and g.tobytes() == w.tobytes(), name
        cand = eligible & got.verdict.passed
        for g, w in zip(block_test(rows, cand, got.verdict),
                        block_test_reference(rows, cand, want.verdict), strict=True):
            assert g.tobytes() == w.astype(g.dtype).tobytes()
        cases += 1
    assert cases > 35


def test_gate_kernel_rejects_the_liar_and_keeps_the_rest() -> None:
    """Not only equal to the reference: the answer is the right one."""
    rng = np.random.default_rng(3)
    m = 40
    cov = np.tile(np.diag([0.2, 0.3, 0.1]), (m, 1, 1))
    x = rng.normal(size=(m, 3)) * np.sqrt([0.2, 0.3, 0.1])
    src = np.sort(rng.integers(0, 5, m))
    x[src == 4, 0] += 10.0
    yp, _ok = symops.inv(symops.pack(cov))
    yv = symops.matvec(yp, x.T)
    pp, _ok = symops.inv(yp)
    rec = np.ascontiguousarray(np.concatenate([yp, yv, pp, symops.matvec(pp, yv)]).T)
    new = np.r_[True, src[1:] != src[:-1]]
    rows = Rows(np.zeros(m, dtype=np.int64), 1, np.cumsum(new) - 1, np.zeros(int(new.sum()),
                dtype=np.int64), np.arange(m), rec, 6, 3)
    res = gate(rows, np.ones(m, dtype=bool), 3, 0.9999, 8, 0.99999)
    assert not res.active[src == 4].any() and res.active[src < 4].sum() >= (src < 4).sum() - 1
    assert res.converged and res.steps <= 3


@pytest.mark.parametrize("seed", range(3))
def test_finish_kernel_is_bit_identical_to_numpy_reference(seed: int) -> None:
    """Statuses, evidence counts and the evidence block test of kernels.finish3 equal
    evaluation.finish_reference, with quarantined, correlated and minority rows."""
    from droneswarm.fusion.evaluation import finish_reference
    from droneswarm.fusion.kernels import finish3, seg_summary

    rng = np.random.default_rng(100 + seed)
    for _trial in range(40):
        rows, eligible = _segmented_rows(rng)
        if rows.m == 0:
            continue
        m = rows.m
        plain = _trial % 4 == 0  # nothing excluded, correlated or minority; all counted
        mixed = not plain
        excluded = (rng.random(rows.nblk) < 0.2)[rows.blk] & mixed
        corr = (rng.random(m) < 0.05) & mixed
        res = gate(rows, eligible & ~excluded & ~corr, 3, 0.9999, 8, 0.99999)
        minor_c = ~res.active & (rng.random(m) < 0.3) & mixed
        counted = (rng.random(m) < 0.9) | plain
        assert excluded.dtype == corr.dtype == minor_c.dtype == counted.dtype == bool
        r0, r1, b0, b1, s0, s1 = rows.bounds()
        v = res.verdict
        want = finish_reference(rows, res.active, excluded, corr, minor_c, counted, v, 13.9,
                                25.9)
        time_all = rng.integers(0, 10**6, rows.rec.shape[0])
        bs = res.block_sums
        assert bs is not None
        none = (np.zeros((6, 0)), np.zeros((3, 0)), np.zeros(0, dtype=np.int64))
        # with the gate's block sums reused where they apply, and with every sum taken
        for sums, reuse, short in ((bs, True, plain), (none, False, plain), (bs, True, False)):
            got = finish3(rows.cols, b0, b1, s0, s1, res.active, excluded, corr, minor_c,
                          counted, v.d2, v.tested, v.others_p, v.others_x, v.others_ok, 13.9,
                          25.9, sums[0], sums[1], sums[2], reuse, rows.idx, time_all, short)
            for g, w in zip(got[:4], want, strict=True):
                assert g.dtype == w.dtype and g.tobytes() == w.tobytes()
            summary = seg_summary(want[0], rows.idx, time_all, r0, r1, 0, 4, 3)
            for g, w in zip(got[4:7], summary, strict=True):
                assert g.dtype == w.dtype and g.tobytes() == w.tobytes()
            for sg in range(rows.nseg):
                in_s = want[0][r0[sg]: r1[sg]]
                assert got[7][sg].tolist() == np.bincount(in_s, minlength=5).tolist()


@pytest.mark.parametrize("seed", range(3))
def test_gate_given_kept_centres_equals_gate_that_takes_every_median(seed: int) -> None:
    """Block centres handed back (evaluation keeps those of long blocks) change nothing,
    and the centres the kernel reports are the medians of the eligible rows' means."""
    rng = np.random.default_rng(200 + seed)
    for _trial in range(40):
        rows, eligible = _segmented_rows(rng)
        if rows.m == 0:
            continue
        full = gate(rows, eligible, 3, 0.9999, 8, 0.99999)
        assert full.centres is not None
        vals, has = full.centres
        for b in np.flatnonzero(has).tolist():
            sel = np.flatnonzero(eligible & (rows.blk == b))
            v = np.sort(rows.xv[:, sel], axis=1)
            n = sel.size
            want = v[:, (n - 1) // 2] * 0.5 + v[:, n // 2] * 0.5
            assert vals[:, b].tobytes() == want.tobytes()
        known = has & (rng.random(rows.nblk) < 0.6)
        part = gate(rows, eligible, 3, 0.9999, 8, 0.99999, (vals * known, known))
        assert part.active.tobytes() == full.active.tobytes()
        for g, w in zip(part.sums, full.sums, strict=True):
            assert g.tobytes() == w.tobytes()
        assert part.verdict.d2.tobytes() == full.verdict.d2.tobytes()


def test_median_selection_matches_sorting_on_hard_orders() -> None:
    from numba import njit

    from droneswarm.fusion import kernels

    @njit(cache=False)
    def med(v: np.ndarray) -> float:
        b = v.copy()
        return kernels._median(b, b.shape[0])

    rng = np.random.default_rng(8)
    n_sorted = 0
    for trial in range(2000):
        n = int(rng.integers(1, 400))
        kind = trial % 5
        v = (rng.normal(size=n) if kind == 0 else
             rng.integers(0, 3, n).astype(float) if kind == 1 else  # many ties
             np.sort(rng.normal(size=n)) if kind == 2 else
             np.sort(rng.normal(size=n))[::-1].copy() if kind == 3 else
             np.tile([1.0, -1.0], n)[:n] * np.arange(n))  # alternating, growing
        s = np.sort(v)
        n_sorted += kind == 2
        assert med(v) == s[(n - 1) // 2] * 0.5 + s[n // 2] * 0.5, (trial, kind, n)
    assert n_sorted == 400


def test_small_kernels_equal_their_numpy_twins() -> None:
    """digests, fuse3, estimates3, derive3, layout and insert_cols against the numpy they
    replace."""
    from droneswarm.fusion import kernels
    from droneswarm.fusion.robust import fused
    from droneswarm.fusion.store import Store

    rng = np.random.default_rng(12)
    for d in (2, 3, 4):
        st = Store(d)
        rec = rng.normal(size=(500, st.width)) * 1e3
        t = rng.integers(-(2**62), 2**62, 500)
        corr = rng.random(500) < 0.3
        kd = rng.integers(0, 2**62, 500).astype(np.uint64) * np.uint64(3)
        assert st.digests(rec, t, corr, kd).tobytes() == st.digests_reference(
            rec, t, corr, kd).tobytes()
    a = rng.normal(size=(400, 3, 3))
    y = symops.pack(a @ a.transpose(0, 2, 1) + 0.1 * np.eye(3))
    y[:, :5] = [[1.0], [2.0], [0.0], [1.0], [0.0], [1.0]]  # not positive definite
    yv = rng.normal(size=(3, 400))
    cnt = rng.integers(0, 3, 400)
    for g, w in zip(kernels.fuse3(y, yv, cnt), fused((y, yv, cnt)), strict=True):
        assert g.dtype == w.dtype and g.tobytes() == w.tobytes()
    y_big, yv_big = y.copy(), yv.copy()
    y_big[:, 7:9] = np.where(np.abs(y_big[:, 7:9]) > 1.0, np.inf, 1e308)  # overflowed sums
    yv_big[1, 9] = np.inf
    with np.errstate(over="ignore", invalid="ignore"):
        p_w, x_w, ok_w = fused((y_big, yv_big, cnt))
        fin_w = (np.isfinite(p_w).all(axis=0) & np.isfinite(x_w).all(axis=0)
                 & np.isfinite(y_big).all(axis=0) & np.isfinite(yv_big).all(axis=0))
    est = kernels.estimates3(y_big, yv_big, cnt)
    assert not fin_w[7:10].any() and fin_w[10:].all()
    for g, w in zip(est, (p_w, x_w, ok_w, fin_w, symops.unpack(p_w), symops.unpack(y_big)),
                    strict=True):
        assert g.dtype == w.dtype and g.tobytes() == w.tobytes()
    rec = np.zeros((400, 18))
    rec[:, :6], rec[:, 6:9] = y.T, yv.T
    kernels.derive3(rec, 0, 400)
    pp, _ok = symops.inv(y)
    assert rec[:, 9:15].T.tobytes() == np.ascontiguousarray(pp).tobytes()
    assert rec[:, 15:].T.tobytes() == np.ascontiguousarray(symops.matvec(pp, yv)).tobytes()
    for _trial in range(30):
        rows, _el = _segmented_rows(rng)
        sizes = np.bincount(rows.seg, minlength=rows.nseg)
        src_all = rng.integers(0, 5, rows.rec.shape[0])
        src_all[rows.idx] = np.r_[0, np.cumsum(np.diff(rows.blk) != 0)][: rows.m] % 5 if (
            rows.m) else src_all[rows.idx]
        corr_all = rng.random(rows.rec.shape[0]) < 0.2
        seq_all = rng.integers(0, 10, rows.rec.shape[0])
        cleared = rng.integers(-1, 10, 5)
        out = kernels.layout(rows.idx, sizes, src_all, corr_all, seq_all, cleared)
        src, corr, counted, seg = out[0], out[1], out[2], out[3]
        assert src.tolist() == src_all[rows.idx].tolist()
        assert corr.tolist() == corr_all[rows.idx].tolist()
        assert counted.tolist() == (~corr & (seq_all[rows.idx] > cleared[src])).tolist()
        assert seg.tolist() == rows.seg.tolist()
        s, b = np.arange(rows.nseg), np.arange(int(out[4].max()) + 1 if rows.m else 0)
        blk = out[4]
        want = (np.searchsorted(seg, s), np.searchsorted(seg, s, side="right"),
                np.searchsorted(blk, b), np.searchsorted(blk, b, side="right"),
                np.searchsorted(seg[out[5]], s), np.searchsorted(seg[out[5]], s, side="right"))
        for g, w in zip(out[6:], want, strict=True):
            assert g.tolist() == w.tolist()
        m = int(rng.integers(0, 40))
        cols = rng.normal(size=(18, m))
        at = np.sort(rng.integers(0, m + 1, int(rng.integers(1, 5))))
        new = rng.normal(size=(18, at.size))
        got = np.empty((18, m + at.size))
        kernels.insert_cols(cols, at, new, got)
        assert got.tobytes() == np.insert(cols, at, new, axis=1).tobytes()
