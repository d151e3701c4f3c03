"""Closures that only hold together as a group: the DCS probe of rejected closures, and
verification rounds cut short of convergence, on a slice of manhattan (M3500's graph
with its anisotropic information: many closures know one direction to a millimetre)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from bench_module import load_bench

from droneswarm.mapping import MapMerger, MergeResult, read_g2o
from droneswarm.mapping.g2o import PoseGraphData

N_POSES = 800


@pytest.fixture(scope="module")
def ref(manhattan_slice) -> np.ndarray:
    return load_bench().reference(manhattan_slice)[0]


@pytest.fixture(scope="module")
def manhattan_slice(shared_data: Path) -> PoseGraphData:
    path = shared_data / "posegraph" / "manhattan.g2o"
    if not path.is_file():
        pytest.skip(f"{path} is missing (set DRONESWARM_SHARED_DATA)")
    d = read_g2o(path, strict=False)
    return PoseGraphData(dim=2, poses={i: d.poses[i] for i in range(N_POSES)},
                         edges=[e for e in d.edges if e[0] < N_POSES and e[1] < N_POSES])


PROBE = {"probe_rounds": 3}  # off by default (see MappingConfig.probe_rounds)


def _merge(bench, sp, **overrides: object) -> MergeResult:
    m = MapMerger(dataclasses.replace(bench.bench_config(2), **{**PROBE, **overrides}))
    for s in sp.submaps:
        m.add_submap(s)
    return m.optimize(incremental=False)


def _score(bench, r: MergeResult, sp, ref: np.ndarray) -> tuple[float, float, float]:
    est = np.concatenate([r.keyframe_poses_world[i] for i in range(len(sp.submaps))])
    rejected = {("closure", c.drone_id, c.item) for c in r.rejected()}
    return (bench.ate_m(est, ref, 2), *bench.pr(rejected, sp.outliers))


@pytest.mark.parametrize("p", [0.0, 0.5, 0.9])
def test_the_probe_brings_back_closures_that_only_hold_together(manhattan_slice, ref,
                                                               p) -> None:
    bench = load_bench()
    sp = bench.split(manhattan_slice, 3, p, seed=3)
    r = _merge(bench, sp)
    assert r.converged, r.message
    ate, precision, recall = _score(bench, r, sp, ref)
    assert ate < 0.01 and precision >= 0.99 and recall >= 0.999, (ate, precision, recall)
    without = _merge(bench, sp, probe_rounds=0)  # the probe is what makes the difference
    ate0, precision0, _ = _score(bench, without, sp, ref)
    assert ate0 > 0.03 and precision0 < precision, (ate0, precision0)


def test_the_probe_and_the_rounds_are_a_function_of_the_input(manhattan_slice) -> None:
    bench = load_bench()
    sp = bench.split(manhattan_slice, 3, 0.7, seed=5)
    a = _merge(bench, sp)
    m = MapMerger(dataclasses.replace(bench.bench_config(2), **PROBE))
    for s in reversed(sp.submaps):  # another arrival order
        m.add_submap(s)
    b = m.optimize(incremental=False)
    assert [(c.drone_id, c.item, c.status) for c in a.constraints] == [
        (c.drone_id, c.item, c.status) for c in b.constraints]
    for d in a.keyframe_poses_world:
        assert np.array_equal(a.keyframe_poses_world[d], b.keyframe_poses_world[d])


@pytest.mark.parametrize("cap", [5, 100])  # the default, and rounds solved out in full
def test_rounds_cut_short_still_settle_on_a_converged_solve(manhattan_slice, ref,
                                                            cap) -> None:
    bench = load_bench()
    sp = bench.split(manhattan_slice, 3, 0.5, seed=3)
    m = MapMerger(dataclasses.replace(bench.bench_config(2), lm_round_iterations=cap, **PROBE))
    for s in sp.submaps:
        m.add_submap(s)
    r = m.optimize(incremental=False)
    assert r.converged, r.message
    ate, precision, recall = _score(bench, r, sp, ref)
    assert ate < 0.01 and precision >= 0.99 and recall >= 0.999, (ate, precision, recall)
    gate = m._last_problem.gate_pose  # the accepted set passes its gate at the answer
    accepted = [c for c in r.constraints if c.kind == "closure" and c.status == "accepted"]
    assert accepted and max(c.chi2 for c in accepted) < gate
