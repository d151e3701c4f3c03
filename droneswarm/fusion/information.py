"""The information-form algebra and the 1/K law.

Y = P^-1, y = P^-1 x; independent estimates fuse by summing (Y, y); the estimate comes
back by solving Y x = y (Cholesky), never by inverting when a solve will do. K
independent observations of equal variance sigma^2 fuse to sigma^2 / K, so reaching a
target standard deviation takes ceil((sigma / target)^2) of them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy.linalg import cho_factor, cho_solve

from droneswarm.fusion.errors import FusionError


def to_information(mean: np.ndarray, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(mean (d,), cov (d, d)) -> (Y (d, d), y (d,))."""
    c = cho_factor(np.asarray(cov, dtype=float))
    y_mat = cho_solve(c, np.eye(len(mean)))
    y_mat = (y_mat + y_mat.T) / 2.0
    return y_mat, y_mat @ np.asarray(mean, dtype=float)


def from_information(y_mat: np.ndarray, y_vec: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(Y (d, d), y (d,)) -> (mean (d,), cov (d, d)); the mean by a Cholesky solve."""
    try:
        c = cho_factor(np.asarray(y_mat, dtype=float))
    except np.linalg.LinAlgError as exc:
        raise FusionError("information matrix Y is not positive definite") from exc
    mean = cho_solve(c, np.asarray(y_vec, dtype=float))
    cov = cho_solve(c, np.eye(len(y_vec)))
    return mean, (cov + cov.T) / 2.0


def fuse_information(parts: Sequence[tuple[np.ndarray, np.ndarray]],
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Sum of [(Y, y), ...], exactly rounded per element (math.fsum): order-independent."""
    if not parts:
        raise FusionError("nothing to fuse")
    ys = np.stack([np.asarray(p[0], dtype=float) for p in parts])
    vs = np.stack([np.asarray(p[1], dtype=float) for p in parts])
    y_mat = np.array([[math.fsum(ys[:, i, j].tolist()) for j in range(ys.shape[2])]
                      for i in range(ys.shape[1])])
    y_vec = np.array([math.fsum(vs[:, i].tolist()) for i in range(vs.shape[1])])
    return y_mat, y_vec


def fused_std(sigma: float, k: int) -> float:
    """Std of the fusion of k independent observations of std sigma: sigma / sqrt(k)."""
    if k < 1:
        raise FusionError(f"k must be >= 1, got {k}")
    return sigma / math.sqrt(k)


def drones_needed_for_std(sigma_single_m: float, target_std_m: float) -> int:
    """How many independent equal-std observations reach target_std_m: ceil((s/t)^2)."""
    if not (math.isfinite(sigma_single_m) and sigma_single_m > 0):
        raise FusionError(f"sigma_single_m must be finite and > 0, got {sigma_single_m!r}")
    if not (math.isfinite(target_std_m) and target_std_m > 0):
        raise FusionError(f"target_std_m must be finite and > 0, got {target_std_m!r}")
    ratio = (sigma_single_m / target_std_m) ** 2
    k = math.ceil(ratio - 1e-9 * ratio)
    return max(1, k)
