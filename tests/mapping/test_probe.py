"""Closures that only hold together as a group: the DCS probe of rejected closures, and
verification rounds cut short of convergence, on a slice of manhattan (M3500's graph
with its anisotropic information: many closures know one direction to a millimetre)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from bench_module import load_bench, merger_of

from droneswarm.mapping import MapMerger, MergeResult, read_g2o
from droneswarm.mapping import factors as F
from droneswarm.mapping.g2o import PoseGraphData
from droneswarm.mapping.geometry import to_gtsam

N_POSES = 800


@pytest.fixture(scope="module")
def ref(manhattan_slice) -> np.ndarray:
    return load_bench().reference(manhattan_slice)[0]


@pytest.fixture(scope="module")
def manhattan_slice(shared_data: Path) -> PoseGraphData:
    return _graph(shared_data, "manhattan", N_POSES)


PROBE = {"probe_rounds": 3}  # the default (see MappingConfig.probe_rounds)


def _merge(bench, sp, **overrides: object) -> MergeResult:
    m = merger_of(sp, dataclasses.replace(bench.bench_config(2), **{**PROBE, **overrides}))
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
    m = merger_of(sp, dataclasses.replace(bench.bench_config(2), lm_round_iterations=cap,
                                          **PROBE))
    r = m.optimize(incremental=False)
    assert r.converged, r.message
    ate, precision, recall = _score(bench, r, sp, ref)
    assert ate < 0.01 and precision >= 0.99 and recall >= 0.999, (ate, precision, recall)
    gate = m._last_problem.gate_pose  # the accepted set passes its gate at the answer
    accepted = [c for c in r.constraints if c.kind == "closure" and c.status == "accepted"]
    assert accepted and max(c.chi2 for c in accepted) < gate


def _graph(shared_data: Path, name: str, n_poses: int | None = None) -> PoseGraphData:
    """The public graph name, or its first n_poses poses and the edges among them."""
    path = shared_data / "posegraph" / f"{name}.g2o"
    if not path.is_file():
        pytest.skip(f"{path} is missing (set DRONESWARM_SHARED_DATA)")
    d = read_g2o(path, strict=False)
    if n_poses is None:
        return d
    return PoseGraphData(dim=d.dim, poses={i: d.poses[i] for i in range(n_poses)},
                         edges=[e for e in d.edges if e[0] < n_poses and e[1] < n_poses])


def _decided(r: MergeResult, sp) -> tuple[set, set]:
    """(outliers accepted, true closures rejected)."""
    closures = [c for c in r.constraints if c.kind == "closure"]
    accepted = {("closure", c.drone_id, c.item) for c in closures if c.status == "accepted"}
    rejected = {("closure", c.drone_id, c.item) for c in closures if c.status == "rejected"}
    return accepted & sp.outliers, rejected - sp.outliers


@pytest.mark.parametrize("seed", [1])
def test_a_lone_random_closure_the_probe_bends_the_map_to_is_not_admitted(
        shared_data: Path, seed: int) -> None:
    """intel's first 900 poses, K=3 p=0.7: a random closure fits the DCS probe's solve,
    which it bent towards itself; no other closure asks for the same correction (on all
    of intel, seeds 0-4, such closures cost 0.17-0.50 m of ATE)."""
    bench = load_bench()
    sp = bench.split(_graph(shared_data, "intel", 900), 3, 0.7, seed=seed)
    # the failure: it gets in (and stays, without the data snooping of the settled set),
    # with the probe's reach in the stated covariances' units
    unconfirmed = _merge(bench, sp, probe_confirm=False, snoop_rounds=0,
                         probe_reach_scaled=False)
    assert _decided(unconfirmed, sp)[0], "the probe admitted no outlier without the check"
    # at the data's residual scale it is out of the probe's reach in the first place
    scaled = _merge(bench, sp, probe_confirm=False, snoop_rounds=0)
    assert not _decided(scaled, sp)[0]
    r = _merge(bench, sp)
    assert r.converged, r.message
    outliers_in, true_out = _decided(r, sp)
    assert not outliers_in and not true_out, (outliers_in, true_out)


def test_a_weakly_linked_drone_gets_its_true_closures_back(shared_data: Path) -> None:
    """FR079 K=5 p=0: drone 4 is held by two accepted closures to drone 2 and odometry;
    its closures to drones 0 and 3 fail one by one against an estimate without them
    (0.20 m of ATE) and pass together in the probe."""
    bench = load_bench()
    sp = bench.split(_graph(shared_data, "FR079"), 5, 0.0, seed=0)
    without = _merge(bench, sp, probe_rounds=0)
    lost = _decided(without, sp)[1]
    assert {c[1] for c in lost} & {0, 3}, lost  # the failure: drone 4's closures are out
    r = _merge(bench, sp)
    assert r.converged, r.message
    assert _decided(r, sp) == (set(), set())


def test_the_probe_holds_at_most_probe_max_per_pose_candidates_per_pose(
        manhattan_slice, monkeypatch: pytest.MonkeyPatch) -> None:
    """With many random closures the rejected ones can outnumber the poses; probing as
    many as there are accepted closures made one 5-iteration solve take 32 of 34 s on
    parking-garage (fill-in: 3,138 candidates on 1,661 poses). The probe takes at most
    probe_max_per_pose per pose (and at least probe_min)."""
    bench = load_bench()
    sp = bench.split(manhattan_slice, 3, 0.9, seed=3)
    sizes: list[int] = []
    real = MapMerger._probe_solve

    def spy(self, p, accepted, estimate, loose, cands, *rest):  # type: ignore[no-untyped-def]
        sizes.append(len(cands))
        return real(self, p, accepted, estimate, loose, cands, *rest)

    monkeypatch.setattr(MapMerger, "_probe_solve", spy)
    r = _merge(bench, sp, probe_max_per_pose=10.0)  # no pose cap: the accepted count binds
    assert r.converged, r.message
    free = list(sizes)
    assert free and max(free) > 30, free
    for cap, want in ((0.03, 24), (0.02, 20)):  # 3% of 800 poses; 2% is below probe_min
        sizes.clear()
        r = _merge(bench, sp, probe_max_per_pose=cap)
        assert r.converged, r.message
        assert sizes and max(sizes) == want, (cap, sizes, free)


def test_the_probe_solves_only_the_candidates_within_dcs_reach(
        manhattan_slice, ref, monkeypatch: pytest.MonkeyPatch) -> None:
    """Random closures far outside the estimate pull nothing under DCS but make the probe's
    factorisation dense (torus3D: 1.1 s per LM iteration against 0.2 s). The solve holds
    the candidates whose DCS weight reaches probe_min_dcs_weight, and those an earlier
    tier's solve brings there; the merge is as good as with every candidate held."""
    import droneswarm.mapping.merger as merger

    bench = load_bench()
    sp = bench.split(manhattan_slice, 3, 0.9, seed=3)
    solved: list[tuple[int, int]] = []  # (candidates in the solve, candidates ranked)
    real = MapMerger._probe_solve
    real_fv = merger._factors_and_values
    ranked: list[int] = []

    def spy(self, p, accepted, estimate, loose, cands, *rest):  # type: ignore[no-untyped-def]
        ranked.append(len(cands))
        return real(self, p, accepted, estimate, loose, cands, *rest)

    def spy_fv(p, accepted, estimate, kernel, probed=frozenset()):  # type: ignore[no-untyped-def]
        if probed:
            solved.append((len(probed), ranked[-1]))
        return real_fv(p, accepted, estimate, kernel, probed)

    monkeypatch.setattr(MapMerger, "_probe_solve", spy)
    monkeypatch.setattr(merger, "_factors_and_values", spy_fv)
    r = _merge(bench, sp)
    assert r.converged, r.message
    assert solved and all(n <= m for n, m in solved), solved
    assert sum(n for n, _ in solved) < sum(ranked) / 2, (solved, ranked)  # most stay out
    ate, precision, recall = _score(bench, r, sp, ref)
    everything = _merge(bench, sp, probe_min_dcs_weight=1e-300)  # every candidate held
    ate_all, precision_all, recall_all = _score(bench, everything, sp, ref)
    assert ate <= ate_all + 1e-3 and precision >= precision_all - 0.01, (
        (ate, precision, recall), (ate_all, precision_all, recall_all))
    assert recall >= 0.999


