"""The chi-squared and binomial tails droneswarm's gates and trust tests use, from
scipy.special, without importing scipy.stats (0.3 s of every process that builds a world:
`droneswarm fly`, `replay`, a mission script).

`chi2_ppf` is scipy.stats.chi2.ppf's own formula (2 gammaincinv(df / 2, q)), bit for bit
(`tests/test_stats.py` holds them equal). The log tails are needed only where the ufunc
tail underflows (below 1e-300, a source rejected hundreds of times over its base rate);
there scipy.stats is imported at first use, so those values are scipy.stats' own.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import gammaincinv


def chi2_ppf(q: float, df: float) -> float:
    """The q quantile of chi-squared with df degrees of freedom: scipy.stats.chi2.ppf(q,
    df) for scalars (0 at q = 0, inf at q = 1, nan outside [0, 1] or for df <= 0)."""
    if not (df > 0 and 0.0 <= q <= 1.0):  # nan fails both
        return math.nan
    if q == 0.0:
        return 0.0
    if q == 1.0:
        return math.inf
    return float(2 * gammaincinv(df / 2, q))


def chi2_logsf(x: np.ndarray, df: np.ndarray) -> np.ndarray:
    """scipy.stats.chi2.logsf(x, df) (imported at the first call)."""
    from scipy.stats import chi2

    return np.asarray(chi2.logsf(x, df), dtype=float)


def binom_logsf(k: np.ndarray, n: np.ndarray, p: float) -> np.ndarray:
    """scipy.stats.binom.logsf(k, n, p) (imported at the first call)."""
    from scipy.stats import binom

    return np.asarray(binom.logsf(k, n, p), dtype=float)
