"""The probe's far revisits (MapMerger._far_revisits, mapping.probe_far_agree: opt-in, 2
here): candidates beyond the DCS solve's reach are held at full weight only when at least
probe_far_agree others of their drone pair agree with them with no drift allowed, as
several closures of one revisit do and random closures, each between its own pair of
places, do not."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
from bench_module import load_bench
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_probe import _graph

from droneswarm.errors import ConfigError
from droneswarm.mapping import MapMerger, MappingConfig
from droneswarm.mapping.g2o import PoseGraphData

N_POSES = 800


@pytest.fixture(scope="module")
def manhattan(shared_data: Path) -> PoseGraphData:
    return _graph(shared_data, "manhattan", N_POSES)


def _problem(manhattan: PoseGraphData, k: int, p: float, seed: int, **over: object):  # type: ignore[no-untyped-def]
    bench = load_bench()
    sp = bench.split(manhattan, k, p, seed=seed)
    m = MapMerger(dataclasses.replace(bench.bench_config(2), **{"probe_far_agree": 2, **over}))
    for s in sp.submaps:
        m.add_submap(s)
    prob = m.problem()
    return m, prob, prob.initial_values(set(prob.provisional)), sp


def _closures(prob, sp, outliers: bool) -> frozenset:  # type: ignore[no-untyped-def]
    return frozenset(cl.cid for cl in prob.closures
                     if (cl.cid in sp.outliers) == outliers
                     and prob.known[cl.drone] and prob.known[cl.other])


def test_a_revisit_closed_several_times_is_held(manhattan: PoseGraphData) -> None:
    m, prob, est, sp = _problem(manhattan, 3, 0.0, 0)
    true = _closures(prob, sp, outliers=False)
    held = m._far_revisits(prob, est, true, prob.gate_pose)
    assert held and held <= true, (len(held), len(true))
    # each held one has at least probe_far_agree others of its pair agreeing
    pairs: dict[tuple[int, int], int] = {}
    for cl in prob.closures:
        if cl.cid in held:
            key = (min(cl.drone, cl.other), max(cl.drone, cl.other))
            pairs[key] = pairs.get(key, 0) + 1
    assert min(pairs.values()) >= 1 + m.config.probe_far_agree, pairs
    # off, or asking for more agreement than any pair has, holds none
    off = MapMerger(dataclasses.replace(m.config, probe_far_agree=0))
    assert not off._far_revisits(prob, est, true, prob.gate_pose)
    strict = MapMerger(dataclasses.replace(m.config, probe_far_agree=len(true)))
    assert not strict._far_revisits(prob, est, true, prob.gate_pose)


def test_random_closures_are_never_a_revisit(manhattan: PoseGraphData) -> None:
    """Among every random closure of a 90%-outlier split (hundreds per drone pair), none
    has two others of its pair agreeing with it without drift. (Mixed in with the true
    closures, one can agree with two true ones along its loose directions: hypothesis
    found manhattan K=5 p 0.9 seed 2745 doing so once. The plain tier then judges it by
    its chi2 at a solve with it, and the confirmation and probation hold as for any.)"""

    @settings(max_examples=12, deadline=None, derandomize=True,
              suppress_health_check=[HealthCheck.too_slow])
    @given(seed=st.integers(0, 10_000), k=st.sampled_from([3, 5]))
    def check(seed: int, k: int) -> None:
        m, prob, est, sp = _problem(manhattan, k, 0.9, seed)
        random = _closures(prob, sp, outliers=True)
        assert len(random) > 100
        assert not m._far_revisits(prob, est, random, prob.gate_pose)

    check()


def test_probe_far_agree_is_checked() -> None:
    with pytest.raises(ConfigError, match="probe_far_agree"):
        MappingConfig(probe_far_agree=-1)