def test_probe_min_dcs_weight_is_checked() -> None:
    from droneswarm.errors import ConfigError
    from droneswarm.mapping import MappingConfig

    for bad in (0.0, -1.0, 1.5, float("nan")):
        with pytest.raises(ConfigError, match="probe_min_dcs_weight"):
            MappingConfig(probe_min_dcs_weight=bad)
    with pytest.raises(ConfigError, match="probe_tiers"):
        MappingConfig(probe_tiers=0)
    with pytest.raises(ConfigError, match="probe_iterations"):
        MappingConfig(probe_iterations=0)
    with pytest.raises(ConfigError, match="lm_round_tol"):
        MappingConfig(lm_round_tol=0.0)


def test_the_loose_chi2_is_a_lower_bound_of_the_chi2(manhattan_slice) -> None:
    """MergeProblem.loose_closure_chi2 weighs each closure's residual by its loosest
    precision: never above its chi2 (so a candidate the probe leaves out could not have
    passed the gate), equal to it where the information is isotropic, and far below it
    for manhattan's closures, which know one direction to a fraction of a millimetre."""
    bench = load_bench()
    sp = bench.split(manhattan_slice, 3, 0.5, seed=3)
    m = merger_of(sp, dataclasses.replace(bench.bench_config(2), **PROBE))
    p = m.problem()
    values = p.initial_values(set(p.initial_accepted), None)
    xi, info = p._closure_residuals(values)
    chi = np.einsum("na,nab,nb->n", xi, info, xi)
    loose = p.loose_closure_chi2(values)
    assert len(loose) == len(p.closures) > 50
    assert np.all(loose <= chi * (1 + 1e-12) + 1e-12)
    ratio = loose / np.maximum(chi, 1e-300)
    assert np.quantile(ratio, 0.1) < 1e-3  # anisotropic: far looser (1e-4 at the 10% point)
    iso = np.repeat(np.eye(3)[None] * 4.0, len(info), axis=0)
    p._closure_arrays = dataclasses.replace(p._closure_arrays, info=iso)  # type: ignore[arg-type]
    p._loosest = None
    assert np.allclose(p.loose_closure_chi2(values), 4.0 * np.einsum("na,na->n", xi, xi))


