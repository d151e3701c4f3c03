"""The residual scale learnt from the tightest large cluster of one drone pair's closures
(droneswarm.mapping.pair_scale), used where the drones' own graphs measure nothing: it
reads a true cluster's scale, random closures cannot tighten it, and it keeps random
closures out of graphs without own loops whose covariances overstate the noise."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from bench_module import load_bench, merge_and_score, merger_of
from hypothesis import given, settings
from hypothesis import strategies as st
from loose_graph import loose_grid_graph
from test_own_scale import _keep_own_closures

from droneswarm.errors import ConfigError
from droneswarm.mapping import MappingConfig, read_g2o
from droneswarm.mapping.consistency import PairNoise
from droneswarm.mapping.geometry import yaw_pose
from droneswarm.mapping.pair_scale import PairClosures, pair_scale

CFG = MappingConfig(gravity_aligned=False)


def _pair(seed: int, n_true: int, n_random: int, s_true: float) -> PairClosures:
    """One drone pair's closures, stated at 1 m^2 / 1 rad^2 per axis: n_true agree on one
    r_from_s up to Gaussian noise of variance s_true (m^2, rad^2), n_random are random
    poses. The true ones are drawn first, so the same seed gives the same true set."""
    rng = np.random.default_rng(seed)
    truth = yaw_pose(np.r_[rng.uniform(-5, 5, 2), 0.0], rng.uniform(-np.pi, np.pi))
    hs, ps, qs = [], [], []
    for i in range(n_true + n_random):
        p = np.r_[rng.uniform(-10, 10, 2), 0.0]
        if i < n_true:
            sd = np.sqrt(s_true)
            h = truth @ yaw_pose(np.r_[rng.normal(0, sd, 2), 0.0], rng.normal(0, sd))
        else:
            h = yaw_pose(np.r_[rng.uniform(-10, 10, 2), 0.0], rng.uniform(-np.pi, np.pi))
        hs.append(h)
        ps.append(p)
        qs.append((h @ np.r_[p, 1.0])[:3])
    n = n_true + n_random
    return PairClosures((0, 1), np.array(ps), np.array(qs), np.array(hs),
                        PairNoise(np.full(n, 2.0), np.full(n, 1.0)))


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 10_000), s_true=st.sampled_from([0.01, 0.03, 0.1]),
       n_true=st.integers(12, 30))
def test_a_true_cluster_gives_its_scale(seed: int, s_true: float, n_true: int) -> None:
    got = pair_scale([_pair(seed, n_true, 0, s_true)], CFG, 1e-4, 8)
    assert got.pair == (0, 1) and got.members >= 8
    assert s_true / 4 <= got.factor <= 4 * s_true, got


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 10_000), s_true=st.sampled_from([0.01, 0.03]),
       n_true=st.integers(16, 30), share=st.floats(0.0, 0.45))
def test_random_closures_never_tighten_it(seed: int, s_true: float, n_true: int,
                                          share: float) -> None:
    # random closures added to the same true set leave the factor where it was or wider
    pure = pair_scale([_pair(seed, n_true, 0, s_true)], CFG, 1e-4, 8)
    mixed = pair_scale([_pair(seed, n_true, int(share * n_true), s_true)], CFG, 1e-4, 8)
    assert mixed.factor >= 0.5 * pure.factor, (pure, mixed)


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(8, 60))
def test_random_closures_alone_teach_nothing(seed: int, n: int) -> None:
    got = pair_scale([_pair(seed, 0, n, 0.01)], CFG, 1e-4, 8)
    assert got.factor > CFG.pair_scale_max_factor, got


def test_too_few_closures_teach_nothing() -> None:
    got = pair_scale([_pair(0, 7, 0, 0.01)], CFG, 1e-4, 8)
    assert got.pair is None and got.factor == 1.0 and not got.applied


def _w100_30() -> tuple[Any, Any, np.ndarray]:
    bench = load_bench()
    data = read_g2o(bench.gtsam_data("w100_30.g2o"))
    return bench, data, bench.reference(data)[0]


def _merge(bench: Any, sp: Any, ref: np.ndarray, k: int, **overrides: object) -> Any:
    bench.OVERRIDES.clear()
    bench.OVERRIDES.update(overrides)
    try:
        return merge_and_score(bench, sp, ref, k, 2)
    finally:
        bench.OVERRIDES.clear()


@pytest.mark.parametrize("k, p, seed", [(3, 0.3, 0), (5, 0.5, 1), (3, 0.7, 1)])
def test_w100_30_keeps_its_outliers_out(k: int, p: float, seed: int) -> None:
    # gtsam's w100_30 states 1 m / 1 rad per step (noise 20-30x smaller) and its split has
    # no own loops: at the stated scale the first consensus took every outlier in
    bench, data, ref = _w100_30()
    sp = bench.split(data, k, p, seed)
    stated = _merge(bench, sp, ref, k, pair_scale_gates=False)
    assert stated.ate_m > 0.5 and stated.recall < 0.6, (stated.ate_m, stated.recall)
    learnt = _merge(bench, sp, ref, k)
    assert learnt.ate_m < 0.05 and learnt.precision == 1.0 and learnt.recall >= 0.98, (
        learnt.ate_m, learnt.precision, learnt.recall)
    assert "tightest consistent set" in learnt.result.message


def test_a_factor_near_one_is_not_applied() -> None:
    bench, data, _ = _w100_30()
    sp = bench.split(data, 3, 0.3, 0)
    bench.OVERRIDES.update(pair_scale_max_factor=1e-6)
    try:
        p = merger_of(sp, bench.bench_config(2)).problem()
    finally:
        bench.OVERRIDES.clear()
    assert not p.own.applied and p.own.factor == 1.0 and p.gate_pose == p.gate(p.dof)


def test_a_loose_graph_without_own_loops() -> None:
    # the synthetic loose grid (stated 400x its noise) with every own closure dropped:
    # a graph the pair scale was not tuned on (README: 4 seeds, K 3 / 5, p 0.3-0.7)
    bench = load_bench()
    data = _keep_own_closures(loose_grid_graph(0), 5, 0)
    ref = bench.reference(data)[0]
    sp = bench.split(data, 5, 0.7, 0)
    stated = _merge(bench, sp, ref, 5, pair_scale_gates=False)
    learnt = _merge(bench, sp, ref, 5)
    assert stated.ate_m > 1.0 and stated.recall < 0.6, (stated.ate_m, stated.recall)
    assert learnt.ate_m < 0.05 and learnt.recall == 1.0 and learnt.precision == 1.0


@pytest.mark.parametrize("field, value", [("pair_scale_max_factor", 0.0),
                                          ("pair_scale_max_factor", 1.5),
                                          ("pair_scale_min_closures", 0)])
def test_bad_pair_scale_config_is_refused_by_name(field: str, value: float) -> None:
    with pytest.raises(ConfigError, match=field):
        MappingConfig(**{field: value})


def test_the_bench_drops_exactly_the_own_closures() -> None:
    # bench/posegraph.py --no-own-closures: robots that never revisit their own path
    bench = load_bench()
    data = loose_grid_graph(1)
    for k in (3, 5):
        kept = bench.without_own_closures(data, k)
        assert kept.edges == _keep_own_closures(data, k, 0).edges
        assert 0 < len(kept.edges) < len(data.edges)
        sp = bench.split(kept, k, 0.0, 0)
        # no own cycle is left to measure a scale on
        assert merger_of(sp, bench.bench_config(2)).problem().own.dof == 0


def test_the_bench_runs_without_own_closures(capsys: pytest.CaptureFixture[str]) -> None:
    bench = load_bench()
    try:
        assert bench.main(["--gtsam-data", "w100_30.g2o", "--K", "3", "--p", "0.3",
                           "--seed-list", "0", "--methods", "ours", "--no-own-closures"]) == 0
    finally:
        bench.OVERRIDES.clear()
    out = capsys.readouterr().out
    assert "w100_30 K=3: own closures dropped, 59 -> 59 edges" in out  # it has none
    row = next(line for line in out.splitlines() if line.startswith("w100_30 "))
    assert float(row.split()[5]) < 0.05  # ATE median, one seed
