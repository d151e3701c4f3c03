"""MapMerger: all drones' submaps -> one robust GTSAM pose graph -> MergeResult.

add_submap applies full submaps and deltas exactly once (droneswarm.mapping.store).
optimize():
1. builds a MergeProblem (local refinement, inter-robot constraints and odometry links,
   consensus hypotheses per drone pair and frames grown from the best-supported ones,
   droneswarm.mapping.alignment; gates from the data's covariances and drift, tightened
   with own_scale_gates by the residual scale of the drones' own graphs,
   droneswarm.mapping.own_scale, or where those measure nothing by the tightest cluster
   of one drone pair's closures, droneswarm.mapping.pair_scale);
2. solves the known inliers (odometry, inter-robot odometry, own closures, priors) plus
   the consensus set, batch LM or incremental ISAM2;
3. grows: re-tests every provisional constraint against that estimate with the nominal
   chi2 gate, and a rejected closure also against the estimate's drift between its
   keyframes when another closure at the same revisit confirms it; re-solves until the
   accepted set stops changing (when re-tested closures' solve breaks accepted ones, the
   smaller of the two sets is taken out for good); when it settles (and
   probe_rounds > 0), the rejected closures the estimate's drift explains best are probed
   against a solve that holds them under DCS (a region only they hold together is bent
   in an estimate without them), those it leaves far that agree with another closure are
   solved once more at full weight, and the grow goes on from those that pass and agree
   with another closure (PCM); then prunes: the gates shrink to the residual scale the
   consensus set shows (datasets and sensors often state covariances far looser than
   their noise) and the set is re-tested and re-solved until it settles again. A drone
   most of whose shared tags fail is quarantined; a drone no accepted constraint joins to
   the root loses its frame (frame_reasons says why). The answer is the plain
   least-squares optimum over the accepted constraints. A verification round's solve
   stops after lm_round_iterations (a set that is still changing needs no converged
   estimate); a set settles only on a solve that ran to convergence;
4. reads out poses, frames, landmarks and marginal covariances (gtsam.Marginals / ISAM2).

Why this and not GNC-TLS or DCS alone (measured by bench/posegraph.py, see the README):
on the public graphs with up to 90% random inter-robot outliers, PCM + grow/prune reaches
the outlier-free optimum in seconds where GncLMOptimizer(TLS) takes minutes and DCS leaves
decimetres of error. robust_kernel="dcs" additionally down-weights provisional factors in
the batch rounds; leave_one_out=True adds a deleted-residual test (slower, off by default).
A solve that hits LM's cap continues from its best estimate and tries a chordal start
(droneswarm.mapping.solver); the result then holds the best estimate with converged =
False and why. Only a solve with no estimate at all (GTSAM raised) returns the last good
estimate. Parts of the graph that nothing anchors (a drone whose aligning constraints were
all rejected, a trajectory with a gap) get a weak prior at their guess, reported.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import time
from collections.abc import Callable

import gtsam
import numpy as np

from droneswarm.mapping import factors as F
from droneswarm.mapping.alignment import WORLD
from droneswarm.mapping.clique_marginals import marginal_covariance
from droneswarm.mapping.components import connected_to, float_anchors
from droneswarm.mapping.config import MappingConfig
from droneswarm.mapping.errors import MappingError
from droneswarm.mapping.geometry import from_gtsam, inverse, project_yaw
from droneswarm.mapping.leave_one_out import innovation_chi2, loo_chi2
from droneswarm.mapping.problem import Cid, FramePrior, MergeProblem, refine_local
from droneswarm.mapping.results import ConstraintReport, MergeResult
from droneswarm.mapping.solver import (
    IsamSession,
    SolveOutcome,
    chordal_second_start,
    solve_lm,
    solve_lm_round,
)
from droneswarm.mapping.store import DroneStore
from droneswarm.mapping.submap import Submap

# the linearised deleted-residual chi2 (a fraction of the snooping gate) from which the
# worst closure is judged at a solve without it; below, it passes. The exact one was at
# most 1.20x the linearised on the sparse loop's lone closure moved by up to 3 m and
# 1.5 rad (tests/mapping/test_snoop.py holds 1 / _EXACT_FROM), 1-2% off on gtsam's
# noisyToyGraph and 0-0.6% on intel, manhattan and torus3D; the solve without it and its
# marginals cost 1.4 s of a 12 s torus3D K=5 merge, whose worst true closure sits at 0.58
# of the gate
_EXACT_FROM = 0.75


class MapMerger:
    """Merges drones' submaps into one map (see the module docstring)."""

    def __init__(self, config: MappingConfig | None = None) -> None:
        self.config = config or MappingConfig()
        self._store = DroneStore()
        self._priors: dict[int, FramePrior] = {}
        self._local_cache: dict[int, tuple[int, np.ndarray]] = {}
        self._isam: IsamSession | None = None
        self._isam_state: tuple | None = None
        self._last_good: MergeResult | None = None

    # -- inputs --
    def add_submap(self, s: Submap | bytes) -> bool:
        """Apply a full submap or a delta (or its bytes); False for a duplicate.

        Raises MappingError (naming the item) for invalid bytes / items or a broken
        version sequence; the merger's state is then unchanged.
        """
        sub = Submap.from_bytes(s) if isinstance(s, bytes | bytearray | memoryview) else s
        if not isinstance(sub, Submap):
            raise MappingError(f"add_submap needs a Submap or bytes, got {type(s).__name__}")
        return self._store.apply(sub)

    def set_frame_prior(self, drone_id: int, world_from_local: np.ndarray, sigma_m: float,
                        sigma_rad: float, every_keyframe: bool = False) -> None:
        """A drone whose frame GPS gives: world_from_local (4, 4), sigmas > 0; with
        every_keyframe, on each of its keyframes (its odometry is GPS-aided: no drift)."""
        t = np.asarray(world_from_local, dtype=float)
        if t.shape != (4, 4) or not np.all(np.isfinite(t)):
            raise MappingError(f"frame prior of drone {drone_id}: need a finite (4, 4) matrix")
        if not (sigma_m > 0 and sigma_rad > 0):
            raise MappingError(f"frame prior of drone {drone_id}: sigmas must be > 0")
        r = t[:3, :3]
        if not np.allclose(r.T @ r, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
            raise MappingError(f"frame prior of drone {drone_id}: rotation is not orthonormal")
        self._priors[int(drone_id)] = FramePrior(t, float(sigma_m), float(sigma_rad),
                                                 bool(every_keyframe))

    @property
    def versions(self) -> dict[int, int]:
        """drone id -> the submap version held."""
        return {d: v.version for d, v in sorted(self._store.drones.items())}

    def received_nbytes(self, drone_id: int) -> int:
        return self._store.drones[drone_id].received_nbytes

    # -- the problem --
    def _local(self, d: int) -> np.ndarray:
        dd = self._store.drones[d]
        cached = self._local_cache.get(d)
        if cached is not None and cached[0] == dd.version:
            return cached[1]
        poses = (refine_local(dd, self.config)
                 if self.config.refine_local and dd.has_intra_closures() else dd.kf_poses)
        self._local_cache[d] = (dd.version, poses)
        return poses

    def problem(self) -> MergeProblem:
        """The aligned MergeProblem of what is held now (benchmarks build baselines on it)."""
        drones = {d: v for d, v in self._store.drones.items() if v.n_kf}
        local = {d: self._local(d) for d in drones}
        p = MergeProblem(drones, local, self._priors, self.config)
        p.align()
        return p

    # -- solving --
    def optimize(self, incremental: bool = True) -> MergeResult:
        """Align, solve, verify, read out. See the module docstring."""
        t0 = time.perf_counter()
        p = self.problem()
        self._last_problem = p
        if not p.ids:
            return MergeResult(converged=True, message="no submaps yet")
        state = (tuple(p.ids), tuple(sorted(p.anchored())), tuple(p.known[d] for d in p.ids),
                 tuple(sorted(self._priors)))
        use_isam = incremental and self._isam is not None and self._isam_state == state
        if incremental and not use_isam:
            self._isam = IsamSession(self.config)
        self._isam_state = state if incremental else None
        session = self._isam if incremental else None
        estimate = None
        if use_isam and session is not None:
            estimate = session.isam.calculateEstimate()
        kernel = "none" if incremental else self.config.robust_kernel
        accepted = set(p.initial_accepted)
        outcome: SolveOutcome | None = None
        chi: dict[Cid, float] = {}
        rounds = 0
        settled = False
        banned: set[Cid] = set()  # failed the leave-one-out test, or broke others: stays out
        tentative: set[Cid] = set()  # admitted by the drift re-test, on probation
        pruning = False  # phase 1 grows with the nominal gate, phase 2 prunes (adaptive)
        budget = self.config.grow_rounds
        full = False  # this round's solve runs to convergence (else lm_round_iterations)
        round_cap = min(self.config.lm_round_iterations, self.config.lm_max_iterations)
        probe_cap = min(self.config.probe_iterations, self.config.lm_max_iterations)
        probes = 0 if incremental else self.config.probe_rounds  # batch merges only
        # a round's full solve converges at lm_round_tol (decisions need no more); the
        # answer is solved to lm_relative_error_tol after the loop
        decide = dataclasses.replace(self.config, lm_relative_error_tol=max(
            self.config.lm_round_tol, self.config.lm_relative_error_tol))
        looser = session is None and (decide.lm_relative_error_tol
                                      != self.config.lm_relative_error_tol)
        coarse = False  # the last solve converged only to lm_round_tol
        for rounds in range(1, self.config.grow_rounds + self.config.verify_rounds + 1):  # noqa: B007
            outcome = self._solve(p, accepted, estimate, kernel, session,
                                  None if full else round_cap, decide if full else None)
            if outcome.values is None:
                return self._failed(outcome, t0)
            estimate = outcome.values  # an iteration cap mid-way still improved it: go on
            cut = not full and not outcome.converged  # decide nothing final on it
            coarse = full and looser
            full = False
            if self.config.leave_one_out and kernel == "none":
                banned |= self._loo_rejects(p, accepted, estimate, session, rounds == 1)
            new, chi = p.verify(estimate, adaptive=pruning,
                                accepted=None if pruning else accepted)
            if (rounds == 1 and self.config.grow_gate_calibrated and self.config.adaptive_gate
                    and not pruning):  # grow at the scale the consensus set shows
                p.calibrate(chi, p.initial_accepted)
                p.grow_gates = (p.gate_pose, p.gate_tag)
                new, chi = p.verify(estimate, adaptive=False, accepted=accepted)
            if tentative:  # did last round's re-tested closures break accepted ones?
                broken = (accepted - tentative) - new
                if broken:
                    banned |= _outvoted(broken, tentative & new)
                    new -= banned
                tentative = set()
            if not pruning:
                tentative = p.retested - banned
            grown = new - banned == accepted or rounds >= budget
            admitted: set[Cid] = set()
            if grown and not cut and not pruning and probes > 0:
                if self.config.adaptive_gate:  # the probe's gate: the data's residual scale
                    p.calibrate(chi, p.initial_accepted)
                admitted = self._probe(p, accepted, estimate, probe_cap) - banned
                probes = probes - 1 if admitted else 0  # again while it admits some
            if grown and cut:  # settle only on a solved-out estimate: once more, in full
                full = True
            elif admitted:
                tentative = admitted
                new = accepted | admitted
            elif grown and not pruning and self.config.adaptive_gate:
                pruning = True
                budget = rounds + self.config.verify_rounds
                p.calibrate(chi, p.initial_accepted)
                new, chi = p.verify(estimate, adaptive=True)
            elif rounds >= budget:
                accepted = new - banned
                break
            new -= banned
            settled = new == accepted and not full
            if settled:
                break
            accepted = new
        snooped = (self._snoop(p, accepted, estimate, banned,
                               outcome if kernel == "none" and not coarse else None)
                   if session is None and self.config.snoop_rounds > 0 and settled
                   and estimate is not None and any(c[0] == "closure" for c in accepted)
                   else None)
        if snooped is not None and (snooped_values := snooped[1].values) is not None:
            accepted, outcome = snooped
            estimate = snooped_values
            _, chi = p.verify(snooped_values)
            coarse = False
        detached = self._detach_unlinked(p, accepted)
        if (kernel != "none" or not settled or detached or coarse
                or (outcome is not None and not outcome.converged)):
            outcome = self._solve(p, accepted, estimate, "none", session)
            if outcome.values is None:
                return self._failed(outcome, t0)
            estimate = outcome.values
            _, chi = p.verify(estimate)
        assert outcome is not None and estimate is not None
        # self._last_wanted: the factors of the solve that gave estimate (_read_out reads
        # the same)
        strain = (self._strain(p, self._last_wanted, estimate)
                  if session is None and self.config.second_start and outcome.converged
                  and any(c[0] == "closure" for c in accepted) else None)
        if strain is not None:
            second = chordal_second_start(_graph_of(self._last_wanted), estimate,
                                          outcome.error, p.dim, self.config)
            note = f"; an odometry edge strained to chi2 {strain[1]:.3g} ({strain[0]})"
            if second is not None and second.values is not None:
                outcome, estimate = second, second.values
                accepted, outcome, estimate = self._reverify(p, accepted, banned, outcome,
                                                             estimate)
                _, chi = p.verify(estimate)
                outcome.message += note
            else:
                outcome.message += note + ": a chordal start did no better"
        result = self._read_out(p, estimate, accepted, chi, session)
        result.converged = outcome.converged
        result.incremental = session is not None
        result.iterations = outcome.iterations
        result.final_error = outcome.error
        result.message = f"{outcome.message}; {rounds} verification round(s)"
        if self.config.own_scale_gates:
            result.message += f"; {p.own.reason}"
        result.wall_time_s = time.perf_counter() - t0
        self._last_good = result
        return result

    def _solve(self, p: MergeProblem, accepted: set[Cid], estimate: gtsam.Values | None,
               kernel: str, session: IsamSession | None,
               max_iterations: int | None = None,
               config: MappingConfig | None = None) -> SolveOutcome:
        """Solve the accepted set: in full (solve_lm, with config's tolerances if given),
        or at most max_iterations of LM (a verification round's estimate; ISAM2 sessions
        ignore both)."""
        wanted, initial = _factors_and_values(p, accepted, estimate, kernel)
        self._last_wanted = wanted
        if session is not None:
            return session.update(wanted, initial)
        self._graph = graph = _graph_of(wanted)
        if max_iterations is not None:
            return solve_lm_round(graph, initial, self.config, max_iterations)
        return solve_lm(graph, initial, config or self.config, p.dim)

    def _probe(self, p: MergeProblem, accepted: set[Cid], estimate: gtsam.Values,
               round_cap: int) -> set[Cid]:
        """Rejected closures (both frames aligned) that pass the chi2 gate (calibrated to
        the data's residual scale when adaptive_gate) against a solve of the accepted set
        plus the likeliest of them under the DCS kernel.

        Each was tested against an estimate without it, where a region that only the
        rejected closures hold together is bent: on maps with precise, anisotropic
        closures (one direction known to a millimetre) every true closure of that region
        then fails, and none comes back. Solved together, the true ones pull the region
        into shape while DCS scales each closure's pull down by how far it is from the
        estimate, so random closures barely move it (Agarwal et al., ICRA 2013); each
        candidate is then judged by its plain chi2 at that estimate, and the accepted set
        grows again from there (they are on probation like drift re-tested ones).
        At most as many candidates as closures are accepted and probe_max_per_pose per
        pose (at least probe_min), those the estimate's drift explains best
        (innovation_chi2): with 90% random closures, all of them would cost minutes of
        fill-in and outnumber the true ones.
        With probe_confirm, a candidate that passes must also be pairwise consistent (PCM
        at the estimate without the candidates, MergeProblem._confirmed) with another
        that passes, the drone pair's drift between them allowed, or (probe_support) with
        an accepted closure of the pair, no drift allowed: the true closures of a bent
        region ask for the same correction of it, a random closure that the DCS solve
        bent the map towards asks for its own (on intel such closures fit within 0.06 of
        chi2 at the probe's solve and cost 0.17-0.50 m of ATE).
        Candidates beyond the DCS solve's reach join the plain tier when they are a
        revisit closed several times (_far_revisits, probe_far_agree).
        """
        innov = p.innovation_chi2(estimate, accepted)
        ranked = sorted((float(innov[i]), cl.cid) for i, cl in enumerate(p.closures)
                        if cl.cid not in accepted and p.known[cl.drone] and p.known[cl.other])
        n_poses = sum(p.data[d].n_kf for d in p.ids)
        n_max = max(min(sum(1 for c in accepted if c[0] == "closure"),
                        int(self.config.probe_max_per_pose * n_poses)), self.config.probe_min)
        cands = frozenset(cid for _, cid in ranked[:n_max])
        if not cands:
            return set()
        gate = p.gate_pose  # the nominal gate, or the calibrated one when lower
        loose = p.loose_closure_chi2(estimate)  # what both tiers judge reach by at estimate
        # the data's residual scale: how far the gate is tightened below the nominal one
        scale = min(1.0, gate / p.gate(p.dof)) if self.config.probe_reach_scaled else 1.0
        active = self._probe_solve(p, accepted, estimate, loose, cands, gate, round_cap, scale)
        chi, probed = active if active is not None else ({}, frozenset())
        far = (self._far_revisits(p, estimate, cands - probed, gate)
               if self.config.probe_plain else frozenset())
        if active is None and not far:
            return set()
        held = _by_pair(p, [i for i, cl in enumerate(p.closures) if cl.cid in accepted]
                        if self.config.probe_support else [])
        if self.config.probe_plain:
            chi = self._probe_plain(p, accepted, estimate, loose, chi, probed, held, gate,
                                    round_cap, far)
        probed |= far
        passed = [i for i, cl in enumerate(p.closures)
                  if cl.cid in probed and chi.get(cl.cid, math.inf) < gate]
        if not self.config.probe_confirm:
            return {p.closures[i].cid for i in passed}
        return _agreeing(p, estimate, _by_pair(p, passed), held)

    def _probe_plain(self, p: MergeProblem, accepted: set[Cid], estimate: gtsam.Values,
                     loose: np.ndarray, chi: dict[Cid, float], probed: frozenset[Cid],
                     held: dict[tuple[int, int], list[int]], gate: float, round_cap: int,
                     far: frozenset[Cid] = frozenset()) -> dict[Cid, float]:
        """The probe's plain tier: chi with the probed closures that the DCS solve left
        over the gate but that agree with another of them or with an accepted closure of
        their drone pair (as the probe's confirmation asks) set to their chi2 at a plain
        solve of accepted plus those closures.

        A true closure that starts far (chi2 in the thousands: manhattan's closures know
        one direction to 0.35 mm) has a DCS weight of 1e-5 or less and pulls nothing in
        the DCS solve however long it runs (manhattan K=3 p=0.3: 8 true closures of one
        drone pair at chi2 1e4 after 5, 10 or 20 iterations); at full weight, together,
        they pull their region into shape and pass. Only closures that fail along their
        precise directions alone are held: weighed by their loosest precision
        (MergeProblem.loose_closure_chi2) they pass the gate (manhattan's: 0.2-1.6 against
        21), as a random closure, off in every direction, does not (parking-garage: 0.9-3
        against its calibrated 0.004; agreement alone let 166 of them into one such
        solve). Agreement then keeps lone ones out; whatever passes is still confirmed
        and on probation. loose: MergeProblem.loose_closure_chi2 at estimate. far: the
        candidates beyond the DCS solve's reach that are revisits (_far_revisits), held
        with them."""
        index = p.closure_index
        stuck = _by_pair(p, [index[c] for c in sorted(probed)
                             if chi[c] >= gate and loose[index[c]] <= gate]
                         + [index[c] for c in sorted(far)])
        group = _agreeing(p, estimate, stuck, held)
        if not group:
            return chi
        wanted, initial = _factors_and_values(p, accepted | group, estimate, "none")
        out = solve_lm_round(_graph_of(wanted), initial, self.config, round_cap)
        if out.values is None:
            return chi
        plain = p.chi2(out.values)
        return {**chi, **{c: plain[c] for c in group}}

    def _far_revisits(self, p: MergeProblem, estimate: gtsam.Values, beyond: frozenset[Cid],
                      gate: float) -> frozenset[Cid]:
        """The candidates beyond the DCS solve's reach (beyond: closure ids) that at least
        probe_far_agree others of them in their drone pair agree with, no drift allowed
        (PCM at estimate): one revisit closed by several closures at once.

        A bent region's true closures can start so far off (gtsam's w20000, K=3 p 0: 13
        adjacent closures between drones 0 and 2 at chi2 1.1e4-1.6e4, their residual at
        the outlier-free optimum 0.001-0.15) that no DCS weight pulls them, and, failing
        in every direction, the plain tier's precise-direction rule does not hold them
        either. A revisit closed several times agrees with itself without any drift,
        which random closures, each between its own pair of places, do not."""
        need = self.config.probe_far_agree
        if need < 1 or len(beyond) < 1 + need:
            return frozenset()
        index = p.closure_index
        out: set[Cid] = set()
        for pair, idx in sorted(_by_pair(p, [index[c] for c in sorted(beyond)]).items()):
            if len(idx) > need:
                out |= p._confirmed(estimate, pair, idx, min_agree=need)
        return frozenset(out)

    def _probe_solve(self, p: MergeProblem, accepted: set[Cid], estimate: gtsam.Values,
                     loose: np.ndarray, cands: frozenset[Cid], gate: float, round_cap: int,
                     scale: float = 1.0) -> tuple[dict[Cid, float], frozenset[Cid]] | None:
        """The probe's DCS solve of accepted plus the candidates within reach, in tiers:
        (every closure's chi2 at its last estimate, the candidates it held), or None when
        no candidate is within reach or a solve failed.

        Within reach: a DCS weight of at least probe_min_dcs_weight at the estimate the
        tier starts from, for the closure's residual weighed by its loosest precision
        (MergeProblem.loose_closure_chi2 <= dcs_phi (2 / sqrt(w) - 1), and never below the
        gate, so a candidate left out cannot have passed: the loose chi2 is at most the
        chi2). DCS scales a closure's pull by that weight, so one far outside moves
        nothing, but each is a long-range edge that makes the factorisation dense:
        hundreds of random closures cost 1.1 s per LM iteration on torus3D against 0.2 s
        without them. A candidate an earlier tier's solve brings within reach joins the
        next; at most probe_tiers solves. loose: MergeProblem.loose_closure_chi2 at
        estimate. scale (probe_reach_scaled): the reach times the closure gate's
        tightening, the data's residual scale, so it is judged as the gate is: where the
        stated covariances overstate the noise 560-fold (gtsam's w10000, unit
        information), every random closure within 44 m was within an unscaled reach, and
        the probe held 1,000 of them (5-6 s per 5-iteration solve, 1.2 s without them).
        """
        w = self.config.probe_min_dcs_weight
        reach = max(self.config.dcs_phi * scale * (2.0 / math.sqrt(w) - 1.0), gate)
        index = p.closure_index

        def within(at: np.ndarray, among: frozenset[Cid]) -> frozenset[Cid]:
            return frozenset(c for c in among if at[index[c]] <= reach)

        probed = within(loose, cands)
        if not probed:
            return None
        values, chi = estimate, {}
        for tier in range(self.config.probe_tiers):
            wanted, initial = _factors_and_values(p, accepted, values, "none", probed)
            out = solve_lm_round(_graph_of(wanted), initial, self.config, round_cap)
            if out.values is None:
                return None
            values = out.values
            chi = p.chi2(values)
            joining = within(p.loose_closure_chi2(values), cands - probed)
            if not joining or tier + 1 == self.config.probe_tiers:
                break
            probed |= joining
        return chi, probed

    def _snoop(self, p: MergeProblem, accepted: set[Cid], estimate: gtsam.Values,
               banned: set[Cid], settled: SolveOutcome | None = None
               ) -> tuple[set[Cid], SolveOutcome] | None:
        """Data snooping on the settled set: drop the accepted closure the others predict
        worst while it fails the gate (MergeProblem.snoop_gate), one per round, re-testing
        the rest at each
        estimate without it; (accepted, outcome) or None if nothing was dropped (or a
        solve failed).

        The verification tests a closure's chi2 at an estimate that holds it. A closure
        that alone closes its cycle (sparse graphs, robots linked by odometry only) bends
        that estimate until its own residual looks small: a random closure passes at chi2
        13 where the outlier-free optimum puts it at 456 (gtsam's pose2example, K=3). The
        deleted residual asks how well the others predict it: the linearised one (one
        factorisation, droneswarm.mapping.leave_one_out.loo_chi2) ranks the accepted
        closures, and the worst is judged by its innovation chi2 at a solve without it
        (innovation_chi2), as a rotation error of a radian is far from linear (unless
        the linearised one is under _EXACT_FROM of the gate). Only
        closures whose chi2 is above snoop_min_chi2 times the gate are examined (one below
        fails the deleted test only at a leverage above 1 - snoop_min_chi2; on graphs
        whose covariances overstate the noise that is none, and no marginals). Dropping
        only the worst each time keeps an outlier's pull on its neighbours from condemning
        them with it (Baarda's iterative data snooping). Dropped closures stay out
        (reported with that chi2). settled: the plain (no kernel) solve of `accepted` that
        the verification settled on, if it was one (self._graph is its graph): not
        solved again.
        """
        out: set[Cid] = set()
        current = set(accepted)
        gate = p.snoop_gate(sum(1 for c in current if c[0] == "closure"))
        solved = (settled if settled is not None and settled.converged
                  and settled.values is not None
                  else self._solve(p, current, estimate, "none", None))
        if solved.values is None:
            return None
        state = (solved, self._graph, self._last_wanted)
        for _ in range(self.config.snoop_rounds):
            solved, graph, wanted = state
            assert solved.values is not None
            at = p.chi2(solved.values)
            low = self.config.snoop_min_chi2 * gate
            fs = {cid: f for cid, f in wanted if cid[0] == "closure" and at[cid] > low}
            if not fs:
                break
            try:
                loo = loo_chi2(graph, solved.values, fs)
            except RuntimeError:  # no marginals (singular): nothing to judge by
                break
            worst = max(sorted(fs), key=lambda c: loo[c])
            if loo[worst] < _EXACT_FROM * gate:  # far inside: no solve without it needed
                break
            without = self._solve(p, current - {worst}, solved.values, "none", None)
            if without.values is None:
                break
            try:
                innov = innovation_chi2(self._graph, without.values, fs[worst])
            except RuntimeError:
                break
            if innov <= gate:
                break
            current.discard(worst)
            out.add(worst)
            p.loo[worst] = innov
            state = (without, self._graph, self._last_wanted)
            again, _ = p.verify(without.values, adaptive=True)
            again -= banned | out
            if again != current:  # the estimate without it lets others back in (or out)
                current = again
                solved = self._solve(p, current, without.values, "none", None)
                if solved.values is None:
                    return None
                state = (solved, self._graph, self._last_wanted)
        solved, self._graph, self._last_wanted = state
        if not out:
            return None
        p.gate_loo = min(p.gate_loo, gate)
        return current, solved

    def _reverify(self, p: MergeProblem, accepted: set[Cid], banned: set[Cid],
                  outcome: SolveOutcome, estimate: gtsam.Values
                  ) -> tuple[set[Cid], SolveOutcome, gtsam.Values]:
        """Verification rounds (the pruning gates) from an estimate in another basin
        than the one the accepted set was decided in: closures rejected there may pass
        here, accepted ones may fail; once the set settles, one probe (_probe) of the
        rejected ones at this estimate, whose admissions must pass the next round. At
        most verify_rounds solves, each in full. Banned closures stay out.
        (accepted, outcome, estimate)."""
        probed = self.config.probe_rounds < 1
        cap = min(self.config.probe_iterations, self.config.lm_max_iterations)
        for _ in range(self.config.verify_rounds):
            new, _ = p.verify(estimate, adaptive=True)
            new -= banned
            if new == accepted:
                if probed:
                    break
                probed = True
                admitted = self._probe(p, accepted, estimate, cap) - banned
                if not admitted:
                    break
                new = accepted | admitted
            nxt = self._solve(p, new, estimate, "none", None)
            if nxt.values is None or not nxt.converged:
                break
            accepted, outcome, estimate = new, nxt, nxt.values
        return accepted, outcome, estimate

    def _strain(self, p: MergeProblem, wanted: list[tuple[Cid, F.Factor]],
                estimate: gtsam.Values) -> tuple[tuple, float] | None:
        """The trusted edge (odometry, the drones' own known closures, links) of wanted
        (the factors solved for estimate) that fails the strain gate worst at estimate, as
        (its id, its chi2), or None when all pass.

        Verification judges only the closures; an odometry edge far over the gate at a
        converged solve says the estimate is strained, the mark of another basin than
        the optimum (gtsam's w20000, K=3 p 0: an odometry edge at chi2 30.5, the estimate
        28 m off where a chordal start finds the optimum). The strain gate: the nominal
        pose gate (21.1 there), or adaptive_gate_factor times the calibrated one where
        that is lower (graphs whose covariances overstate the noise): an edge just over
        the calibrated gate (sphere_smallnoise: 0.095 against 0.086) is the tail of the
        noise, not a strain."""
        worst: tuple[tuple, float] | None = None
        gate = min(p.gate(p.dof), self.config.adaptive_gate_factor * p.gate_pose)
        for fid, f in wanted:
            if fid[0] not in ("edge", "link"):  # a drone's own edges, odometry across drones
                continue
            chi2 = 2.0 * float(f.error(estimate))
            if chi2 > gate and (worst is None or chi2 > worst[1]):
                worst = (fid, chi2)
        return worst

    def _detach_unlinked(self, p: MergeProblem, accepted: set[Cid]) -> bool:
        """Aligned drones that no accepted constraint joins to the root lose their frame
        (they were placed by constraints the verification rejected). True if any did."""
        links = [(cl.drone, cl.other) for cl in p.links]
        links += [(cl.drone, cl.other) for cl in p.closures if cl.cid in accepted]
        by_tag: dict[int, list[int]] = {}
        for cid in accepted:
            if cid[0] == "tag":
                by_tag.setdefault(cid[2], []).append(cid[1])
        for ds in by_tag.values():
            links += [(ds[0], e) for e in ds[1:]]
        links += [(WORLD, d) for d in p.priors]
        reach = connected_to(p.root, links)
        changed = False
        for d in p.ids:
            if p.known[d] and d not in reach and d not in p.priors:
                p.known[d] = False
                p.frame_reasons[d] = ("the constraints that aligned it were rejected by "
                                      "verification; no accepted one links it")
                changed = True
        return changed

    def _loo_rejects(self, p: MergeProblem, accepted: set[Cid], values: gtsam.Values,
                     session: IsamSession | None, calibrate: bool) -> set[Cid]:
        """Accepted closures the rest of the graph does not predict (leave_one_out)."""
        graph = session.isam.getFactorsUnsafe() if session is not None else self._graph
        fs = {cid: f for cid, f in self._last_wanted if cid[0] == "closure"}
        if not fs:
            return set()
        try:
            loo = loo_chi2(graph, values, fs)
        except RuntimeError:
            return set()
        if calibrate:
            trusted = [loo[c] for c in fs if c in p.initial_accepted]
            p.gate_loo = p.gate(p.dof)
            if len(trusted) >= self.config.adaptive_gate_min and self.config.adaptive_gate:
                p.gate_loo = min(p.gate_loo, self.config.adaptive_gate_factor
                                 * float(np.quantile(trusted, 0.99)))
        p.loo = loo
        return {c for c, v in loo.items() if v > p.gate_loo}

    def _failed(self, outcome: SolveOutcome, t0: float) -> MergeResult:
        self._isam = None  # rebuild next time
        self._isam_state = None
        if self._last_good is None:
            return MergeResult(converged=False, wall_time_s=time.perf_counter() - t0,
                               message=f"{outcome.message}; no earlier estimate to keep")
        kept = copy.copy(self._last_good)  # no estimate at all now: the last good one
        kept.converged = False
        kept.message = f"{outcome.message}; kept the last good estimate"
        kept.wall_time_s = time.perf_counter() - t0
        return kept

    # -- outputs --
    def _read_out(self, p: MergeProblem, values: gtsam.Values, accepted: set[Cid],
                  chi: dict[Cid, float], session: IsamSession | None) -> MergeResult:
        r = MergeResult()
        for d in p.ids:
            dd = p.data[d]
            poses = np.array([from_gtsam(values.atPose2(F.pose_key(d, k)) if p.dim == 2
                                         else values.atPose3(F.pose_key(d, k)))
                              for k in range(dd.n_kf)])
            r.keyframe_poses_world[d] = poses
            r.keyframe_times_us[d] = dd.kf_times_us.copy()
            w = poses[-1] @ inverse(dd.kf_poses[-1])
            r.world_from_local[d] = project_yaw(w) if self.config.gravity_aligned else w
            r.frame_known[d] = bool(p.known[d])
            if d in p.frame_reasons:
                r.frame_reasons[d] = p.frame_reasons[d]
        for t in sorted(p.tag_drones):
            if not any(p.known[d] for d in p.tag_drones[t]):
                continue  # seen only from frames that are not aligned: no world position
            if values.exists(F.tag_key(t)):
                r.landmarks_world[t] = np.asarray(values.atPoint3(F.tag_key(t)), dtype=float)
        if self.config.compute_marginals:
            self._marginals(p, values, r, session)
        r.constraints = self._reports(p, accepted, chi)
        r.rejected_closures_per_drone = {d: 0 for d in p.ids}
        for c in r.constraints:
            if c.status == "rejected":
                r.rejected_closures_per_drone[c.drone_id] += 1
        return r

    def _marginals(self, p: MergeProblem, values: gtsam.Values, r: MergeResult,
                   session: IsamSession | None) -> None:
        try:
            cov: Callable[[int], np.ndarray] = (
                session.isam.marginalCovariance if session is not None
                else marginal_covariance(self._graph, values))
            for t in r.landmarks_world:
                r.landmark_cov[t] = np.asarray(cov(F.tag_key(t)))
            for d in p.ids:
                r.latest_pose_cov[d] = np.asarray(cov(F.pose_key(d, p.data[d].n_kf - 1)))
                r.observed_pose_cov[d] = {int(k): np.asarray(cov(F.pose_key(d, int(k))))
                                          for k in np.unique(p.data[d].o_kf)}
        except RuntimeError as e:
            r.message += f" (marginals unavailable: {str(e).strip()[:120]})"

    def _reports(self, p: MergeProblem, accepted: set[Cid],
                 chi: dict[Cid, float]) -> list[ConstraintReport]:
        out = []
        g_pose, g_tag = p.gate_pose, p.gate_tag
        for cl in p.closures:
            ok = cl.cid in accepted
            loo = p.loo.get(cl.cid, 0.0)
            reason = "" if ok else (
                "drone quarantined: most of its constraints failed"
                if {cl.drone, cl.other} & p.quarantined
                else "frame not aligned" if not (p.known[cl.drone] and p.known[cl.other])
                else f"leave-one-out chi2 {loo:.3g} > gate {p.gate_loo:.3g}"
                if loo > p.gate_loo
                else f"chi2 {chi.get(cl.cid, float('nan')):.3g} > gate {g_pose:.3g}")
            out.append(ConstraintReport("closure", cl.drone, cl.edge, cl.other,
                                        "accepted" if ok else "rejected", reason,
                                        float(chi.get(cl.cid, float("nan")))))
        for cl in p.pending:
            out.append(ConstraintReport("closure", cl.drone, cl.edge, cl.other, "pending",
                                        f"keyframe {cl.to_kf} of drone {cl.other} not received"))
        for cid in p.tag_groups:
            _, d, t = cid
            ok = cid in accepted
            reason = "" if ok else (
                "drone quarantined: most of its constraints failed" if d in p.quarantined
                else "frame not aligned" if not p.known[d]
                else f"chi2 {chi.get(cid, float('nan')):.3g} > gate {g_tag:.3g}")
            out.append(ConstraintReport("landmark", d, t, -1, "accepted" if ok else "rejected",
                                        reason, float(chi.get(cid, float("nan")))))
        return out


def _by_pair(p: MergeProblem, idx: list[int]) -> dict[tuple[int, int], list[int]]:
    """Closure indices (into p.closures) grouped by drone pair (lower id first)."""
    out: dict[tuple[int, int], list[int]] = {}
    for i in idx:
        cl = p.closures[i]
        out.setdefault((min(cl.drone, cl.other), max(cl.drone, cl.other)), []).append(i)
    return out


def _agreeing(p: MergeProblem, estimate: gtsam.Values, by_pair: dict[tuple[int, int], list[int]],
              held: dict[tuple[int, int], list[int]]) -> set[Cid]:
    """The closures of by_pair pairwise consistent (PCM at estimate) with another of their
    pair, the pair's drift between them allowed, or with one of held of the pair (the
    accepted closures), no drift allowed."""
    out: set[Cid] = set()
    for pair, idx in sorted(by_pair.items()):
        out |= p._confirmed(estimate, pair, idx, drift=True)
        out |= p._confirmed(estimate, pair, idx, support=tuple(held.get(pair, ())))
    return out


def _outvoted(broken: set[Cid], held: set[Cid]) -> set[Cid]:
    """Which side of a probation conflict stays out for good: the re-tested (probed)
    closures that passed a round, `held`, broke `broken`, accepted closures that passed
    the round before without them. Each side passes its gates at an estimate without
    the other, so they are two consensus hypotheses, and the larger one wins, as PCM's
    largest consistent set does; a tie keeps what was accepted first.

    Always keeping the earlier side let one random closure, admitted first into a drone
    pair whose true closures all failed against a bent estimate, veto the 107 true ones
    the probe brought back (M3500 K=3 p 0.3 seed 5: 0.44 m of ATE, precision 0.65)."""
    return set(broken) if len(held) > len(broken) else set(held)


def _factors_and_values(p: MergeProblem, accepted: set[Cid], estimate: gtsam.Values | None,
                        kernel: str, probed: frozenset[Cid] = frozenset()
                        ) -> tuple[list[tuple[Cid, F.Factor]], gtsam.Values]:
    """The factors of the accepted set (and of probed closures, under DCS) with the
    anchors of floating components, and initial values for every key they use."""
    wanted = p.factors(accepted, kernel, probed)
    initial = p.initial_values(accepted | probed, estimate)
    return wanted + float_anchors(wanted, initial, p), initial


def _graph_of(wanted: list[tuple[Cid, F.Factor]]) -> gtsam.NonlinearFactorGraph:
    graph = gtsam.NonlinearFactorGraph()
    for _, f in wanted:
        graph.add(f)
    return graph
