"""bench/reference_check.py: a wrong decision the reference does not decide is said so.

Held-out graphs of gtsam's Data folder (issue 13): pose3example's closures contradict its
stated information (10,000 on every edge, reference cost 18,853), noisyToyGraph states
1 m / 1 rad, within which a random closure fits. A wrong decision the stated covariances do
decide (plain LM keeping pose2example's random closures) is not excused.
"""

from __future__ import annotations

import sys

import numpy as np
import pytest
from bench_module import ROOT, load_bench, merge_and_score

from droneswarm.mapping import MappingConfig, read_g2o

sys.path.insert(0, str(ROOT))
from bench.reference_check import ReferenceModel  # noqa: E402


def _cell(name: str, k: int, p: float, seed: int):
    bench = load_bench()
    data = read_g2o(bench.gtsam_data(name))
    ref = bench.reference(data)[0]
    sp = bench.split(data, k, p, seed)
    return bench, data, ref, sp, ReferenceModel(data, ref, MappingConfig().chi2_quantile)


@pytest.mark.parametrize("k", [3, 5])
def test_a_true_closure_the_file_contradicts_is_ambiguous(k: int) -> None:
    bench, data, ref, sp, model = _cell("pose3example.txt", k, 0.0, 0)
    scored = merge_and_score(bench, sp, ref, k, 3)
    assert scored.rejected and not sp.outliers  # a true closure rejected, no outliers
    v = model.judge(sp.submaps, sp.bounds, sp.outliers, scored.rejected)
    assert v.ambiguous and not v.accepted_out
    assert all(chi > 100 * model.gate for _, chi in v.rejected_true)
    assert "true closure(s) rejected" in v.describe()


def test_an_injected_closure_within_the_stated_noise_is_ambiguous() -> None:
    bench, data, ref, sp, model = _cell("noisyToyGraph.txt", 3, 0.3, 1)
    scored = merge_and_score(bench, sp, ref, 3, 2)
    assert scored.recall == 0.0 and scored.ate_m > 0.5  # the miss it explains
    v = model.judge(sp.submaps, sp.bounds, sp.outliers, scored.rejected)
    assert v.ambiguous and [c for c, _ in v.accepted_out] == sorted(sp.outliers)
    assert all(chi < model.gate for _, chi in v.accepted_out)


def test_a_decidable_miss_is_not_excused() -> None:
    bench, data, ref, sp, model = _cell("pose2example.txt", 3, 0.5, 1)
    lm, rejected, _ = bench.run_baseline("lm", sp, 2)  # plain LM keeps every closure
    assert bench.ate_m(lm, ref, 2) > 0.1 and not rejected
    v = model.judge(sp.submaps, sp.bounds, sp.outliers, rejected)
    assert v.n_wrong == len(sp.outliers) and not v.ambiguous
    assert all(chi > model.gate for _, chi in v.accepted_out)
    right = model.judge(sp.submaps, sp.bounds, sp.outliers, set(sp.outliers))
    assert right.n_wrong == 0 and not right.ambiguous  # nothing wrong: nothing to excuse


def test_the_ate_of_an_estimate_the_file_cannot_tell_from_the_reference_is_undecided() -> None:
    """ReferenceModel.chi2_excess: 0 at the reference and at any rigid motion of it (the
    gauge), chi2(1, 0.99) or more for a pose the file's edges hold being moved; the ATE
    column's 'ate?' (Run.ate_undecided) rests on it (ais2klinik: 22 m from the reference
    at an excess of 0.02)."""
    bench, data, ref, sp, model = _cell("pose2example.txt", 3, 0.0, 0)
    assert abs(model.chi2_excess(ref)) < 1e-6
    moved = bench.random_transform(np.random.default_rng(3), 2, 50.0)
    assert abs(model.chi2_excess(np.einsum("ij,njk->nik", moved, ref))) < 1e-6
    bent = ref.copy()
    bent[len(ref) // 2, :2, 3] += 1.0  # one pose a metre off
    assert model.chi2_excess(bent) > 10 * bench.UNDECIDED_CHI2
    nan = ref.copy()
    nan[3, 0, 3] = float("nan")
    assert model.chi2_excess(nan) == float("inf")
    def run(excess: float):
        return bench.Run(0.2, 1.0, 1.0, 0.0, 0.0, True, None, excess)  # 0.2 m of ATE

    assert run(model.chi2_excess(ref)).ate_undecided
    assert not run(model.chi2_excess(bent)).ate_undecided  # over 0.05 m and decided: a miss
    assert not run(model.chi2_excess(nan)).ate_undecided
    r = bench.Run(0.2, 1.0, 1.0, 0.0, 0.0, True, None, 0.5)
    assert r.ate_undecided
    assert not bench.Run(0.01, 1.0, 1.0, 0.0, 0.0, True, None, 0.5).ate_undecided  # no miss
