"""Consistency: over 200 seeded Monte-Carlo runs the average NEES of the fused (gated)
landmark lies inside the 95% chi-squared bounds."""

from __future__ import annotations

import numpy as np
from scipy.stats import chi2

from droneswarm.fusion import Contribution, Ledger


def test_average_nees_inside_95_percent_bounds() -> None:
    runs, values = 200, []
    for run in range(runs):
        rng = np.random.default_rng(10_000 + run)
        truth = rng.uniform(-10, 10, 3)
        ledger = Ledger()
        cs = []
        for s in range(8):
            a = rng.normal(size=(3, 3)) * 0.4
            cov = a @ a.T + np.diag(rng.uniform(0.1, 1.0, 3))
            cs.append(Contribution.from_mean_cov(s, 0, 0, "lm",
                                                 rng.multivariate_normal(truth, cov), cov))
        ledger.add_many(cs)
        b = ledger.belief("lm")
        e = b.mean - truth
        values.append(float(e @ np.linalg.solve(b.cov, e)))
    avg = float(np.mean(values))
    assert chi2.ppf(0.025, 3 * runs) / runs <= avg <= chi2.ppf(0.975, 3 * runs) / runs