def test_a_probed_group_outvotes_the_lone_closure_it_breaks(shared_data: Path) -> None:
    """M3500 K=3 p 0.3 seed 5: drones 0 and 2 share 107 true closures, and every one fails
    against the first estimate (drone 2 hangs off drone 1 by odometry), while one random
    closure passes and is accepted. The probe brings the 107 back together, and the
    random one fails at their solve. Keeping the side accepted first vetoed all 107
    (0.44 m of ATE, precision 0.65); the larger set now stays and the lone one is out."""
    bench = load_bench()
    data = _graph(shared_data, "M3500")
    sp = bench.split(data, 3, 0.3, seed=5)
    r = _merge(bench, sp)
    assert r.converged, r.message
    outliers_in, true_out = _decided(r, sp)
    assert not outliers_in and not true_out, (sorted(outliers_in), len(true_out))
    ref = bench.reference(data)[0]
    est = np.concatenate([r.keyframe_poses_world[i] for i in range(len(sp.submaps))])
    assert bench.ate_m(est, ref, 2) < 0.01


def test_the_larger_side_of_a_probation_conflict_stays() -> None:
    from droneswarm.mapping.merger import _outvoted

    a, b, c = ("closure", 0, 1), ("closure", 0, 2), ("closure", 1, 3)
    assert _outvoted({a}, {b, c}) == {a}  # one broken by two: the one goes
    assert _outvoted({a, b}, {c}) == {c}  # two broken by one: the one goes
    assert _outvoted({a}, {c}) == {c}  # a tie keeps what was accepted first
    assert _outvoted({a}, set()) == set()


@pytest.fixture(scope="module")
def manhattan_1500(shared_data: Path) -> PoseGraphData:
    return _graph(shared_data, "manhattan", 1500)


