"""droneswarm.stats: scipy.stats' chi-squared quantile bit for bit, without its import."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import binom, chi2

from droneswarm.stats import binom_logsf, chi2_logsf, chi2_ppf

ROOT = Path(__file__).resolve().parents[1]


@settings(max_examples=2000, deadline=None)
@given(q=st.floats(min_value=0.0, max_value=1.0, allow_nan=False),
       df=st.one_of(st.integers(min_value=1, max_value=2_000_000),
                    st.floats(min_value=1e-3, max_value=1e7, allow_nan=False)))
def test_chi2_ppf_is_scipy_stats_bit_for_bit(q: float, df: float) -> None:
    mine, theirs = chi2_ppf(q, df), float(chi2.ppf(q, df))
    assert mine == theirs or (math.isnan(mine) and math.isnan(theirs)), (q, df, mine, theirs)


def test_chi2_ppf_at_the_gates_and_outside_its_domain() -> None:
    for q in (0.5, 0.95, 0.99, 0.997, 0.999, 1e-3, 1 - 1e-12):
        for df in (1, 2, 3, 6, 117981):
            assert chi2_ppf(q, df) == float(chi2.ppf(q, df))
    assert round(chi2_ppf(0.997, 3), 2) == 13.93
    assert chi2_ppf(0.0, 3) == 0.0 and chi2_ppf(1.0, 3) == math.inf
    for q, df in ((-0.1, 3), (1.1, 3), (math.nan, 3), (0.5, 0), (0.5, -1), (0.5, math.nan)):
        assert math.isnan(chi2_ppf(q, df)) and math.isnan(float(chi2.ppf(q, df)))


def test_the_log_tails_are_scipy_stats_own_where_the_ufuncs_underflow() -> None:
    x = np.array([2000.0, 5000.0, 1e5, np.inf])
    f = np.array([3.0, 6.0, 3.0, 3.0])
    assert np.array_equal(chi2_logsf(x, f), chi2.logsf(x, f))
    k = np.array([300.0, 900.0, 999.0])
    n = np.array([1000.0, 1000.0, 1000.0])
    assert np.array_equal(binom_logsf(k, n, 0.05), binom.logsf(k, n, 0.05))


def test_building_a_world_does_not_import_scipy_stats() -> None:
    """What the module is for: scipy.stats is 0.3 s of every process start."""
    code = ("import sys, droneswarm.jobs.replay, droneswarm.jobs.fly, droneswarm.fusion, "
            "droneswarm.mapping; print('scipy.stats' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, timeout=120, check=True)
    assert out.stdout.strip() == "False"
