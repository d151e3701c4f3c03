"""The benchmark protocol on a held-out graph (issue 13): pose3example-grid from gtsam's
Data folder, which nobody tuned the merge on, split among robots with seeded outliers."""

from __future__ import annotations

import argparse

import pytest
from bench_module import load_bench, merge_and_score

from droneswarm.mapping import read_g2o


@pytest.mark.parametrize("k, p, seed", [(3, 0.5, 0), (5, 0.7, 1)])
def test_heldout_grid_merged_to_the_outlier_free_optimum(k: int, p: float, seed: int) -> None:
    bench = load_bench()
    data = read_g2o(bench.gtsam_data("pose3example-grid.txt"))
    assert data.dim == 3 and len(data.poses) == 27
    ref = bench.reference(data)[0]
    sp = bench.split(data, k, p, seed)
    assert sp.outliers  # the seeded outliers are there to be rejected
    ate_m, precision, recall, _, _ = merge_and_score(bench, sp, ref, k, 3)
    assert ate_m <= 0.05
    assert precision >= 0.99 and recall >= 0.999, (precision, recall)
    lm, _, _ = bench.run_baseline("lm", sp, 3)  # the same outliers do matter
    assert bench.ate_m(lm, ref, 3) > 0.5


def test_gtsam_data_names_resolve_or_say_what_is_there() -> None:
    bench = load_bench()
    assert bench.gtsam_data("w100.graph").is_file()
    with pytest.raises(argparse.ArgumentTypeError, match=r"'nope.g2o': not in .*w100\.graph"):
        bench.gtsam_data("nope.g2o")


def test_growing_at_the_consensus_scale_keeps_w100s_outliers_out() -> None:
    # w100 states 1 m / 1 rad per step where its residuals say 20-30x less: grown at the
    # nominal gate the merge takes outliers in and bends to fit them (the held-out miss);
    # `grow_gate_calibrated` grows at the scale the consensus set shows (opt-in: not yet
    # checked on every shared graph). Both without the own-scale gates (on by default),
    # which keep these outliers out on their own (tests/mapping/test_own_scale.py)
    bench = load_bench()
    data = read_g2o(bench.gtsam_data("w100.graph"))
    ref = bench.reference(data)[0]
    sp = bench.split(data, 3, 0.3, 0)
    bench.OVERRIDES["own_scale_gates"] = False
    try:
        nominal = merge_and_score(bench, sp, ref, 3, 2)
        bench.OVERRIDES["grow_gate_calibrated"] = True
        grown = merge_and_score(bench, sp, ref, 3, 2)
    finally:
        bench.OVERRIDES.pop("grow_gate_calibrated", None)
        del bench.OVERRIDES["own_scale_gates"]
    assert nominal.ate_m > 0.5 and nominal.recall < 0.95
    assert grown.ate_m <= 0.05 and grown.precision >= 0.99 and grown.recall >= 0.999
