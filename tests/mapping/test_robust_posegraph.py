"""The benchmark protocol on a slice of intel: outlier closures rejected, ATE ~ 0."""

from __future__ import annotations

from pathlib import Path

import pytest
from bench_module import load_bench, merge_and_score

from droneswarm.mapping import read_g2o
from droneswarm.mapping.g2o import PoseGraphData


@pytest.fixture(scope="module")
def intel_slice(shared_data: Path) -> PoseGraphData:
    path = shared_data / "posegraph" / "intel.g2o"
    if not path.is_file():
        pytest.skip(f"{path} is missing (set DRONESWARM_SHARED_DATA)")
    d = read_g2o(path)
    n = 700
    return PoseGraphData(dim=2, poses={i: d.poses[i] for i in range(n)},
                         edges=[e for e in d.edges if e[0] < n and e[1] < n])


@pytest.mark.parametrize("k, p", [(3, 0.0), (3, 0.7), (5, 0.5)])
def test_outliers_rejected_and_optimum_recovered(intel_slice, k, p) -> None:
    bench = load_bench()
    ref = bench.reference(intel_slice)[0]
    sp = bench.split(intel_slice, k, p, seed=3)
    ate_m, precision, recall, r, rejected = merge_and_score(bench, sp, ref, k, 2)
    assert ate_m < 0.05
    assert precision >= 0.99 and recall >= 0.999, (precision, recall)
    per_drone = sum(r.rejected_closures_per_drone.values())
    assert per_drone == len(rejected)


def test_plain_lm_is_ruined_by_the_same_outliers(intel_slice) -> None:
    bench = load_bench()
    ref = bench.reference(intel_slice)[0]
    sp = bench.split(intel_slice, 3, 0.5, seed=3)
    est, rejected, _ = bench.run_baseline("lm", sp, 2)
    assert bench.ate_m(est, ref, 2) > 0.5 and not rejected
