"""Data snooping on the settled set (MapMerger._snoop, MappingConfig.snoop_rounds).

The failure it fixes (issue 13, gtsam's pose2example K=3): in a sparse graph a wrong
closure that alone closes its cycle bends the estimate that holds it until its own chi2
passes the gate, and the merge keeps it. Reproduced on tests/mapping/sparse_loop.py.
"""

from __future__ import annotations

import numpy as np
import pytest
from bench_module import load_bench, merge_and_score
from hypothesis import given, settings
from hypothesis import strategies as st
from sparse_loop import sparse_loop

from droneswarm.errors import ConfigError
from droneswarm.mapping import MappingConfig

WRONG_CID = ("closure", 0, 5)  # robot 0's edges: odometry 0..2, link 3->4, closure, wrong


def _merge(offset: tuple[float, float, float], seed: int = 0, **config: object):
    bench = load_bench()
    clean, dirty = sparse_loop(offset, seed)
    ref = bench.reference(clean)[0]
    sp = bench.split(dirty, 3, 0.0, 0)
    bench.OVERRIDES.update(config)
    try:
        return merge_and_score(bench, sp, ref, 3, 2), clean, ref, sp
    finally:
        for key in config:
            del bench.OVERRIDES[key]


def test_the_wrong_closure_is_the_one_the_split_says() -> None:
    _, _, _, sp = _merge((2.0, -2.0, 1.0))
    s = sp.submaps[0]
    e = WRONG_CID[2]
    # vertex 0 -> vertex 7: robot 0's first keyframe -> robot 2's first
    assert (int(s.edge_from[e]), int(s.edge_to_drone[e]), int(s.edge_to[e])) == (0, 2, 0)


def test_a_lone_wrong_closure_that_bends_the_estimate_is_dropped() -> None:
    held, _, _, _ = _merge((2.0, -2.0, 1.0), snoop_rounds=0)  # the merge before snooping
    assert WRONG_CID not in held.rejected and held.ate_m > 0.5
    wrong = next(c for c in held.result.constraints if (c.drone_id, c.item) == WRONG_CID[1:])
    assert wrong.chi2 < 21.1  # it passes at the estimate it bent (chi2 3 dof, 0.9999)
    dropped, _, _, _ = _merge((2.0, -2.0, 1.0))
    assert dropped.rejected == {WRONG_CID}
    assert dropped.ate_m <= 0.05
    report = next(c for c in dropped.result.constraints if (c.drone_id, c.item) == WRONG_CID[1:])
    assert report.status == "rejected" and report.reason.startswith("leave-one-out chi2")


@settings(max_examples=15, deadline=None, derandomize=True)
@given(st.floats(2.5, 8.0), st.floats(-np.pi, np.pi), st.floats(-1.5, 1.5), st.integers(0, 50))
def test_a_wrong_closure_the_others_contradict_is_rejected(shift_m: float, heading_rad: float,
                                                          yaw_rad: float, seed: int) -> None:
    # the guarantee: a closure whose innovation chi2 against the outlier-free optimum is
    # over twice the gate is rejected and the merge reaches that optimum; one below it is
    # within the stated noise, and no test at that noise can tell it from a true closure
    bench = load_bench()
    from bench.reference_check import ReferenceModel

    offset = (shift_m * np.cos(heading_rad), shift_m * np.sin(heading_rad), yaw_rad)
    scored, clean, ref, sp = _merge(offset, seed)
    model = ReferenceModel(clean, ref, MappingConfig().chi2_quantile)
    chi = model.judge(sp.submaps, sp.bounds, {WRONG_CID}, set()).accepted_out[0][1]
    if chi > 2.0 * model.gate:
        assert scored.rejected == {WRONG_CID}, (chi, scored.rejected)
        assert scored.ate_m <= 0.05
    else:
        assert scored.rejected <= {WRONG_CID}  # never a true closure instead
    del bench