@pytest.mark.parametrize("p", [0.3, 0.9])
def test_agreeing_closures_the_dcs_solve_leaves_far_come_back_at_full_weight(
        manhattan_1500, p, monkeypatch: pytest.MonkeyPatch) -> None:
    """manhattan's first 1500 poses, K=3: two true closures of one drone pair start at
    chi2 in the thousands, where their DCS weight is 1e-5, and stay there in the probe's
    DCS solve (0.016 m of ATE without the plain tier). Solved at full weight with the
    accepted set, they pass. No random closure enters that solve, even among 1,377 (p
    0.9): one is off in every direction, so it fails the gate even weighed by its loosest
    precision, where these two pass (agreement alone let one of the 1,377 in)."""
    from droneswarm.mapping import merger as merger_mod

    bench = load_bench()
    sp = bench.split(manhattan_1500, 3, p, seed=0)
    ref = bench.reference(manhattan_1500)[0]
    groups: list[set] = []
    real = merger_mod.MapMerger._probe_plain

    def spy(self, pr, accepted, estimate, loose, chi, probed, held, gate, cap, *rest):  # type: ignore[no-untyped-def]
        out = real(self, pr, accepted, estimate, loose, chi, probed, held, gate, cap, *rest)
        groups.append({c for c in out if out[c] != chi[c]})
        return out

    monkeypatch.setattr(merger_mod.MapMerger, "_probe_plain", spy)
    r = _merge(bench, sp)
    assert r.converged, r.message
    outliers_in, true_out = _decided(r, sp)
    assert not outliers_in and not true_out, (sorted(outliers_in), sorted(true_out))
    ate, _, _ = _score(bench, r, sp, ref)
    assert ate < 1e-3, ate
    held = set().union(*groups)
    assert held and not held & sp.outliers, (len(held), sorted(held & sp.outliers))
    monkeypatch.setattr(merger_mod.MapMerger, "_probe_plain", real)
    without = _merge(bench, sp, probe_plain=False)
    _, true_out0 = _decided(without, sp)
    assert true_out0 and true_out0 <= held, (sorted(true_out0), sorted(held))
    assert _score(bench, without, sp, ref)[0] > 0.01


def test_rounds_settle_at_lm_round_tol_and_the_answer_is_solved_to_the_full_tolerance(
        manhattan_slice, ref, monkeypatch: pytest.MonkeyPatch) -> None:
    """A round's full solve stops at lm_round_tol (decisions need no more; at 1e-7 one
    cubicle round crept through 202 iterations), and the answer is solved once more to
    lm_relative_error_tol from there: the same set and, to a micrometre, the same poses as
    rounds solved to the full tolerance."""
    from droneswarm.mapping import merger as merger_mod

    bench = load_bench()
    sp = bench.split(manhattan_slice, 3, 0.5, seed=3)
    tols: list[float] = []
    real = merger_mod.solve_lm

    def spy(graph, initial, config, dim=None):  # type: ignore[no-untyped-def]
        tols.append(config.lm_relative_error_tol)
        return real(graph, initial, config, dim)

    monkeypatch.setattr(merger_mod, "solve_lm", spy)
    r = _merge(bench, sp, lm_round_iterations=2)  # rounds cut short: full solves to settle
    cfg = bench.bench_config(2)
    assert r.converged, r.message
    assert cfg.lm_round_tol in tols and tols[-1] == cfg.lm_relative_error_tol, tols
    tight = _merge(bench, sp, lm_round_iterations=2, lm_round_tol=cfg.lm_relative_error_tol)
    assert {(c.kind, c.drone_id, c.item, c.status) for c in r.constraints} == {
        (c.kind, c.drone_id, c.item, c.status) for c in tight.constraints}
    for d, poses in tight.keyframe_poses_world.items():
        assert np.abs(r.keyframe_poses_world[d][:, :3, 3] - poses[:, :3, 3]).max() < 1e-6
    assert _score(bench, r, sp, ref)[0] < 0.01


