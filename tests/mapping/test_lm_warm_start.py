"""A merge's LM solves start at the damping the last one ended at (never below GTSAM's
default), so a round does not climb from 1e-5 again: on cubicle that climb was 8
factorisations a round. The merge stays a function of its input."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from bench_module import load_bench

import droneswarm.mapping.merger as merger
from droneswarm.mapping import MapMerger, read_g2o
from droneswarm.mapping.g2o import PoseGraphData
from droneswarm.mapping.solver import LAMBDA_INITIAL, SolveOutcome


def _slice(shared_data: Path, name: str, n_poses: int) -> PoseGraphData:
    path = shared_data / "posegraph" / f"{name}.g2o"
    if not path.is_file():
        pytest.skip(f"{path} is missing (set DRONESWARM_SHARED_DATA)")
    d = read_g2o(path, strict=False)
    return PoseGraphData(dim=d.dim, poses={i: d.poses[i] for i in range(n_poses)},
                         edges=[e for e in d.edges if e[0] < n_poses and e[1] < n_poses])


def test_each_solve_starts_where_the_last_one_ended(shared_data: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    bench = load_bench()
    sp = bench.split(_slice(shared_data, "torus3D", 1500), 3, 0.5, seed=0)
    calls: list[tuple[float, float]] = []  # (damping it started at, where it ended)
    real_round, real_full = merger.solve_lm_round, merger.solve_lm

    def spy_round(graph, initial, config, max_iterations, lam=LAMBDA_INITIAL
                  ) -> SolveOutcome:  # type: ignore[no-untyped-def]
        out = real_round(graph, initial, config, max_iterations, lam)
        calls.append((lam, out.lm_lambda))
        return out

    def spy_full(graph, initial, config, dim=None, lam=LAMBDA_INITIAL
                 ) -> SolveOutcome:  # type: ignore[no-untyped-def]
        out = real_full(graph, initial, config, dim, lam)
        calls.append((lam, out.lm_lambda))
        return out

    monkeypatch.setattr(merger, "solve_lm_round", spy_round)
    monkeypatch.setattr(merger, "solve_lm", spy_full)
    m = MapMerger(dataclasses.replace(bench.bench_config(2)))
    for s in sp.submaps:
        m.add_submap(s)
    a = m.optimize(incremental=False)
    assert a.converged, a.message
    first = list(calls)
    assert len(first) >= 3 and first[0][0] == LAMBDA_INITIAL
    assert all(lam >= LAMBDA_INITIAL for lam, _ in first)
    assert any(lam > LAMBDA_INITIAL for lam, _ in first), first  # some round carried one
    calls.clear()
    b = m.optimize(incremental=False)  # reset per merge: the same solves, the same bits
    assert calls == first
    for d in a.keyframe_poses_world:
        assert np.array_equal(a.keyframe_poses_world[d], b.keyframe_poses_world[d])
