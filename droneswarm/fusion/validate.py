"""One validation for every entry point: objects (add, add_many, merge) and columns
(add_arrays) become the same checked batches before anything is stored.

Atomic: everything is checked first (types and ranges of source, seq, time_us and key;
shapes; the numbers, see contribution.canonicalize_arrays) and only rows that passed are
stored, so a bad row, whatever it holds, never leaves the ledger half-updated. Every
refused row gets an InvalidContributionError naming its field and source.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass, field
from operator import itemgetter
from typing import Any

import numpy as np

from droneswarm.fusion.coding import canonical_key
from droneswarm.fusion.config import FusionConfig
from droneswarm.fusion.contribution import (
    SEQ_LIMIT,
    SEQ_RANGE,
    TIME_LIMIT_US,
    Contribution,
    Source,
    canonicalize,
    canonicalize_arrays,
    check_header,
    int_problem,
    source_problem,
)
from droneswarm.fusion.errors import InvalidContributionError

DimOf = Callable[[Hashable], "int | None"]


@dataclass
class Batch:
    """Valid rows of one dimension d, in input order. pos (n,): each row's index in the
    input; sources: (n,) int64 array of int sources, or a list; keys: canonical;
    rec (n, width): store records, complete when `derived`."""

    d: int
    pos: np.ndarray
    sources: np.ndarray | list[Source]
    seq: np.ndarray
    t_us: np.ndarray
    keys: list[Hashable]
    corr: np.ndarray
    rec: np.ndarray
    derived: bool


@dataclass
class Checked:
    n: int
    batches: list[Batch] = field(default_factory=list)
    errors: list[tuple[int, InvalidContributionError]] = field(default_factory=list)


def check_now(now_us: object) -> int | None:
    if now_us is None:
        return None
    why = int_problem(now_us, "now_us", -TIME_LIMIT_US, TIME_LIMIT_US)
    if why is not None:
        raise InvalidContributionError("now_us", why)
    return int(now_us)  # type: ignore[call-overload]


def _canon_key(key: Hashable) -> Hashable:
    if (type(key) is tuple and len(key) == 2 and type(key[0]) is str
            and type(key[1]) is int) or type(key) is str:
        return key
    return canonical_key(key)[0]


def check_objects(cs: Sequence[object], now_us: int | None, config: FusionConfig,
                  dim_of: DimOf, records: Callable[[int, np.ndarray, np.ndarray], np.ndarray],
                  ) -> Checked:
    """Contributions -> checked batches. A new key takes the dimension of its first good
    contribution in the batch; records(d, yp, yv) builds store records."""
    out = Checked(len(cs))
    groups: dict[int, list[int]] = {}
    dims: dict[Hashable, int] = {}
    keys: list[Hashable] = [None] * len(cs)
    for i, c in enumerate(cs):
        if not isinstance(c, Contribution):
            out.errors.append((i, InvalidContributionError(
                "contribution", f"is a {type(c).__name__}, not a Contribution")))
            continue
        err = check_header(c, config, now_us, None)
        if err is None:
            key = _canon_key(c.key)
            dim = dim_of(key)
            if dim is None:
                dim = dims.get(key)
            if dim is not None and c.dim != dim:
                names = ("mean", "y") if c.form == "mean_cov" else ("y", "mean")
                err = InvalidContributionError(
                    names[0], f"has dimension {c.dim} but key {key!r} has dimension {dim}",
                    c.source, c.seq, c.key)
        if err is not None:
            out.errors.append((i, err))
            continue
        keys[i] = key
        d = c.dim
        if dim is None:
            dims[key] = d
        groups.setdefault(d, []).append(i)
    for d, members in groups.items():
        batch = [cs[i] for i in members]
        canon = canonicalize(batch, d, config)  # type: ignore[arg-type]
        for j, err in canon.bad:
            out.errors.append((members[j], err))
        good = np.flatnonzero(canon.ok)
        if good.size == 0:
            continue
        goods = [batch[j] for j in good.tolist()]
        rec = canon.rec if canon.rec is not None else records(d, canon.yp, canon.yv)
        out.batches.append(Batch(
            d, np.array(members, dtype=np.int64)[good],
            [c.source for c in goods],  # type: ignore[attr-defined]
            np.array([int(c.seq) for c in goods], dtype=np.int64),  # type: ignore[attr-defined]
            np.array([int(c.time_us) for c in goods], dtype=np.int64),  # type: ignore[attr-defined]
            [keys[members[j]] for j in good.tolist()],
            np.array([bool(c.correlated) for c in goods], dtype=bool),  # type: ignore[attr-defined]
            rec if good.size == len(batch) else rec[good], canon.rec is not None))
    out.errors.sort(key=lambda t: t[0])
    return out


def _plain_tag_keys(keys: list[Hashable]) -> bool:
    """All keys are (str, int) tuples (the common case), checked at C speed."""
    if set(map(type, keys)) != {tuple} or set(map(len, keys)) != {2}:  # type: ignore[arg-type]
        return not keys
    return (set(map(type, map(itemgetter(0), keys))) == {str}  # type: ignore[arg-type]
            and set(map(type, map(itemgetter(1), keys))) == {int})  # type: ignore[arg-type]


def _int_column(values: Any, n: int, name: str, lo: int, hi: int,
                ) -> tuple[np.ndarray, list[tuple[int, str]]]:
    """An (n,) int64 column (a scalar is repeated) and the (row, reason) it refuses."""
    arr = np.asarray(values)
    if arr.ndim == 0:
        arr = np.broadcast_to(arr, (n,))
    if arr.shape != (n,):
        raise InvalidContributionError(name, f"must have shape ({n},), got {arr.shape}")
    if arr.dtype.kind == "i" or (arr.dtype.kind == "u" and arr.dtype.itemsize < 8):
        col = arr.astype(np.int64)
        bad = np.flatnonzero((col < lo) | (col >= hi))
        return col, [(i, f"must be an int in [{lo}, {hi}), got {int(col[i])}")
                     for i in bad.tolist()]
    out = np.zeros(n, dtype=np.int64)
    errs: list[tuple[int, str]] = []
    for i, v in enumerate(arr.tolist() if arr.dtype.kind == "u" else list(arr)):
        why = int_problem(v, name, lo, hi)
        if why is None:
            out[i] = int(v)
        else:
            errs.append((i, why))
    return out, errs


def check_columns(sources: Any, seqs: Any, times_us: Any, keys: Any, means: Any, covs: Any,
                  now_us: int | None, config: FusionConfig, dim_of: DimOf) -> Checked:
    """add_arrays' columns -> one checked batch (all rows of one dimension d)."""
    vec = np.asarray(means, dtype=float)
    mat = np.asarray(covs, dtype=float)
    n = int(vec.shape[0]) if vec.ndim >= 1 else -1
    if vec.ndim != 2 or mat.shape != (n, vec.shape[1], vec.shape[1]):
        raise InvalidContributionError(
            "covs", f"must have shape (n, d, d) matching means (n, d); got means "
            f"{vec.shape}, covs {mat.shape}")
    d = int(vec.shape[1])
    out = Checked(n)
    reasons: dict[int, tuple[str, str]] = {}
    # sources: one, an int array, or a list of n
    src_arr: np.ndarray | None = None
    src_list: list[Source] = []
    if isinstance(sources, np.ndarray) and sources.ndim == 1 and sources.dtype.kind in "iu":
        src_arr, errs = _int_column(sources, n, "sources", -(1 << 63), 1 << 63) if (
            sources.dtype.kind == "i" or sources.dtype.itemsize < 8) else (None, [])
        if src_arr is None:  # uint64: values past int64 are refused, not wrapped
            src_arr = np.zeros(n, dtype=np.int64)
            errs = []
            for i, v in enumerate(sources.tolist()):
                if v >= 1 << 63:
                    errs.append((i, f"must be an int in [-2^63, 2^63), got {v}"))
                else:
                    src_arr[i] = v
        for i, why in errs:
            reasons.setdefault(i, ("source", why))
    else:
        seq_of = [sources] * n if isinstance(sources, int | str | np.integer) else list(
            sources)
        if len(seq_of) != n:
            raise InvalidContributionError("sources", f"needs {n} entries, got {len(seq_of)}")
        for i, s in enumerate(seq_of):
            if isinstance(s, np.integer) and not isinstance(s, np.bool_):
                s = int(s)
            bad = source_problem(s)
            if bad is not None:
                reasons.setdefault(i, ("source", bad))
            src_list.append(s)
    seq, errs = _int_column(seqs, n, "seq", 0, SEQ_LIMIT)
    for i, _why in errs:
        reasons.setdefault(i, ("seq", f"must be an int in {SEQ_RANGE}"))
    t_us, errs = _int_column(times_us, n, "time_us", -TIME_LIMIT_US, TIME_LIMIT_US)
    for i, why in errs:
        reasons.setdefault(i, ("time_us", why))
    if now_us is not None:
        for i in np.flatnonzero(t_us > now_us + config.max_future_us).tolist():
            reasons.setdefault(i, ("time_us", f"is {int(t_us[i]) - now_us} us in the future "
                                   f"(limit {config.max_future_us} us)"))
    key_list = list(keys) if isinstance(keys, list) else [keys] * n
    if len(key_list) != n:
        raise InvalidContributionError("keys", f"needs {n} entries, got {len(key_list)}")
    canon_keys: list[Hashable] = key_list
    if not _plain_tag_keys(key_list):
        canon_keys = []
        for i, k in enumerate(key_list):
            got, why = canonical_key(k)
            if got is None:
                reasons.setdefault(i, ("key", why))
            canon_keys.append(got)
    # one dimension per key (canonical keys are equal only when they are the same key)
    dims = {k: dim_of(k) for k in dict.fromkeys(canon_keys) if k is not None}
    clash = {k: v for k, v in dims.items() if v is not None and v != d}
    if clash:
        for i, k in enumerate(canon_keys):
            if k in clash:
                reasons.setdefault(i, ("mean", f"has dimension {d} but key {k!r} has "
                                               f"dimension {clash[k]}"))

    def source_of(i: int) -> object:
        return int(src_arr[i]) if src_arr is not None else src_list[i]

    def describe(i: int) -> tuple[object, object, object]:
        return source_of(i), int(seq[i]), key_list[i]

    canon = canonicalize_arrays(vec, mat, np.ones(n, dtype=bool), config, describe=describe)
    ok = canon.ok.copy()
    for i, e in canon.bad:
        out.errors.append((i, e))
    for i, (fld, why) in reasons.items():
        if ok[i]:
            ok[i] = False
            out.errors.append((i, InvalidContributionError(fld, why, *describe(i))))
    out.errors.sort(key=lambda t: t[0])
    good = np.flatnonzero(ok)
    if good.size == 0:
        return out
    full = good.size == n
    sel: Any = slice(None) if full else good
    rec = canon.rec if canon.rec is not None else None
    if rec is None:
        from droneswarm.fusion.store import Store

        rec = Store(d).records(canon.yp, canon.yv)
    srcs: np.ndarray | list[Source] = (src_arr[sel] if src_arr is not None
                                       else [src_list[i] for i in good.tolist()])
    out.batches.append(Batch(d, good, srcs, seq[sel], t_us[sel],
                             canon_keys if full else [canon_keys[i] for i in good.tolist()],
                             np.zeros(good.size, dtype=bool), rec[sel],
                             canon.rec is not None))
    return out