def test_the_vectorised_closure_chi2_is_each_closures_factor_error(manhattan_slice) -> None:
    """MergeProblem._closure_residuals reads only the keyframes closures touch, each once,
    and gives every closure its two rows: at the merge's answer its chi2 is 2 x the
    closure's own GTSAM factor error to first order (within 2x each, 5% at the median),
    closure by closure, so a row handed to the wrong closure (or drone) would show here."""
    bench = load_bench()
    sp = bench.split(manhattan_slice, 3, 0.0, seed=0)
    m = merger_of(sp, bench.bench_config(2))
    r = m.optimize(incremental=False)
    assert r.converged
    p = m._last_problem
    values = p.initial_values(set(p.provisional), None)
    for d in p.ids:  # the merge's answer, in one frame
        for k, pose in enumerate(r.keyframe_poses_world[d]):
            values.update(F.pose_key(d, k), to_gtsam(pose, 2))
    approx = p._approx_closure_chi2(values)
    exact = np.array([2.0 * p._edge_factor(cl.drone, cl.edge).error(values)
                      for cl in p.closures])
    assert len(p.closures) >= 40
    assert len({(cl.drone, cl.other) for cl in p.closures}) >= 2  # several drone pairs
    small = exact < 10.0
    assert small.sum() > 0.9 * len(exact)
    ratio = (approx[small] + 1e-9) / (exact[small] + 1e-9)  # first order: not the same
    assert 0.5 < ratio.min() and ratio.max() < 2.0  # digits, but another keyframe's row
    assert abs(np.median(ratio) - 1.0) < 0.05  # would be metres off: chi2 in thousands
    ends = p._closure_arrays.ends  # type: ignore[union-attr]
    assert len(ends) == len(set(ends)) <= 2 * len(p.closures)  # each keyframe read once


def test_the_probes_reach_is_judged_at_the_datas_residual_scale(
        manhattan_slice, ref, monkeypatch: pytest.MonkeyPatch) -> None:
    """Covariances that overstate the noise (every one of manhattan's 10,000x here, as unit
    information does on gtsam's w10000) put random closures within the DCS reach of the
    stated chi2: the probe held 1,000 of them on w10000. With probe_reach_scaled the reach
    is tightened as the closure gate is, by the data's residual scale: a probe's first
    solve holds fewer candidates (later tiers bring in those its solve moves within
    reach), the merge is as good, and where the gate is not tightened (the file's own
    covariances) nothing changes."""
    import droneswarm.mapping.merger as merger

    bench = load_bench()
    loose = PoseGraphData(dim=manhattan_slice.dim, poses=manhattan_slice.poses,
                          edges=[(i, j, rel, cov * 1e4)
                                 for i, j, rel, cov in manhattan_slice.edges])
    sp = bench.split(loose, 3, 0.9, seed=3)
    real_fv = merger._factors_and_values
    held: list[int] = []

    def spy_fv(p, accepted, estimate, kernel, probed=frozenset()):  # type: ignore[no-untyped-def]
        if probed:
            held.append(len(probed))
        return real_fv(p, accepted, estimate, kernel, probed)

    monkeypatch.setattr(merger, "_factors_and_values", spy_fv)
    results, sizes = [], []
    for scaled in (False, True):
        held.clear()
        r = _merge(bench, sp, probe_reach_scaled=scaled)
        assert r.converged, r.message
        results.append(_score(bench, r, sp, ref))
        sizes.append(list(held))
    (ate0, precision0, _), (ate1, precision1, recall1) = results
    # each probe's first solve holds the candidates within reach of the estimate it starts
    # from: fewer at the data's scale (the merge here: 47 against 30)
    assert sizes[0] and sizes[1] and sizes[1][0] < sizes[0][0], sizes
    assert ate1 <= ate0 + 1e-3 and precision1 >= precision0 - 0.01 and recall1 >= 0.999, (
        results)
    own = bench.split(manhattan_slice, 3, 0.9, seed=3)
    a = _merge(bench, own, probe_reach_scaled=False)
    b = _merge(bench, own, probe_reach_scaled=True)
    assert a.message == b.message
    assert all(np.array_equal(a.keyframe_poses_world[d], b.keyframe_poses_world[d])
               for d in a.keyframe_poses_world)
