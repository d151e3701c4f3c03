"""The chi-squared and binomial tails droneswarm's gates and trust tests use, from
scipy.special, without importing scipy.stats (0.3-0.5 s: of every process start, or of
whichever world version first needed it mid-flight).

Each is scipy.stats' own formula on the same ufuncs, bit for bit (`tests/test_stats.py`
holds them equal): chi2.ppf is 2 gammaincinv(df / 2, q); chi2.logsf is log(chdtrc) above
the median and log1p(-chdtr) below; binom.logsf is the log of the ufunc scipy.stats' binom
calls (`_binom_sf`, Boost's), with their values outside the support.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import _ufuncs, chdtr, chdtrc, gammaincinv

# what scipy.stats.binom's sf calls (scipy 1.17 here; older releases keep it in
# scipy.stats._boost, and binom_logsf then asks scipy.stats itself, imported at first use)
_binom_sf = getattr(_ufuncs, "_binom_sf", None)


def _chi2_ppf(q: float | np.ndarray, df: float | np.ndarray) -> np.ndarray:
    """scipy.stats.chi2's own quantile formula, inside its domain (0 < q < 1, df > 0)."""
    return np.asarray(2 * gammaincinv(df / 2, q))


def chi2_ppf(q: float, df: float) -> float:
    """The q quantile of chi-squared with df degrees of freedom: scipy.stats.chi2.ppf(q,
    df) for scalars (0 at q = 0, inf at q = 1, nan outside [0, 1] or for df <= 0)."""
    if not (df > 0 and 0.0 <= q <= 1.0):  # nan fails both
        return math.nan
    if q == 0.0:
        return 0.0
    if q == 1.0:
        return math.inf
    return float(_chi2_ppf(q, df))


def chi2_logsf(x: np.ndarray, df: np.ndarray) -> np.ndarray:
    """scipy.stats.chi2.logsf(x, df), elementwise: 0 at x <= 0, -inf at x = inf, nan for
    df <= 0 or x nan."""
    x, df = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(df, dtype=float))
    ok = df > 0
    out = np.full(x.shape, -np.inf)
    out[~ok | np.isnan(x)] = np.nan
    out[ok & (x <= 0)] = 0.0
    inside = ok & (x > 0) & (x < np.inf)
    xi, fi = x[inside], df[inside]
    above = xi > _chi2_ppf(0.5, fi)  # the median, as scipy.stats splits there
    with np.errstate(divide="ignore"):
        out[inside] = np.where(above, np.log(chdtrc(fi, xi)), np.log1p(-chdtr(fi, xi)))
    return out


def binom_logsf(k: np.ndarray, n: np.ndarray, p: float) -> np.ndarray:
    """scipy.stats.binom.logsf(k, n, p), elementwise: 0 for k < 0, -inf for k >= n, nan
    for an n that is not a whole number >= 0, p outside [0, 1], or k nan."""
    k, n = np.broadcast_arrays(np.asarray(k, dtype=float), np.asarray(n, dtype=float))
    if _binom_sf is None:
        from scipy.stats import binom

        return np.asarray(binom.logsf(k, n, p), dtype=float)
    ok = (n >= 0) & (n == np.floor(n)) & (0 <= p <= 1)
    out = np.full(k.shape, -np.inf)
    out[~ok | np.isnan(k)] = np.nan
    out[ok & (k < 0)] = 0.0
    inside = ok & (k >= 0) & (k < n)
    with np.errstate(divide="ignore"):
        out[inside] = np.log(_binom_sf(np.floor(k[inside]), n[inside], p))
    return out
