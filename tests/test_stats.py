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


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.array_equal(a, b, equal_nan=True))


@settings(max_examples=1000, deadline=None)
@given(x=st.lists(st.one_of(st.floats(min_value=-10.0, max_value=1e6),
                            st.sampled_from([0.0, np.inf, np.nan])), min_size=1, max_size=8),
       df=st.one_of(st.integers(min_value=1, max_value=100_000).map(float),
                    st.floats(min_value=1e-2, max_value=1e5), st.sampled_from([0.0, -1.0])))
def test_chi2_logsf_is_scipy_stats_bit_for_bit(x: list[float], df: float) -> None:
    xs = np.array(x)
    assert _same(chi2_logsf(xs, np.full(len(xs), df)), chi2.logsf(xs, df))


@settings(max_examples=1000, deadline=None)
@given(k=st.lists(st.integers(min_value=-5, max_value=3000), min_size=1, max_size=8),
       n=st.integers(min_value=0, max_value=2000),
       p=st.sampled_from([0.0, 0.001, 0.01, 0.05, 0.1, 0.5, 1.0]))
def test_binom_logsf_is_scipy_stats_bit_for_bit(k: list[int], n: int, p: float) -> None:
    ks = np.array(k, dtype=float)
    assert _same(binom_logsf(ks, np.full(len(ks), float(n)), p), binom.logsf(ks, n, p))


def test_the_log_tails_where_the_ufuncs_underflow_and_outside_their_domain() -> None:
    """The trust tests' fallback region (the survival function below 1e-300)."""
    x = np.array([2000.0, 5000.0, 1e5, np.inf, 1.0])
    f = np.array([3.0, 6.0, 3.0, 3.0, 3.0])
    assert _same(chi2_logsf(x, f), chi2.logsf(x, f))
    k = np.array([300.0, 900.0, 999.0, 2.5])
    n = np.full(4, 1000.0)
    assert _same(binom_logsf(k, n, 0.05), binom.logsf(k, n, 0.05))
    assert np.isnan(binom_logsf(np.array([3.0]), np.array([10.5]), 0.05)).all()
    assert np.isnan(binom_logsf(np.array([3.0]), np.array([10.0]), 1.5)).all()


def test_without_the_ufunc_binom_logsf_asks_scipy_stats(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """An older scipy keeps binom's ufunc under scipy.stats: the same values from there."""
    import droneswarm.stats as S

    monkeypatch.setattr(S, "_binom_sf", None)
    k, n = np.array([-1.0, 3.0, 900.0, 1000.0]), np.full(4, 1000.0)
    assert _same(S.binom_logsf(k, n, 0.05), binom.logsf(k, n, 0.05))


def test_building_a_world_does_not_import_scipy_stats() -> None:
    """What the module is for: scipy.stats is 0.3-0.5 s of a process start, or of the
    world version that first needs a log tail (a 550 ms version at 64 drones)."""
    code = ("import sys, numpy as np, droneswarm.jobs.replay, droneswarm.jobs.fly, "
            "droneswarm.fusion, droneswarm.mapping\n"
            "from droneswarm.stats import binom_logsf, chi2_logsf\n"
            "binom_logsf(np.array([900.0]), np.array([1000.0]), 0.05)\n"
            "chi2_logsf(np.array([5000.0]), np.array([3.0]))\n"
            "print('scipy.stats' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, timeout=120, check=True)
    assert out.stdout.strip() == "False"
