"""The residual scale learnt from the drones' own graphs (droneswarm.mapping.own_scale) and
the gates it tightens (MappingConfig.own_scale_gates): outliers cannot reach it, it keeps
them out of graphs whose covariances overstate the noise, and where the stated
covariances are right, or the own evidence is thin, nothing changes."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from bench_module import load_bench, merge_and_score
from hypothesis import given, settings
from hypothesis import strategies as st
from loose_graph import loose_grid_graph

from droneswarm.errors import ConfigError, DroneswarmError
from droneswarm.mapping import MapMerger, MappingConfig, read_g2o
from droneswarm.mapping.g2o import PoseGraphData
from droneswarm.mapping.own_scale import own_edge_chi2, own_scale
from droneswarm.mapping.problem import MergeProblem
from droneswarm.mapping.store import DroneStore


def _with(bench: Any, **overrides: object) -> None:
    bench.OVERRIDES.clear()
    bench.OVERRIDES.update(overrides)


def _problem(bench: Any, sp: Any, **overrides: object) -> MergeProblem:
    _with(bench, **overrides)
    try:
        m = MapMerger(bench.bench_config(2))
        for s in sp.submaps:
            m.add_submap(s)
        return m.problem()
    finally:
        bench.OVERRIDES.clear()


def _merge(bench: Any, sp: Any, ref: np.ndarray, k: int, **overrides: object) -> Any:
    _with(bench, **overrides)
    try:
        return merge_and_score(bench, sp, ref, k, 2)
    finally:
        bench.OVERRIDES.clear()


@pytest.mark.parametrize("p, seed", [(0.7, 0), (0.5, 1)])
def test_own_scale_keeps_outliers_out_of_a_loosely_stated_graph(p: float, seed: int) -> None:
    # covariances stated 400x (sigma 20x) too loose: the nominal gates let random
    # inter-robot closures in and the map bends to them (without the data snooping of the
    # settled set, which takes some of them back out: tests/mapping/test_snoop.py)
    bench = load_bench()
    data = loose_grid_graph(seed)
    ref = bench.reference(data)[0]
    sp = bench.split(data, 3, p, seed)
    stated = _merge(bench, sp, ref, 3, own_scale_gates=False, snoop_rounds=0)
    assert stated.ate_m > 0.1 and stated.recall < 0.995, (stated.ate_m, stated.recall)
    learnt = _merge(bench, sp, ref, 3, own_scale_gates=True)
    assert learnt.ate_m <= 0.05
    assert learnt.precision >= 0.99 and learnt.recall >= 0.999, (learnt.precision,
                                                                  learnt.recall)
    own = _problem(bench, sp, own_scale_gates=True).own
    assert own.applied and 1 / 400 * 0.5 < own.s2_hat < 1 / 400 * 2.0, own
    assert "variance factor" in learnt.result.message  # the merge says what it used


def test_right_covariances_change_nothing() -> None:
    # stated = true noise: the upper bound of the variance factor is above 1, the factor
    # stays 1 and the merge is the same, bit for bit
    bench = load_bench()
    data = loose_grid_graph(2, stated_factor=1.0)
    ref = bench.reference(data)[0]
    sp = bench.split(data, 3, 0.5, 2)
    own = _problem(bench, sp, own_scale_gates=True).own
    assert own.dof > 100 and 0.7 < own.s2_hat < 1.3 and own.factor == 1.0, own
    off = _merge(bench, sp, ref, 3, own_scale_gates=False)
    on = _merge(bench, sp, ref, 3, own_scale_gates=True)
    assert on.rejected == off.rejected
    for d, poses in off.result.keyframe_poses_world.items():
        np.testing.assert_array_equal(on.result.keyframe_poses_world[d], poses)


def _keep_own_closures(data: PoseGraphData, k: int, keep: int) -> PoseGraphData:
    """data with only the first `keep` intra-robot closures (split into k robots)."""
    n = len(data.poses)
    bounds = [round(i * n / k) for i in range(k + 1)]
    robot = np.searchsorted(bounds, np.arange(n), side="right") - 1
    edges, kept = [], 0
    for e in data.edges:
        i, j = e[0], e[1]
        if j != i + 1 and robot[i] == robot[j]:
            if kept >= keep:
                continue
            kept += 1
        edges.append(e)
    return PoseGraphData(dim=2, poses=dict(data.poses), edges=edges)


def test_too_little_own_evidence_changes_nothing() -> None:
    # one own closure in the whole fleet (3 dof < own_scale_min_dof): stated covariances
    # kept, the merge the same as without the option, however loose the file states them
    bench = load_bench()
    data = _keep_own_closures(loose_grid_graph(0), 3, 1)
    ref = bench.reference(data)[0]
    sp = bench.split(data, 3, 0.5, 0)
    # (the closures' own scale, pair_scale_gates, would learn one here: test_pair_scale)
    p = _problem(bench, sp, own_scale_gates=True, pair_scale_gates=False)
    assert p.own.dof == 3 and not p.own.applied and p.own.factor == 1.0
    assert "stated covariances kept" in p.own.reason
    assert p.gate_pose == p.gate(p.dof) and p.grow_gates is None
    off = _merge(bench, sp, ref, 3, own_scale_gates=False)
    on = _merge(bench, sp, ref, 3, own_scale_gates=True, pair_scale_gates=False)
    assert on.rejected == off.rejected
    for d, poses in off.result.keyframe_poses_world.items():
        np.testing.assert_array_equal(on.result.keyframe_poses_world[d], poses)


@settings(max_examples=8, deadline=None, derandomize=True)
@given(p=st.sampled_from([0.3, 0.5, 0.7, 0.9]), k=st.sampled_from([3, 5]),
       seed=st.integers(0, 3))
def test_outliers_cannot_reach_the_own_scale(p: float, k: int, seed: int) -> None:
    # the scale is a function of the drones' own graphs: any number of random inter-robot
    # closures (and other random frames per robot) leave it where it is without them
    bench = load_bench()
    data = loose_grid_graph(0, n_poses=90)
    clean = _problem(bench, bench.split(data, k, 0.0, seed), own_scale_gates=True).own
    dirty = _problem(bench, bench.split(data, k, p, seed), own_scale_gates=True).own
    assert dirty.dof == clean.dof and dirty.drones == clean.drones
    assert dirty.s2_hat == pytest.approx(clean.s2_hat, rel=1e-6)
    assert dirty.factor == pytest.approx(clean.factor, rel=1e-6)


@settings(max_examples=10, deadline=None, derandomize=True)
@given(stated=st.floats(1e-2, 1e5), seed=st.integers(0, 5))
def test_the_factor_only_tightens_and_has_a_floor(stated: float, seed: int) -> None:
    # covariances stated too tight (stated < 1) are never loosened; far too loose ones
    # are tightened no further than the floor
    bench = load_bench()
    data = loose_grid_graph(seed, n_poses=60, stated_factor=stated)
    sp = bench.split(data, 3, 0.5, seed)
    p = _problem(bench, sp, own_scale_gates=True, own_scale_floor=1e-3)
    assert 1e-3 <= p.own.factor <= 1.0
    assert p.gate_pose <= p.gate(p.dof)
    if p.own.applied:
        assert p.own.s2_upper >= p.own.s2_hat
        expected = float(np.clip(p.own.s2_upper, 1e-3, 1.0))
        assert p.own.factor == pytest.approx(expected)
    if stated < 1.0:
        assert p.own.factor == 1.0 and p.gate_pose == p.gate(p.dof)


def _store(data: PoseGraphData) -> tuple[dict, dict]:
    bench = load_bench()
    sp = bench.split(data, 1, 0.0, 0)
    st_ = DroneStore()
    st_.apply(sp.submaps[0])
    return st_.drones, {0: st_.drones[0].kf_poses}


def test_a_wrong_own_closure_loosens_never_tightens() -> None:
    # a drone's own closure that is wrong (a bad place recognition) can only raise the
    # variance factor: the gates go back towards the stated ones, not tighter
    data = loose_grid_graph(0, n_poses=80)
    bench = load_bench()
    sp = bench.split(data, 1, 0.0, 0)
    cfg = MappingConfig(gravity_aligned=False, own_scale_gates=True)
    m = MapMerger(cfg)
    m.add_submap(sp.submaps[0])
    good = m.problem().own
    wrong = list(data.edges)
    i, j, rel, cov = wrong[-1]  # the last edge is a closure (odometry comes first)
    assert j != i + 1
    t = np.eye(4)
    t[:2, 3] = [3.0, -2.0]  # 3 stated sigma off: a bad closure, not an absurd one
    wrong[-1] = (i, j, rel @ t, cov)
    sp2 = bench.split(PoseGraphData(dim=2, poses=dict(data.poses), edges=wrong), 1, 0.0, 0)
    m2 = MapMerger(cfg)
    m2.add_submap(sp2.submaps[0])
    bad = m2.problem().own
    assert good.applied and bad.applied
    assert bad.s2_hat > good.s2_hat and bad.factor >= good.factor


def test_redundancy_counts_cycles_and_pieces() -> None:
    # a chain with c closures has c x 3 redundant dof; cut in two pieces (an odometry
    # edge and every closure across it dropped), each piece counts its own cycles
    data = loose_grid_graph(0, n_poses=40, max_closures_per_pose=1)
    n_cl = len(data.edges) - (len(data.poses) - 1)
    assert n_cl >= 3
    drones, local = _store(data)
    chi, dof = own_edge_chi2(drones[0], local[0])
    assert dof == 3 * n_cl and chi.shape == (len(data.edges),)
    cut = [e for e in data.edges if not (e[0] <= 20 < e[1])]
    inside = sum(1 for e in cut if e[1] != e[0] + 1)
    assert 0 < inside < n_cl
    drones2, local2 = _store(PoseGraphData(dim=2, poses=dict(data.poses), edges=cut))
    assert own_edge_chi2(drones2[0], local2[0])[1] == 3 * inside
    own = own_scale(drones, local, min_dof=3 * n_cl + 1, confidence=0.99, floor=1e-4,
                    quantile=MappingConfig().chi2_quantile)
    assert not own.applied and own.factor == 1.0  # one dof short of the minimum


@pytest.mark.parametrize("field, value", [("own_scale_confidence", 1.0),
                                          ("own_scale_confidence", 0.5),
                                          ("own_scale_floor", 0.0),
                                          ("own_scale_floor", 2.0),
                                          ("own_scale_min_dof", 0)])
def test_bad_own_scale_config_is_refused_by_name(field: str, value: float) -> None:
    with pytest.raises(ConfigError, match=field) as info:
        MappingConfig(**{field: value})
    assert isinstance(info.value, DroneswarmError)


def test_w100_grows_at_its_own_scale() -> None:
    # gtsam's w100 (tuned on) states unit information where its own closures show a
    # variance factor of about 0.002: at the stated scale the grow phase takes outliers in
    bench = load_bench()
    data = read_g2o(bench.gtsam_data("w100.graph"))
    ref = bench.reference(data)[0]
    sp = bench.split(data, 3, 0.3, 0)
    stated = _merge(bench, sp, ref, 3, own_scale_gates=False)
    assert stated.ate_m > 0.5 and stated.recall < 0.95
    learnt = _merge(bench, sp, ref, 3, own_scale_gates=True)
    assert learnt.ate_m <= 0.05 and learnt.precision >= 0.99 and learnt.recall >= 0.999
    own = _problem(bench, sp, own_scale_gates=True).own
    assert own.applied and own.dof >= 100 and 1e-3 < own.s2_hat < 4e-3, own


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(0.0, 1e6, allow_nan=False), min_size=1, max_size=300),
       st.sampled_from([0.9, 0.99, 0.9999]))
def test_the_tail_chi2_is_exceeded_by_at_most_the_quantiles_share(
        values: list[float], quantile: float) -> None:
    from droneswarm.mapping.own_scale import tail_chi2

    chi = np.array(values)
    t = tail_chi2(chi, quantile)
    allowed = int(np.floor((1.0 - quantile) * len(chi)))
    assert t in chi
    assert int(np.sum(chi > t)) <= allowed
    assert int(np.sum(chi >= t)) >= min(allowed + 1, len(chi))  # the smallest such value
    assert tail_chi2(np.r_[chi, np.nan, np.inf], quantile) >= t or not np.isfinite(t)


def test_no_gate_is_tightened_below_the_tail_the_own_closures_show(shared_data) -> None:
    """cubicle's first 2,000 poses, K=3, p 0.3: the own closures are far heavier-tailed
    than a Gaussian at their variance factor, and the true inter-robot closures are too:
    with the prune phase's gate learnt from the consensus's median alone, 7 of them are
    rejected (0.010 m); held at the own edges' tail, 2 (0.007 m), and no random closure
    gets in either way."""
    import droneswarm.mapping.own_scale as own_mod

    path = shared_data / "posegraph" / "cubicle.g2o"
    if not path.is_file():
        pytest.skip(f"{path} is missing (set DRONESWARM_SHARED_DATA)")
    bench = load_bench()
    d = read_g2o(path, strict=False, unit_information=True)
    n = 2000
    data = PoseGraphData(dim=3, poses={i: d.poses[i] for i in sorted(d.poses)[:n]},
                         edges=[e for e in d.edges if e[0] < n and e[1] < n])
    ref = bench.reference(data)[0]
    sp = bench.split(data, 3, 0.3, 0)

    def merge() -> tuple[Any, MergeProblem]:
        m = MapMerger(bench.bench_config(3))
        for s in sp.submaps:
            m.add_submap(s)
        r = m.optimize(incremental=False)
        assert r.converged, r.message
        return r, m._last_problem

    def decided(r: Any) -> tuple[float, set, set]:
        est = np.concatenate([r.keyframe_poses_world[i] for i in range(3)])
        rej = {("closure", c.drone_id, c.item) for c in r.rejected()}
        return float(bench.ate_m(est, ref, 3)), rej - sp.outliers, sp.outliers - rej

    r, p = merge()
    assert p.own.applied and p.closure_gate() >= p.own.tail_chi2
    assert p.gate_pose == pytest.approx(p.own.tail_chi2)  # the prune phase's: held there
    ate, true_out, outliers_in = decided(r)
    assert not outliers_in and len(true_out) <= 3 and ate < 0.009, (ate, len(true_out))
    real = own_mod.tail_chi2
    try:
        own_mod.tail_chi2 = lambda chi, q: 0.0  # gated by the variance factor alone
        r0, _ = merge()
    finally:
        own_mod.tail_chi2 = real
    ate0, true_out0, outliers_in0 = decided(r0)
    assert not outliers_in0 and len(true_out0) >= 2 * len(true_out) + 3, (len(true_out0),)
    assert ate0 > ate + 0.002, (ate0, ate)