@settings(max_examples=10, deadline=None, derandomize=True)
@given(st.integers(0, 10_000))
def test_snooping_keeps_every_true_closure(seed: int) -> None:
    bench = load_bench()
    clean, _ = sparse_loop((0.0, 0.0, 0.0), seed)
    ref = bench.reference(clean)[0]
    sp = bench.split(clean, 3, 0.0, 0)
    scored = merge_and_score(bench, sp, ref, 3, 2)
    assert scored.rejected == set()
    assert scored.ate_m <= 1e-3


def test_snoop_rounds_must_not_be_negative() -> None:
    with pytest.raises(ConfigError, match="snoop_rounds"):
        MappingConfig(snoop_rounds=-1)
    assert MappingConfig(snoop_rounds=0).snoop_rounds == 0
    assert MappingConfig().snoop_rounds > 0  # on by default


def test_a_merge_without_closures_is_the_same_bits_with_snooping_on_or_off() -> None:
    """droneswarm's flights: drones' own graphs hold no closures and the inter-drone
    evidence is tags, so the snooping has nothing to judge and must change no bit."""
    import dataclasses

    from world_synth import epoch_merge_args

    from droneswarm.mapping.submap import EdgeKind
    from droneswarm.world.build import merge_submaps

    submaps, priors, config = epoch_merge_args(6, 300, 2)
    assert not any(int(k) == EdgeKind.CLOSURE for s in submaps for k in s.edge_kind)
    on, _ = merge_submaps(submaps, priors, dataclasses.replace(config, snoop_rounds=10))
    off, _ = merge_submaps(submaps, priors, dataclasses.replace(config, snoop_rounds=0))
    assert on is not None and off is not None
    assert sorted(on.world_from_local) == sorted(off.world_from_local) != []
    for d in on.world_from_local:
        assert on.world_from_local[d].tobytes() == off.world_from_local[d].tobytes()
        assert (on.keyframe_poses_world[d].tobytes()
                == off.keyframe_poses_world[d].tobytes())


@settings(max_examples=25, deadline=None, derandomize=True)
@given(st.floats(0.05, 3.0), st.floats(-np.pi, np.pi), st.floats(-1.5, 1.5), st.integers(0, 50))
def test_the_linearised_deleted_residual_is_close_enough_to_skip_the_exact_one(
        shift_m: float, heading_rad: float, yaw_rad: float, seed: int) -> None:
    """The snooping takes a closure whose linearised deleted residual is under _EXACT_FROM
    of the gate as passing, without the solve without it: that needs the exact innovation
    chi2 (at the solve without it) to stay within 1 / _EXACT_FROM of the linearised one
    wherever the linearised one is below the gate. Tried on the sparse loop's lone
    closure moved by up to 3 m and 1.5 rad, where a closure bends its estimate most."""
    from droneswarm.mapping import MapMerger
    from droneswarm.mapping import merger as merger_mod
    from droneswarm.mapping.leave_one_out import innovation_chi2, loo_chi2
    from droneswarm.mapping.solver import solve_lm

    bench = load_bench()
    _, dirty = sparse_loop((shift_m * np.cos(heading_rad), shift_m * np.sin(heading_rad),
                            yaw_rad), seed)
    sp = bench.split(dirty, 3, 0.0, 0)
    m = MapMerger(bench.bench_config(2))
    for s in sp.submaps:
        m.add_submap(s)
    p = m.problem()
    every = {cl.cid for cl in p.closures}
    assert WRONG_CID in every

    def solved(accepted: set) -> tuple:
        wanted, initial = merger_mod._factors_and_values(p, accepted, None, "none")
        graph = merger_mod._graph_of(wanted)
        out = solve_lm(graph, initial, m.config, 2)
        assert out.values is not None and out.converged, out.message
        return graph, out.values, dict(wanted)

    graph, values, factors = solved(every)
    linear = loo_chi2(graph, values, {WRONG_CID: factors[WRONG_CID]})[WRONG_CID]
    gate = p.snoop_gate(len(every))
    if linear >= gate:
        return  # judged exactly anyway
    graph0, values0, _ = solved(every - {WRONG_CID})
    exact = innovation_chi2(graph0, values0, factors[WRONG_CID])
    assert exact <= linear / merger_mod._EXACT_FROM, (linear, exact, gate)
