"""The batch answer's second start (mapping.solver.chordal_second_start, MapMerger._strain):
a converged estimate whose odometry is strained over the gate is solved again from a
chordal start of the same graph, and the lower error kept."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import gtsam
import numpy as np
import pytest
from bench_module import load_bench, merger_of
from hypothesis import given, settings
from hypothesis import strategies as st
from test_probe import _graph

from droneswarm.errors import ConfigError
from droneswarm.mapping import MappingConfig
from droneswarm.mapping import factors as F
from droneswarm.mapping.g2o import PoseGraphData
from droneswarm.mapping.solver import chordal_second_start, solve_lm

N = 24
R_M = 10.0


@pytest.fixture(scope="module")
def manhattan_600(shared_data: Path) -> PoseGraphData:
    """manhattan's first 600 poses and the edges among them."""
    return _graph(shared_data, "manhattan", 600)


def _ring(winding: int, seed: int = 0) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values,
                                                list[gtsam.Pose2]]:
    """A loop of N poses closed by odometry, and a start whose headings wind `winding`
    extra turns around it: LM from there stays wound (a local minimum)."""
    rng = np.random.default_rng(seed)
    truth = [gtsam.Pose2(R_M * math.cos(2 * math.pi * i / N), R_M * math.sin(2 * math.pi * i / N),
                         2 * math.pi * i / N + math.pi / 2) for i in range(N)]
    g = gtsam.NonlinearFactorGraph()
    g.add(gtsam.PriorFactorPose2(0, truth[0], gtsam.noiseModel.Isotropic.Sigma(3, 1e-3)))
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([0.05, 0.05, 0.01]))
    for i in range(N):
        j = (i + 1) % N
        g.add(gtsam.BetweenFactorPose2(i, j, truth[i].between(truth[j]), noise))
    v = gtsam.Values()
    for i in range(N):
        t = truth[i]
        dx, dy = rng.normal(0.0, 0.2, 2)
        v.insert(i, gtsam.Pose2(t.x() + dx, t.y() + dy,
                                t.theta() + 2 * math.pi * winding * i / N))
    return g, v, truth


def test_a_wound_loop_is_solved_from_a_chordal_start() -> None:
    g, v, truth = _ring(1)
    cfg = MappingConfig()
    first = solve_lm(g, v, cfg)
    assert first.converged and first.error > 100.0, first.error  # the local minimum
    second = chordal_second_start(g, first.values, first.error, 2, cfg)
    assert second is not None and second.values is not None
    assert second.converged and second.error < 1e-6, second.message
    assert "chordal start" in second.message
    for i in range(N):
        got = second.values.atPose2(i)
        assert math.hypot(got.x() - truth[i].x(), got.y() - truth[i].y()) < 1e-6


@settings(max_examples=25, deadline=None, derandomize=True)
@given(winding=st.integers(-2, 2), seed=st.integers(0, 2**16))
def test_the_second_start_is_kept_only_when_it_is_lower(winding: int, seed: int) -> None:
    g, v, _ = _ring(winding, seed)
    cfg = MappingConfig()
    first = solve_lm(g, v, cfg)
    assert first.values is not None
    second = chordal_second_start(g, first.values, first.error, 2, cfg)
    if second is not None:
        assert second.error < first.error - cfg.second_start_margin * max(first.error, 1.0)
    if winding != 0:  # LM stays wound; the chordal start is not
        assert first.error > 100.0
        assert second is not None and second.error < 1e-6, (first.error, second)
    else:  # LM from a start without winding is the optimum: nothing to replace
        assert second is None, (first.error, second.error)


def test_at_the_optimum_there_is_no_second_answer() -> None:
    g, _, truth = _ring(0)
    v = gtsam.Values()
    for i, t in enumerate(truth):
        v.insert(i, t)
    assert chordal_second_start(g, v, float(g.error(v)), 2, MappingConfig()) is None


def test_a_graph_with_other_factors_is_left_alone() -> None:
    g, v, _ = _ring(1)
    first = solve_lm(g, v, MappingConfig())
    assert first.values is not None

    def zero(this: gtsam.CustomFactor, values: gtsam.Values, jac: list | None) -> np.ndarray:
        if jac is not None:
            jac[0] = np.zeros((1, 3))
        return np.zeros(1)

    g.add(gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(1), [0], zero))
    assert chordal_second_start(g, first.values, first.error, 2, MappingConfig()) is None


def test_second_start_margin_is_checked() -> None:
    for bad in (0.0, 1.0, -0.1, float("nan")):
        with pytest.raises(ConfigError, match="second_start_margin"):
            MappingConfig(second_start_margin=bad)


def test_the_strain_is_the_worst_trusted_edge_over_the_gate(
        manhattan_600: PoseGraphData) -> None:
    data = manhattan_600
    bench = load_bench()
    sp = bench.split(data, 3, 0.0, seed=0)
    m = merger_of(sp, dataclasses.replace(bench.bench_config(2)))
    p = m.problem()
    accepted = set(p.initial_accepted)
    est = p.initial_values(accepted)
    from droneswarm.mapping import merger as merger_mod

    wanted, _ = merger_mod._factors_and_values(p, accepted, est, "none")
    calm = m._strain(p, wanted, est)
    # one keyframe of drone 1 moved by 30 m: its odometry edges are strained, no other
    key = F.pose_key(1, 50)
    moved = gtsam.Values(est)
    pose = est.atPose2(key)
    moved.update(key, gtsam.Pose2(pose.x() + 30.0, pose.y(), pose.theta()))
    strained = m._strain(p, wanted, moved)
    assert strained is not None
    fid, chi2 = strained
    assert fid[0] == "edge" and fid[1] == 1, fid
    e = fid[2]
    dd = p.data[1]
    assert 50 in (int(dd.e_from[e]), int(dd.e_to[e]))
    assert chi2 > p.gate_pose and (calm is None or chi2 > 100 * calm[1])


def test_a_set_decided_in_another_basin_is_verified_again(
        manhattan_600: PoseGraphData) -> None:
    """After a second start is kept, closures rejected at the old estimate that pass at the
    new one come back, banned ones stay out, and no outlier gets in (manhattan's first 600
    poses, K=3 p 0.3: the merge's own accepted set with five true closures taken out)."""
    from droneswarm.mapping import merger as merger_mod

    bench = load_bench()
    sp = bench.split(manhattan_600, 3, 0.3, seed=0)
    m = merger_of(sp, bench.bench_config(2))
    r = m.optimize(incremental=False)
    p = m._last_problem
    kept = {("closure", c.drone_id, c.item) for c in r.constraints
            if c.kind == "closure" and c.status == "accepted"}
    wanted, initial = merger_mod._factors_and_values(p, kept, None, "none")
    solved = solve_lm(merger_mod._graph_of(wanted), initial, m.config)
    assert solved.values is not None and solved.converged
    settled, _ = p.verify(solved.values, adaptive=True)
    true = sorted(c for c in settled if c[0] == "closure" and c not in sp.outliers)
    assert len(true) > 20
    taken, banned = set(true[:5]), {true[5]}
    start = settled - taken - banned
    accepted, outcome, _ = m._reverify(p, start, banned, solved, solved.values)
    assert taken <= accepted, sorted(taken - accepted)
    assert not banned & accepted
    assert not accepted & sp.outliers
    assert outcome.converged
