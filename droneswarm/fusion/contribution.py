"""Contribution: one estimate of one key from one source, and its canonical form.

A contribution is identified by (source, seq) and carries a time stamp, the key it is
about (("tag", 7), a target id, ...) and an estimate, given either as mean + covariance or
in information form (Y = P^-1, y = P^-1 x). Construction is cheap and never raises: the
ledger validates in batches and counts what it rejects. `canonicalize` turns a batch of
raw inputs into the stored form (packed Y, y), the only form that crosses between
replicas, so every derived number is a function of the same bits everywhere.
"""

from __future__ import annotations

import math
from collections.abc import Hashable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from droneswarm.fusion import symops
from droneswarm.fusion.config import FusionConfig
from droneswarm.fusion.errors import InvalidContributionError

Form = Literal["mean_cov", "information"]
Source = int | str
ContributionId = tuple[Source, int]

SEQ_LIMIT = 1 << 40
OVERFLOW_REASON = "overflows when converted between covariance and information form"


def _as_float_array(x: Any) -> np.ndarray | None:
    try:
        return np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        return None


class Contribution:
    """One source's estimate of one key. Use the from_* constructors.

    mean: (d,), cov: (d, d) in the key's units (m, m^2 for landmarks); or Y: (d, d), y: (d,).
    correlated=True marks an estimate whose cross-correlation with the others is unknown
    (it re-uses information already fused); the ledger fuses it by covariance intersection.
    """

    __slots__ = ("source", "seq", "time_us", "key", "form", "a", "b", "correlated", "pre_error")

    source: Source
    seq: int
    time_us: int
    key: Hashable
    form: Form
    a: np.ndarray | None
    b: np.ndarray | None
    correlated: bool
    pre_error: tuple[str, str] | None  # (field, reason) found while building

    def __init__(
        self, source: Source, seq: int, time_us: int, key: Hashable, form: Form,
        a: np.ndarray | None, b: np.ndarray | None, correlated: bool = False,
        pre_error: tuple[str, str] | None = None,
    ) -> None:
        object.__setattr__(self, "source", source)
        object.__setattr__(self, "seq", seq)
        object.__setattr__(self, "time_us", time_us)
        object.__setattr__(self, "key", key)
        object.__setattr__(self, "form", form)
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "b", b)
        object.__setattr__(self, "correlated", correlated)
        object.__setattr__(self, "pre_error", pre_error)

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError("Contribution is immutable")

    @classmethod
    def from_mean_cov(
        cls, source: Source, seq: int, time_us: int, key: Hashable, mean: Any, cov: Any,
        *, correlated: bool = False,
    ) -> Contribution:
        """mean: (d,), cov: (d, d) symmetric positive definite."""
        return cls(source, seq, time_us, key, "mean_cov", _as_float_array(mean),
                   _as_float_array(cov), correlated)

    @classmethod
    def from_mean_std(
        cls, source: Source, seq: int, time_us: int, key: Hashable, mean: Any, std: Any,
        *, correlated: bool = False,
    ) -> Contribution:
        """mean: (d,), std: scalar or (d,) per-axis standard deviations (> 0)."""
        m = _as_float_array(mean)
        s = _as_float_array(std)
        if m is None or m.ndim != 1:
            return cls(source, seq, time_us, key, "mean_cov", m, None, correlated)
        if s is None or s.ndim > 1 or (s.ndim == 1 and s.shape != m.shape):
            shape = None if s is None else s.shape
            return cls(source, seq, time_us, key, "mean_cov", m, None, correlated,
                       ("std", f"must be a scalar or shape {m.shape}, got {shape}"))
        s = np.broadcast_to(s, m.shape)
        if not (np.isfinite(s).all() and (s > 0).all()):
            return cls(source, seq, time_us, key, "mean_cov", m, None, correlated,
                       ("std", f"must be finite and > 0 on every axis, got {s.tolist()}"))
        return cls(source, seq, time_us, key, "mean_cov", m, np.diag(s * s), correlated)

    @classmethod
    def from_information(
        cls, source: Source, seq: int, time_us: int, key: Hashable, Y: Any, y: Any,
        *, correlated: bool = False,
    ) -> Contribution:
        """Y: (d, d) symmetric positive definite information matrix, y: (d,) = Y x."""
        return cls(source, seq, time_us, key, "information", _as_float_array(Y),
                   _as_float_array(y), correlated)

    @property
    def id(self) -> ContributionId:
        return (self.source, self.seq)

    @property
    def dim(self) -> int:
        arr = self.a if self.form == "mean_cov" else self.b
        return int(arr.shape[0]) if arr is not None and arr.ndim == 1 else -1

    def canonical(self, config: FusionConfig | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The stored form (Y (d, d), y (d,)). Raises InvalidContributionError."""
        err = self.problem(config)
        if err is not None:
            raise err
        yp, yv = canonicalize([self], self.dim, config or FusionConfig()).arrays()
        return symops.unpack(yp)[0], yv[:, 0].copy()

    @property
    def Y(self) -> np.ndarray:  # noqa: N802 - the textbook's name
        return self.canonical()[0]

    @property
    def y(self) -> np.ndarray:
        return self.canonical()[1]

    @property
    def mean(self) -> np.ndarray:
        if self.form == "mean_cov" and self.a is not None:
            return self.a
        y_mat, y_vec = self.canonical()
        return np.asarray(np.linalg.solve(y_mat, y_vec))

    @property
    def cov(self) -> np.ndarray:
        if self.form == "mean_cov" and self.b is not None:
            return self.b
        return np.asarray(np.linalg.inv(self.canonical()[0]))

    def problem(
        self, config: FusionConfig | None = None, now_us: int | None = None,
        dim: int | None = None,
    ) -> InvalidContributionError | None:
        """The first thing wrong with this contribution, or None."""
        err = check_header(self, config or FusionConfig(), now_us, dim)
        if err is not None:
            return err
        bad = canonicalize([self], self.dim, config or FusionConfig()).bad
        return bad[0][1] if bad else None

    def validate(self, config: FusionConfig | None = None, now_us: int | None = None) -> None:
        """Raise InvalidContributionError naming the field and the source, if invalid."""
        err = self.problem(config, now_us)
        if err is not None:
            raise err

    def __repr__(self) -> str:
        return (f"Contribution(source={self.source!r}, seq={self.seq}, time_us={self.time_us}, "
                f"key={self.key!r}, form={self.form!r}, dim={self.dim})")


def _err(c: Contribution, field: str, reason: str) -> InvalidContributionError:
    return InvalidContributionError(field, reason, c.source, c.seq, c.key)


TIME_LIMIT_US = 1 << 62  # |time_us| below this (int64 arithmetic stays exact)
SOURCE_LIMIT = 1 << 63  # int sources fit in int64
STR_SOURCE_MAX = 256


def source_problem(src: object) -> str | None:
    """Why `src` is not a valid source (an int in int64 range or a non-empty str), or None."""
    if type(src) is int:
        return None if -SOURCE_LIMIT <= src < SOURCE_LIMIT else (
            f"must be an int in [-2^63, 2^63), got {src!r}")
    if type(src) is str:
        return None if 0 < len(src) <= STR_SOURCE_MAX else (
            f"must be a non-empty str of at most {STR_SOURCE_MAX} characters")
    return f"must be an int or a str, got {type(src).__name__}"


def int_problem(value: object, name: str, lo: int, hi: int) -> str | None:
    """Why value is not an int (numpy ints allowed, bools and floats not) in [lo, hi)."""
    if type(value) is not int and (isinstance(value, bool | np.bool_)
                                   or not isinstance(value, int | np.integer)):
        return f"must be an int in [{lo}, {hi}), got {value!r}"
    if not lo <= int(value) < hi:  # type: ignore[call-overload]
        return f"must be an int in [{lo}, {hi}), got {value!r}"
    return None


SEQ_RANGE = "[0, 2^40)"


def check_header(
    c: Contribution, config: FusionConfig, now_us: int | None, dim: int | None,
) -> InvalidContributionError | None:
    """Types and ranges of source, seq, time_us, key and the array shapes."""
    from droneswarm.fusion.coding import canonical_key

    if type(c.source) is not int or not -SOURCE_LIMIT <= c.source < SOURCE_LIMIT:
        why = source_problem(c.source)
        if why is not None:
            return _err(c, "source", why)
    if type(c.seq) is not int or not 0 <= c.seq < SEQ_LIMIT:
        if int_problem(c.seq, "seq", 0, SEQ_LIMIT) is not None:
            return _err(c, "seq", f"must be an int in {SEQ_RANGE}, got {c.seq!r}")
    t_us = c.time_us
    if type(t_us) is not int or not -TIME_LIMIT_US <= t_us < TIME_LIMIT_US:
        if int_problem(t_us, "time_us", -TIME_LIMIT_US, TIME_LIMIT_US) is not None:
            return _err(c, "time_us", f"must be an int (microseconds) in [-2^62, 2^62), "
                        f"got {t_us!r}")
    if now_us is not None and int(t_us) > now_us + config.max_future_us:
        return _err(c, "time_us", f"is {int(t_us) - now_us} us in the future "
                    f"(limit {config.max_future_us} us)")
    key = c.key
    if not (type(key) is tuple and len(key) == 2 and type(key[0]) is str
            and type(key[1]) is int) and type(key) is not str:
        got, why = canonical_key(key)
        if got is None:
            return _err(c, "key", why)
    if c.pre_error is not None:
        return _err(c, *c.pre_error)
    names = ("mean", "cov") if c.form == "mean_cov" else ("y", "Y")
    vec, mat = (c.a, c.b) if c.form == "mean_cov" else (c.b, c.a)
    if vec is None:
        return _err(c, names[0], "is not an array of numbers")
    if mat is None:
        return _err(c, names[1], "is not an array of numbers")
    if vec.ndim != 1 or vec.shape[0] < 1:
        return _err(c, names[0], f"must have shape (d,), got {vec.shape}")
    d = vec.shape[0]
    if mat.shape != (d, d):
        return _err(c, names[1], f"must have shape ({d}, {d}) to match {names[0]}, "
                    f"got {mat.shape}")
    if dim is not None and d != dim:
        return _err(c, names[0], f"has dimension {d} but key {c.key!r} has dimension {dim}")
    return None


@dataclass
class Canon:
    """A canonicalized batch: packed Y (k, n), y (d, n), and the items that failed.

    rec (n, 2k + 2d), when set: the store records (Y, y, and the derived P, x) the
    compiled 3-D path computed on the way; yp and yv are then views of it.
    """

    yp: np.ndarray
    yv: np.ndarray
    ok: np.ndarray
    bad: list[tuple[int, InvalidContributionError]]
    rec: np.ndarray | None = None

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        return self.yp[:, self.ok], self.yv[:, self.ok]


def _one3(c: Contribution, config: FusionConfig) -> Canon | None:
    """A single well-formed 3-D contribution in Python floats, or None (use the batch
    path). The same operations in the same order as symops / _canonicalize, so the bits
    are identical; anything unusual (NaN, asymmetry, near-singular) goes the batch way."""
    vec, mat = (c.a, c.b) if c.form == "mean_cov" else (c.b, c.a)
    if vec is None or mat is None:
        return None
    v0, v1, v2 = (float(x) for x in vec.tolist())
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = mat.tolist()
    vals = (v0, v1, v2, m00, m01, m02, m10, m11, m12, m20, m21, m22)
    if not all(math.isfinite(x) for x in vals):
        return None
    scale = max(abs(m00), abs(m01), abs(m02), abs(m11), abs(m12), abs(m22))
    tol = config.symmetry_rtol * scale
    if abs(m01 - m10) > tol or abs(m02 - m20) > tol or abs(m12 - m21) > tol:
        return None
    a00, a01, a02, a11, a12, a22 = m00, m01, m02, m11, m12, m22
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    det = a00 * c00 + a01 * c01 + a02 * c02
    if not (a00 > 0 and a11 > 0 and a22 > 0 and c22 > 0 and det > 0):
        return None
    tr = a00 + a11 + a22
    if tr * tr * tr > 0.5 * config.max_condition * det:
        return None
    if c.form == "mean_cov":
        p = [c00 / det, c01 / det, c02 / det, c11 / det, c12 / det, c22 / det]
        y0 = 0 + p[0] * v0 + p[1] * v1 + p[2] * v2
        y1 = 0 + p[1] * v0 + p[3] * v1 + p[4] * v2
        y2 = 0 + p[2] * v0 + p[4] * v1 + p[5] * v2
        yv = [y0, y1, y2]
    else:
        p = [a00, a01, a02, a11, a12, a22]
        yv = [v0, v1, v2]
    if not all(math.isfinite(x) and abs(x) < 1e150 for x in (*p, *yv)):
        return None  # the batch path checks the derived mean and covariance too
    return Canon(np.array(p).reshape(6, 1), np.array(yv).reshape(3, 1),
                 np.ones(1, dtype=bool), [])


def canonicalize(cs: Sequence[Contribution], d: int, config: FusionConfig) -> Canon:
    """Validate and convert contributions of one dimension d (headers already checked)."""
    if len(cs) == 1 and d == 3:
        one = _one3(cs[0], config)
        if one is not None:
            return one
    n = len(cs)
    forms = np.array([c.form == "mean_cov" for c in cs], dtype=bool)
    vec = np.empty((n, d))
    mat = np.empty((n, d, d))
    for i, c in enumerate(cs):
        vec[i] = c.a if c.form == "mean_cov" else c.b
        mat[i] = c.b if c.form == "mean_cov" else c.a
    return canonicalize_arrays(vec, mat, forms, config, cs)


def canonicalize_arrays(
    vec: np.ndarray, mat: np.ndarray, is_cov: np.ndarray, config: FusionConfig,
    cs: Sequence[Contribution] | None = None, describe: Any = None,
) -> Canon:
    """vec (n, d), mat (n, d, d); is_cov (n,) True where (vec, mat) = (mean, cov).

    Checks, in order: finite values, symmetry, positive diagonal (std), positive
    definiteness, conditioning. `cs` (or `describe(i) -> (source, seq, key)`) names items.
    """
    if vec.shape[1] == 3 and vec.shape[0] > 1:
        return _canonicalize3(vec, mat, is_cov, config, cs, describe)
    with np.errstate(all="ignore"):  # bad rows are flagged below, never used
        return _canonicalize(vec, mat, is_cov, config, cs, describe)


_REASONS = {  # kernels.canon3 code -> (field for mean/cov, field for y/Y, reason)
    1: ("mean", "y", "contains NaN or infinity"),
    2: ("cov", "Y", "contains NaN or infinity"),
    3: ("cov", "Y", "is not symmetric"),
    4: ("cov", "Y", "has a zero or negative variance on its diagonal (std <= 0)"),
    5: ("cov", "Y", "is not positive definite"),
    7: ("cov", "Y", OVERFLOW_REASON),
}
_ILL = 8


def _canonicalize3(
    vec: np.ndarray, mat: np.ndarray, is_cov: np.ndarray, config: FusionConfig,
    cs: Sequence[Contribution] | None, describe: Any,
) -> Canon:
    """The compiled 3-D path: the same checks and bits as _canonicalize (a test holds
    them to it), and the derived covariance and mean in the same pass."""
    from droneswarm.fusion import kernels

    rec, code = kernels.canon3(np.ascontiguousarray(vec, dtype=float),
                               np.ascontiguousarray(mat, dtype=float),
                               np.ascontiguousarray(is_cov, dtype=bool),
                               float(config.symmetry_rtol), float(config.max_condition))
    suspect = np.flatnonzero(code == kernels.SUSPECT)
    if suspect.size:
        packed = np.ascontiguousarray(symops.pack(mat[suspect]))
        _lo, ratio = symops.min_eig_ratio(packed)
        ill = ratio > config.max_condition
        overflow = ~np.isfinite(rec[suspect]).all(axis=1)
        code[suspect] = np.where(ill, _ILL, np.where(overflow, kernels.OVERFLOW, kernels.OK))
    ok = code == kernels.OK
    bad: list[tuple[int, InvalidContributionError]] = []
    for i in np.flatnonzero(~ok).tolist():
        c = int(code[i])
        if c == _ILL:
            fields = ("cov", "Y", f"is ill-conditioned (eigenvalue ratio > "
                      f"{config.max_condition:g})")
        else:
            fields = _REASONS[c]
        if cs is not None:
            src, seq, key = cs[i].source, cs[i].seq, cs[i].key
        elif describe is not None:
            src, seq, key = describe(i)
        else:
            src, seq, key = None, None, None
        field = fields[0] if is_cov[i] else fields[1]
        bad.append((i, InvalidContributionError(field, fields[2], src, seq, key)))
    return Canon(rec[:, :6].T, rec[:, 6:9].T, ok, bad, rec)


def _canonicalize(
    vec: np.ndarray, mat: np.ndarray, is_cov: np.ndarray, config: FusionConfig,
    cs: Sequence[Contribution] | None, describe: Any,
) -> Canon:
    n, d = vec.shape
    pairs = symops.tri_pairs(d)
    ri, ci = [i for i, _ in pairs], [j for _, j in pairs]
    packed = np.ascontiguousarray(mat[:, ri, ci].T)  # (k, n) upper triangle
    lower = mat[:, ci, ri].T
    diag_rows = [c for c, (i, j) in enumerate(pairs) if i == j]
    bad_field: list[str | None] = [None] * n
    reasons: list[str] = [""] * n
    ok = np.ones(n, dtype=bool)

    def flag(mask: np.ndarray, field_cov: str, field_info: str, reason: str) -> None:
        new = mask & ok
        if not new.any():
            return
        for i in np.flatnonzero(new).tolist():
            bad_field[i] = field_cov if is_cov[i] else field_info
            reasons[i] = reason
        ok[mask] = False

    flag(~np.isfinite(vec).all(axis=1), "mean", "y", "contains NaN or infinity")
    flag(~(np.isfinite(packed).all(axis=0) & np.isfinite(lower).all(axis=0)), "cov", "Y",
         "contains NaN or infinity")
    scale = np.abs(packed).max(axis=0)
    asym = np.abs(packed - lower).max(axis=0)
    flag(asym > config.symmetry_rtol * scale, "cov", "Y", "is not symmetric")
    diag = packed[diag_rows]
    flag(np.asarray(~(diag > 0).all(axis=0)), "cov", "Y",
         "has a zero or negative variance on its diagonal (std <= 0)")
    inv_p, pd = symops.inv(packed)
    flag(~pd, "cov", "Y", "is not positive definite")
    if d > 1 and ok.any():
        # trace^d / det bounds the eigenvalue ratio from above; confirm suspects with eig.
        if d == 3:
            a00, a01, a02, a11, a12, a22 = packed
            det = (a00 * (a11 * a22 - a12 * a12) - a01 * (a01 * a22 - a02 * a12)
                   + a02 * (a01 * a12 - a02 * a11))
        else:
            det = np.linalg.det(np.where(ok[:, None, None], mat, np.eye(d)))
        rough = diag.sum(axis=0) ** d / np.where(det > 0, det, 1e-300)
        suspect = ok & (rough > config.max_condition)
        if suspect.any():
            _lo, ratio = symops.min_eig_ratio(packed[:, suspect])
            ill = np.zeros(n, dtype=bool)
            ill[np.flatnonzero(suspect)[ratio > config.max_condition]] = True
            flag(ill, "cov", "Y",
                 f"is ill-conditioned (eigenvalue ratio > {config.max_condition:g})")
    yp = np.where(is_cov[None, :], inv_p, packed)
    yv = np.where(is_cov[None, :], symops.matvec(inv_p, vec.T), vec.T)
    # The store derives the covariance and mean back from (Y, y): both forms must be finite.
    pp_back, _pd = symops.inv(yp)
    xv_back = symops.matvec(pp_back, yv)
    finite_out = (np.isfinite(yp).all(axis=0) & np.isfinite(yv).all(axis=0)
                  & np.isfinite(pp_back).all(axis=0) & np.isfinite(xv_back).all(axis=0))
    flag(np.asarray(~finite_out), "cov", "Y", OVERFLOW_REASON)
    bad: list[tuple[int, InvalidContributionError]] = []
    for i in np.flatnonzero(~ok).tolist():
        if cs is not None:
            src, seq, key = cs[i].source, cs[i].seq, cs[i].key
        elif describe is not None:
            src, seq, key = describe(i)
        else:
            src, seq, key = None, None, None
        field = bad_field[i] or "cov"
        bad.append((i, InvalidContributionError(field, reasons[i], src, seq, key)))
    return Canon(np.ascontiguousarray(yp), np.ascontiguousarray(yv), ok, bad)
