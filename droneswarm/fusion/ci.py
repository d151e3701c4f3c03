"""Covariance intersection: fusing estimates whose cross-correlation is unknown.

CI fuses P^-1 = w P_a^-1 + (1 - w) P_b^-1, x = P (w P_a^-1 x_a + (1 - w) P_b^-1 x_b), with
w in [0, 1] chosen to minimise the trace (or determinant) of P. It is consistent for any
correlation, so it never claims more than the data holds: fusing an estimate with itself
gives it back, where the information sum would halve the covariance.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.optimize import minimize_scalar

from droneswarm.fusion.errors import FusionError

Criterion = Literal["trace", "det"]


@dataclass(frozen=True)
class CIResult:
    """mean (d,), cov (d, d); omegas: the weight of each input; rule names the fusion."""

    mean: np.ndarray
    cov: np.ndarray
    omegas: tuple[float, ...]
    criterion: str
    rule: str = "covariance-intersection"


def _check(i: int, mean: np.ndarray, cov: np.ndarray, d: int) -> None:
    if mean.shape != (d,) or cov.shape != (d, d):
        raise FusionError(f"estimates[{i}]: mean {mean.shape} / cov {cov.shape} must be "
                          f"({d},) / ({d}, {d})")
    if not (np.isfinite(mean).all() and np.isfinite(cov).all()):
        raise FusionError(f"estimates[{i}]: mean or cov contains NaN or infinity")
    if not np.allclose(cov, cov.T, rtol=0, atol=1e-12 * max(1.0, float(np.abs(cov).max()))):
        raise FusionError(f"estimates[{i}].cov is not symmetric")
    if np.linalg.eigvalsh(cov)[0] <= 0:
        raise FusionError(f"estimates[{i}].cov is not positive definite")


def _pair(xa: np.ndarray, pa: np.ndarray, xb: np.ndarray, pb: np.ndarray,
          criterion: Criterion) -> tuple[np.ndarray, np.ndarray, float]:
    ya, yb = np.linalg.inv(pa), np.linalg.inv(pb)

    def cost(w: float) -> float:
        p = np.linalg.inv(w * ya + (1.0 - w) * yb)
        if criterion == "trace":
            return float(np.trace(p))
        sign, logdet = np.linalg.slogdet(p)
        return float(logdet) if sign > 0 else float("inf")

    res = minimize_scalar(cost, bounds=(0.0, 1.0), method="bounded",
                          options={"xatol": 1e-10})
    w = float(res.x)
    # The bounded search never evaluates the end points; they can be the optimum.
    for end in (0.0, 1.0):
        if cost(end) < cost(w):
            w = end
    y = w * ya + (1.0 - w) * yb
    p = np.linalg.inv(y)
    p = (p + p.T) / 2.0
    x = p @ (w * ya @ xa + (1.0 - w) * yb @ xb)
    return x, p, w


def covariance_intersection(
    estimates: Sequence[tuple[np.ndarray, np.ndarray]], criterion: Criterion | str = "trace",
) -> CIResult:
    """Fuse [(mean (d,), cov (d, d)), ...] by CI, pairwise in the given order.

    Deterministic: the same inputs in the same order give the same bits. omegas[i] is the
    share of estimate i in the final information matrix.
    """
    if criterion not in ("trace", "det"):
        raise FusionError(f"criterion must be 'trace' or 'det', got {criterion!r}")
    if len(estimates) == 0:
        raise FusionError("estimates is empty")
    items = [(np.asarray(m, dtype=float), np.asarray(c, dtype=float)) for m, c in estimates]
    d = items[0][0].shape[0] if items[0][0].ndim == 1 else -1
    for i, (m, c) in enumerate(items):
        _check(i, m, c, d)
    x, p = items[0]
    omegas = [1.0]
    for xb, pb in items[1:]:
        x, p, w = _pair(x, p, xb, pb, criterion)  # type: ignore[arg-type]
        omegas = [o * w for o in omegas] + [1.0 - w]
    return CIResult(np.asarray(x), np.asarray(p), tuple(omegas), str(criterion))
