"""The compiled 3-D kernel agrees bit for bit with the numpy reference it replaces.

The ledger validates and converts landmarks (d = 3) with kernels.canon3 and every other
dimension with the numpy code; beliefs are compared with == across replicas, so a kernel
that rounded differently from its reference would be a silent fork. These tests hold it
to its reference on random inputs that reach every invalid input class, and the id index
to a dict on dense and sparse ids.
"""

from __future__ import annotations

import numpy as np
import pytest

from droneswarm.fusion import Contribution, FusionConfig, Ledger, symops
from droneswarm.fusion.contribution import OVERFLOW_REASON, _canonicalize, canonicalize_arrays
from droneswarm.fusion.ids import IdIndex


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
