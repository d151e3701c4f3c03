"""The chi-squared bound every gate uses (robust.py holds the gate itself).

A residual of dimension d whose covariance is right has a squared Mahalanobis distance
distributed as chi-squared with d degrees of freedom; the bound at gate_confidence
(0.997: 13.93 for d = 3) is what a consistent contribution stays under.
"""

from __future__ import annotations

from functools import cache

from droneswarm.stats import chi2_ppf


@cache
def chi2_bound(confidence: float, dim: int) -> float:
    """Squared Mahalanobis distance bound at `confidence` for a dim-dimensional residual."""
    return chi2_ppf(confidence, dim)
