"""Seeded synthetic contributions shared by the fusion tests."""

from __future__ import annotations

import numpy as np

from droneswarm.fusion import Contribution


def random_cov(rng: np.random.Generator, scale: float = 1.0) -> np.ndarray:
    a = rng.normal(size=(3, 3)) * 0.3
    return scale * (a @ a.T + np.diag(rng.uniform(0.2, 1.5, 3)))


def landmark_stream(seed: int, n_sources: int = 4, per_source: int = 6,
                    keys: tuple[object, ...] = (("tag", 1), ("tag", 2)),
                    liar: bool = True) -> list[Contribution]:
    """Honest sources 1..n observing each key around its truth; a liar source "liar"."""
    rng = np.random.default_rng(seed)
    truths = {k: rng.uniform(-20, 20, 3) for k in keys}
    out: list[Contribution] = []
    for s in range(1, n_sources + 1):
        for q in range(per_source):
            k = keys[q % len(keys)]
            p = random_cov(rng)
            z = rng.multivariate_normal(truths[k], p)
            out.append(Contribution.from_mean_cov(s, q, 1000 * q, k, z, p))
    if liar:
        for q in range(per_source):
            k = keys[q % len(keys)]
            p = np.eye(3) * 0.01
            out.append(Contribution.from_mean_cov("liar", q, 1000 * q, k,
                                                  truths[k] + [8.0, 0.0, 0.0], p))
    return out
