"""The compiled 3-D kernels agree bit for bit with the numpy reference they replace.

The ledger runs kernels.gate3 and kernels.canon3 for landmarks (d = 3) and the numpy code
for every other dimension; beliefs are compared with == across replicas, so a kernel that
rounded differently from its reference would be a silent fork. These tests hold each
kernel to its reference on random inputs built to reach every branch: liars, conflicts,
a dominating row (the gate's direct-form fallback), re-admission caps, every invalid input
class, out-of-order seqs, sparse ids.
"""

from __future__ import annotations

import numpy as np
import pytest

from droneswarm.fusion import Contribution, FusionConfig, Ledger, kernels, symops
from droneswarm.fusion.contribution import OVERFLOW_REASON, _canonicalize, canonicalize_arrays
from droneswarm.fusion.gating import Rows, distinct_sources, gate, gate_reference
from droneswarm.fusion.ids import IdIndex
from droneswarm.fusion.store import Store
from droneswarm.fusion.trust import quarantine_in_order, quarantine_sorted


def _segmented_rows(rng: np.random.Generator) -> tuple[Rows, np.ndarray]:
    """Random keys (segments) of random sizes with liars, clusters and dominating rows."""
    nseg = int(rng.integers(1, 25))
    sizes = rng.integers(0, 40, nseg)
    seg = np.repeat(np.arange(nseg), sizes)
    m = seg.size
    truth = rng.uniform(-5, 5, (nseg, 3))
    a = rng.normal(size=(m, 3, 3)) * rng.uniform(0.05, 1, (m, 1, 1))
    cov = a @ a.transpose(0, 2, 1) + np.eye(3) * rng.uniform(1e-3, 0.5, (m, 1, 1))
    tiny = rng.random(m) < 0.03  # a row holding nearly all the information of its key
    cov[tiny] *= 1e-7
    x = truth[seg] + np.einsum("nij,nj->ni", np.linalg.cholesky(cov), rng.normal(size=(m, 3)))
    liar = rng.random(m) < rng.uniform(0, 0.6)
    x[liar] += rng.normal(size=(int(liar.sum()), 3)) * rng.uniform(0, 20)
    yp, _ok = symops.inv(symops.pack(cov))
    yv = symops.matvec(yp, x.T)
    pp, _ok = symops.inv(yp)
    xv = symops.matvec(pp, yv)
    src = np.sort(rng.integers(0, 6, m))  # sorted within each segment below
    src = np.concatenate([np.sort(src[seg == s]) for s in range(nseg)]) if m else src
    return Rows.of(seg, nseg, src, yp, yv, pp, xv), rng.random(m) < 0.95


@pytest.mark.parametrize("seed", range(6))
def test_gate_kernel_is_bit_identical_to_numpy_reference(seed: int) -> None:
    rng = np.random.default_rng(seed)
    cases = 0
    for trial in range(60):
        rows, eligible = _segmented_rows(rng)
        if rows.m == 0:
            continue
        start = rng.random(rows.m) < 0.9 if trial % 2 else None
        skip = rng.random(rows.nseg) < 0.2 if trial % 3 == 0 else None
        cfg = FusionConfig(gate_max_rounds=int(rng.integers(1, 5)))
        act_k, sums_k, conv_k = gate(rows, eligible, 3, cfg, start, skip)
        act_r, sums_r, conv_r = gate_reference(rows, eligible, 3, cfg, start, skip)
        assert np.array_equal(act_k, act_r)
        assert np.array_equal(conv_k, conv_r)
        for got, want in zip(sums_k, sums_r, strict=True):
            assert got.dtype == want.dtype and got.tobytes() == want.tobytes()
        cases += 1
    assert cases > 40


def test_gate_kernel_rejects_the_liar() -> None:
    """Not only equal to the reference: the kernel's answer is the right one."""
    rng = np.random.default_rng(3)
    m = 40
    cov = np.tile(np.diag([0.2, 0.3, 0.1]), (m, 1, 1))
    x = rng.normal(size=(m, 3)) * np.sqrt([0.2, 0.3, 0.1])
    x[:4, 0] += 10.0
    yp, _ok = symops.inv(symops.pack(cov))
    yv = symops.matvec(yp, x.T)
    pp, _ok = symops.inv(yp)
    rows = Rows.of(np.zeros(m, dtype=np.int64), 1, np.arange(m), yp, yv, pp,
                   symops.matvec(pp, yv))
    active, sums, _conv = gate(rows, np.ones(m, dtype=bool), 3, FusionConfig())
    assert not active[:4].any() and active[4:].sum() >= 34
    assert sums[2][0] == active.sum()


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


def _distinct_sources_numpy(seg: np.ndarray, src: np.ndarray, mask: np.ndarray,
                            nseg: int) -> np.ndarray:
    a = np.flatnonzero(mask)
    if a.size == 0:
        return np.zeros(nseg, dtype=np.int64)
    s, r = seg[a], src[a]
    first = np.r_[True, (s[1:] != s[:-1]) | (r[1:] != r[:-1])]
    return np.bincount(s[first], minlength=nseg)


def test_distinct_sources_and_segment_stats_match_numpy() -> None:
    rng = np.random.default_rng(2)
    rows, _eligible = _segmented_rows(rng)
    mask = rng.random(rows.m) < 0.6
    assert np.array_equal(distinct_sources(rows, mask),
                          _distinct_sources_numpy(rows.seg, rows.src, mask, rows.nseg))
    status = rng.integers(0, 5, rows.m).astype(np.int8)
    times = rng.integers(-1000, 1000, rows.m)
    counts, t_max = kernels.segment_stats(rows.seg, status, np.arange(rows.m), times,
                                          rows.nseg, 0)
    want = np.bincount(rows.seg * 5 + status, minlength=rows.nseg * 5).reshape(rows.nseg, 5)
    assert np.array_equal(counts, want)
    for s in range(rows.nseg):
        acc = times[(rows.seg == s) & (status == 0)]
        assert t_max[s] == (acc.max() if acc.size else np.iinfo(np.int64).min)


def test_quarantine_scan_matches_sorted_prefix_test() -> None:
    """The one-pass scan and the sort-by-seq path name the same sources, same evidence;
    a source whose seqs arrived out of order is left to the sorting path."""
    rng = np.random.default_rng(8)
    st = Store(3)
    n = 4000
    src = rng.integers(0, 6, n)
    seq = np.zeros(n, dtype=np.int64)
    for c in range(6):
        seq[src == c] = np.arange(int((src == c).sum()))
    shuffled = src == 5
    seq[shuffled] = rng.permutation(seq[shuffled])  # source 5 arrives out of order
    rate = np.array([0.01, 0.2, 0.35, 0.6, 0.0, 0.5])
    status0 = np.where(rng.random(n) < rate[src], 1, 0).astype(np.int8)
    status0[rng.random(n) < 0.05] = 3  # quarantined rows are not evidence
    rec = st.records(np.zeros((6, n)), np.zeros((3, n)))
    st.append(src, seq, np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64),
              np.zeros(n, dtype=bool), rec, derived=False)
    st.status0[:n] = status0
    cleared = np.array([-1, -1, 200, -1, -1, -1])
    cfg = FusionConfig()
    found, todo = quarantine_in_order(st, cleared, cfg)
    assert todo == [5]
    assert 3 in found and 0 not in found and 4 not in found
    for c in range(5):
        assert found.get(c) == quarantine_sorted([st], c, int(cleared[c]), cfg)
    assert quarantine_sorted([st], 5, -1, cfg) is not None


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


def test_canonical_order_is_lexsort_order() -> None:
    rng = np.random.default_rng(6)
    n, n_src, n_keys = 5000, 7, 40
    src = rng.integers(0, n_src, n)
    seq = np.zeros(n, dtype=np.int64)
    for c in range(n_src):
        seq[src == c] = np.arange(int((src == c).sum()))
    late = src == 3
    seq[late] = rng.permutation(seq[late])  # source 3 arrives out of order
    keyc = rng.integers(0, n_keys, n)
    live = rng.random(n) < 0.95
    want = rng.random(n_keys) < 0.7
    rank = rng.permutation(n_src)
    idx, seg, seg_codes, starts, ends = kernels.canonical_order(live, keyc, src, seq, rank, want)
    sel = np.flatnonzero(live & want[keyc])
    ref = sel[np.lexsort((seq[sel], rank[src[sel]], keyc[sel]))]
    assert np.array_equal(idx, ref)
    assert np.array_equal(seg_codes, np.unique(keyc[ref]))
    assert np.array_equal(keyc[idx], seg_codes[seg])
    assert np.array_equal(starts[1:], ends[:-1]) and ends[-1] == idx.size and starts[0] == 0


def test_round_one_reuses_round_zero_sums_without_changing_a_bit(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """After a quarantine the ledger gates again without the source; keys it never got
    into take round 0's sums. Beliefs are the same bits as summing again."""
    import droneswarm.fusion.ledger as ledger_mod

    rng = np.random.default_rng(9)
    n, n_keys = 3000, 30
    key = rng.integers(0, n_keys, n)
    src = np.arange(n) % 6
    means = rng.normal(size=(n, 3)) * 0.3 + key[:, None]
    means[src == 5, 0] += 4.0  # source 5 lies and gets quarantined
    covs = np.tile(np.diag([0.09, 0.09, 0.09]), (n, 1, 1))

    def run() -> tuple[Ledger, dict[object, object]]:
        ledger = Ledger()
        ledger.add_arrays(src, np.arange(n) // 6, 0, [("tag", int(k)) for k in key], means,
                          covs)
        return ledger, ledger.beliefs()  # type: ignore[return-value]

    fast_ledger, fast = run()
    assert fast_ledger.quarantined_sources() == [5]
    real_gate = ledger_mod.gate
    seen: list[bool] = []

    def no_prior(*args: object, **kwargs: object) -> object:
        seen.append(len(args) > 6 and args[6] is not None)
        return real_gate(*args[:6])  # type: ignore[arg-type]

    monkeypatch.setattr(ledger_mod, "gate", no_prior)
    _slow_ledger, slow = run()
    assert any(seen)  # the fast run did pass round 0's sums
    assert fast == slow
