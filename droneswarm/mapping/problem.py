"""MergeProblem: one snapshot of all drones' data turned into factors, guesses and tests.

Steps (the merger runs them in this order):
1. local refinement: each drone's own graph (odometry + its own loop closures) is solved
   alone, so alignment works on the best local shape (cached per drone version);
2. inter-robot constraints: closures to other drones' keyframes, and shared tags (a tag
   seen by two or more drones; a tag only one drone saw is a plain local landmark); with
   own_scale_gates, the residual scale of the drones' own graphs at their refined solves
   (droneswarm.mapping.own_scale), which no inter-robot outlier reaches, tightens the
   closure gates (PCM where no drone measures its own scale, grow, prune, probe);
3. robust initial alignment (droneswarm.mapping.alignment) -> world_from_local guesses and
   the initially accepted constraints (the consensus sets on the alignment tree);
4. `factors(accepted)` lists the factors in canonical order (drone id, item index), so the
   same set of submaps gives the same graph on every replica, whatever the arrival order;
5. `chi2(values)` re-tests every provisional constraint against an estimate (the
   verification the merger iterates to a fixed point).
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from droneswarm.mapping import factors as F
from droneswarm.mapping.alignment import (
    WORLD,
    Correspondences,
    Link,
    PairAlignment,
    agreeing_rows,
    fit_pair,
    grow_frames,
)
from droneswarm.mapping.config import MappingConfig
from droneswarm.mapping.consistency import PairNoise, consistency_of
from droneswarm.mapping.drift import Drift, closure_scale2, cov_traces, drift_of
from droneswarm.mapping.errors import MappingError
from droneswarm.mapping.geometry import from_gtsam, inverse, project_yaw, to_gtsam
from droneswarm.mapping.own_scale import NOT_MEASURED, OwnScale, own_scale
from droneswarm.mapping.pair_scale import PairClosures, pair_scale
from droneswarm.mapping.store import DroneData
from droneswarm.mapping.submap import EdgeKind, dof_of
from droneswarm.rotations import rotation_angle
from droneswarm.stats import chi2_ppf

Cid = tuple[str, int, int]  # ("closure", drone, edge index) | ("tag", drone, tag id)


@dataclass(frozen=True)
class FramePrior:
    """GPS-given world_from_local (4, 4) of a drone and its sigmas. every_keyframe: the
    prior holds each keyframe (GPS-aided odometry does not drift), not only the first."""

    world_from_local: np.ndarray
    sigma_m: float
    sigma_rad: float
    every_keyframe: bool = False


@dataclass(frozen=True)
class InterClosure:
    cid: Cid
    drone: int
    edge: int
    other: int
    to_kf: int


def refine_local(d: DroneData, config: MappingConfig) -> np.ndarray:
    """(n, 4, 4) local poses after solving the drone's own graph (odometry + own closures)."""
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    graph.add(F.prior(F.pose_key(d.drone_id, 0), d.kf_poses[0], config.anchor_sigma_m,
                      config.anchor_sigma_rad, d.dim))
    for e in np.flatnonzero(d.intra_mask()):
        graph.add(F.between(F.pose_key(d.drone_id, d.e_from[e]),
                            F.pose_key(d.drone_id, d.e_to[e]), d.e_rel[e],
                            F.gaussian(d.e_cov[e]), d.dim))
    for k in range(d.n_kf):
        values.insert(F.pose_key(d.drone_id, k), to_gtsam(d.kf_poses[k], d.dim))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(config.lm_max_iterations)
    params.setRelativeErrorTol(config.lm_relative_error_tol)
    try:
        out = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    except RuntimeError:
        return d.kf_poses.copy()
    return np.array([from_gtsam(_pose(out, F.pose_key(d.drone_id, k), d.dim))
                     for k in range(d.n_kf)])


def _pose(values: gtsam.Values, key: int, dim: int) -> gtsam.Pose2 | gtsam.Pose3:
    return values.atPose2(key) if dim == 2 else values.atPose3(key)


@dataclass(frozen=True)
class _ClosureArrays:
    """What MergeProblem._closure_residuals needs of the (fixed) closures, built once.

    Only the keyframes closures touch are read from an estimate, each once (ais2klinik:
    1.6k of 15k poses, read 63 times a merge); ia / ib are each closure's two rows."""

    info: np.ndarray  # (n, dof, dof) each closure's information matrix
    zinv: np.ndarray  # (n, 4, 4) the inverse of each closure's measured relative pose
    ends: list[tuple[int, int]]  # (drone, keyframe) of every keyframe a closure touches
    ia: np.ndarray  # (n,) the row in ends of each closure's own keyframe
    ib: np.ndarray  # (n,) the row of the keyframe it closes on


class MergeProblem:
    """See the module docstring. drones: id -> data; local: id -> refined (n, 4, 4)."""

    def __init__(self, drones: dict[int, DroneData], local: dict[int, np.ndarray],
                 priors: dict[int, FramePrior], config: MappingConfig) -> None:
        self.config = config
        self.ids = sorted(d for d in drones if drones[d].n_kf > 0)
        self.data = {d: drones[d] for d in self.ids}
        dims = {self.data[d].dim for d in self.ids}
        if len(dims) > 1:
            raise MappingError(f"cannot merge 2D and 3D submaps together (dims {sorted(dims)})")
        self.dim = dims.pop() if dims else 3
        self.dof = dof_of(self.dim)
        self.local = {d: local[d] for d in self.ids}
        self.priors = {d: p for d, p in priors.items() if d in self.data}
        self.closures: list[InterClosure] = []
        self.links: list[InterClosure] = []  # inter-robot odometry: trusted like odometry
        self.pending: list[InterClosure] = []
        self.own = (own_scale(self.data, self.local, config.own_scale_min_dof,
                              config.own_scale_confidence, config.own_scale_floor,
                              config.chi2_quantile)
                    if config.own_scale_gates else NOT_MEASURED)
        self._collect_closures()
        if config.own_scale_gates and config.pair_scale_gates and not self.own.applied:
            self.own = self._pair_scale(self.own)
        scales = {d: closure_scale2(self.data[d], self.local[d]) for d in self.ids}
        known_scales = [v for v in scales.values() if v is not None]
        # a drone too few own closures measure takes the others' scale, else the fleet's
        pooled = float(np.median(known_scales)) if known_scales else self.own.factor
        self.drift: dict[int, Drift] = {
            d: drift_of(self.data[d], pooled if (v := scales[d]) is None else v)
            for d in self.ids}
        self.tag_drones: dict[int, list[int]] = {}
        for d in self.ids:
            for t in sorted(set(self.data[d].o_tag.tolist())):
                self.tag_drones.setdefault(int(t), []).append(d)
        self.shared_tags = {t for t, ds in self.tag_drones.items() if len(ds) > 1}
        self.tag_groups: list[Cid] = [("tag", d, t) for t in sorted(self.shared_tags)
                                      for d in self.tag_drones[t]]
        self.tag_groups.sort(key=lambda c: (c[1], c[2]))
        self._factor_memo: dict[tuple[int, int, str], F.Factor] = {}
        self._own_edge_memo: dict[int, list[tuple[int, bool, tuple, F.Factor]]] = {}
        self._keys_memo: dict[tuple, tuple[int, ...]] = {}
        self._closure_index: dict[Cid, int] | None = None
        self._closure_arrays: _ClosureArrays | None = None
        self._loosest: np.ndarray | None = None  # each closure's smallest information eigenvalue
        self._path_cache: dict[int, np.ndarray] = {}
        self.frames: dict[int, np.ndarray] = {}
        self.known: dict[int, bool] = {}
        self.tree: list[PairAlignment | Link] = []
        self.root = WORLD
        self.frame_reasons: dict[int, str] = {}
        self.initial_accepted: set[Cid] = set()
        self.gate_pose, self.gate_tag = self.closure_gate(), self.gate(3)
        self.gate_loo = self.gate(self.dof)
        self.grow_gates: tuple[float, float] | None = (  # the grow phase's, when set
            (self.gate_pose, self.gate_tag) if self.gate_pose < self.gate(self.dof) else None)
        self.quarantined: set[int] = set()
        self.retested: set[Cid] = set()  # admitted by the drift re-test in the last verify
        self.loo: dict[Cid, float] = {}

    # -- step 2 --
    def _collect_closures(self) -> None:
        for d in self.ids:
            dd = self.data[d]
            for e in np.flatnonzero(~dd.intra_mask()):
                c = InterClosure(("closure", d, int(e)), d, int(e), int(dd.e_to_drone[e]),
                                 int(dd.e_to[e]))
                other = self.data.get(c.other)
                if other is None or c.to_kf >= other.n_kf:
                    self.pending.append(c)
                elif dd.e_kind[e] == EdgeKind.ODOMETRY:
                    self.links.append(InterClosure(("link", d, int(e)), d, int(e), c.other,
                                                   c.to_kf))
                else:
                    self.closures.append(c)

    def _pair_scale(self, own: OwnScale) -> OwnScale:
        """own, or where the drones' own graphs measured nothing, the factor the tightest
        large cluster of one drone pair's closures shows (droneswarm.mapping.pair_scale)."""
        pairs = []
        for (r, s), c in sorted(self._closure_pairs().items()):
            if len(c.ids) < self.config.pair_scale_min_closures:
                continue
            p, q, h, _ = c.arrays()
            dr, ds = drift_of(self.data[r], 1.0), drift_of(self.data[s], 1.0)
            noise = PairNoise(np.array(c.var_t), np.array(c.var_r), dr.rho_t_m2_per_m,
                              ds.rho_t_m2_per_m, dr.rho_r_rad2_per_m, ds.rho_r_rad2_per_m)
            pairs.append(PairClosures((r, s), p, q, h, noise))
        ps = pair_scale(pairs, self.config, self.config.own_scale_floor,
                        self.config.pair_scale_min_closures)
        if not ps.applied or ps.factor > self.config.pair_scale_max_factor:
            return own  # (within the estimate's own uncertainty of the stated scale)
        assert ps.pair is not None
        return OwnScale(0.0, 0, ps.factor, ps.factor, ps.factor, True, ps.pair, 0.0,
                        f"no own-graph evidence ({own.dof} redundant dof); the closures of "
                        f"drones {ps.pair[0]} and {ps.pair[1]} ({ps.members} in their tightest "
                        f"consistent set, {ps.rounds} round(s))")

    @property
    def provisional(self) -> list[Cid]:
        return [c.cid for c in self.closures] + self.tag_groups

    def tag_local_m(self, d: int, tag: int) -> np.ndarray:
        """Mean position (3,) of tag in drone d's (refined) local frame."""
        dd = self.data[d]
        sel = dd.o_tag == tag
        kf = self.local[d][dd.o_kf[sel]]
        pts = np.einsum("nab,nb->na", kf[:, :3, :3], dd.o_pos[sel]) + kf[:, :3, 3]
        return np.asarray(pts.mean(axis=0))

    # -- step 3 --
    def _noise(self, r: int, s: int, c: Correspondences) -> PairNoise:
        dr, ds = self.drift[r], self.drift[s]
        k2 = max(dr.scale2, ds.scale2)
        return PairNoise(k2 * np.array(c.var_t), k2 * np.array(c.var_r), dr.rho_t_m2_per_m,
                         ds.rho_t_m2_per_m, dr.rho_r_rad2_per_m, ds.rho_r_rad2_per_m)

    def _hypothesis(self, cl: InterClosure) -> tuple[int, int, np.ndarray, np.ndarray,
                                                     np.ndarray]:
        """(r, s, r_from_s, p in s, q in r) of an inter-robot edge, r < s."""
        a = self.local[cl.drone][self.data[cl.drone].e_from[cl.edge]]
        b = self.local[cl.other][cl.to_kf]
        z = self.data[cl.drone].e_rel[cl.edge]
        r, s = min(cl.drone, cl.other), max(cl.drone, cl.other)
        if cl.drone == r:  # a in r, b in s: r_from_s = a z b^-1
            return r, s, a @ z @ inverse(b), b[:3, 3], (a @ z)[:3, 3]
        return r, s, b @ inverse(a @ z), (a @ z)[:3, 3], b[:3, 3]  # a in s, b in r

    def _closure_pairs(self) -> dict[tuple[int, int], Correspondences]:
        """Each drone pair's (r < s) relative-pose closures as PCM takes them, one row per
        closure in closure order: the rows align() fits and pair_scale reads."""
        pairs: dict[tuple[int, int], Correspondences] = {}
        for c in self.closures:
            r, s, h, p, q = self._hypothesis(c)
            vt, vr = cov_traces(self.data[c.drone].e_cov[c.edge], self.dim)
            pairs.setdefault((r, s), Correspondences(r, s)).add(p, q, h, (c.cid,), float(vt[0]),
                                                                 float(vr[0]))
        return pairs

    def align(self) -> None:
        pairs = self._closure_pairs()
        for t in sorted(self.shared_tags):
            ds = self.tag_drones[t]
            # once per (drone, tag), not once per pair: each scans the drone's observations
            local_m = {d: self.tag_local_m(d, t) for d in ds}
            var_m2 = {d: self.tag_var_m2(d, t) for d in ds}
            for i, r in enumerate(ds):
                for s in ds[i + 1:]:
                    corr = pairs.setdefault((r, s), Correspondences(r, s))
                    var = var_m2[r] + var_m2[s]
                    corr.add(local_m[s], local_m[r], None,
                             (("tag", r, t), ("tag", s, t)), var, 0.0)
        yaw_only = self.config.gravity_aligned or self.dim == 2
        noise = {key: self._noise(key[0], key[1], c) for key, c in pairs.items()}
        fits: dict[tuple[int, int], list[PairAlignment]] = {}
        for key in sorted(pairs):
            fl = fit_pair(pairs[key], noise[key], self.config, yaw_only)
            if fl:
                fits[key] = fl
        links = []
        for ln in self.links:
            r, s, h, _, _ = self._hypothesis(ln)
            links.append(Link(r, s, project_yaw(h) if yaw_only else h))
        priors = {d: p.world_from_local for d, p in self.priors.items()}
        g = grow_frames(self.ids, pairs, noise, fits, links, priors, self.config)
        self.frames, self.known, self.tree = g.frames, g.known, g.tree
        self.root, self.frame_reasons = g.root, g.reasons
        accepted: set[Cid] = set()
        for key, fl in sorted(fits.items()):
            r, s = key
            if not (self.known[r] and self.known[s]):
                continue
            t = inverse(self.frames[r]) @ self.frames[s]
            p, q, _, _ = pairs[key].arrays()
            for f in fl:  # a consensus set the frames agree with seeds the accepted set
                ok = agreeing_rows(pairs[key], noise[key], t, p[f.inliers].mean(axis=0),
                                   q[f.inliers].mean(axis=0), self.config)
                if np.mean(ok[f.inliers]) >= 0.5:
                    for i in f.inliers[ok[f.inliers]]:
                        accepted.update(pairs[key].ids[int(i)])
        self.initial_accepted = accepted

    def tag_var_m2(self, d: int, tag: int) -> float:
        """Variance (trace, m^2) of the mean of drone d's observations of tag: the mean
        observation covariance over their number (tag_local_m is that mean)."""
        dd = self.data[d]
        sel = dd.o_tag == tag
        return float(np.trace(dd.o_cov[sel].mean(axis=0))) / max(int(np.sum(sel)), 1)

    # -- step 4 --
    def anchored(self) -> list[int]:
        """Drones that get a prior on their first keyframe (GPS, reference, or unaligned)."""
        if self.priors:
            return [d for d in self.ids if d in self.priors or not self.known[d]]
        return [d for d in self.ids if d == self.root or not self.known[d]]

    def factors(self, accepted: set[Cid], kernel: str = "none",
                probed: frozenset[Cid] = frozenset()) -> list[tuple[tuple, F.Factor]]:
        """(factor id, factor) in canonical order for the accepted provisional constraints,
        plus the closures in probed under the DCS kernel (the merger's probe solve)."""
        c = self.config
        out: list[tuple[tuple, F.Factor]] = []
        anchored = set(self.anchored())
        for d in self.ids:
            dd = self.data[d]
            k0 = F.pose_key(d, 0)
            if d in anchored:
                p = self.priors.get(d)
                if p is not None:
                    out.append((("gps", d), F.prior(k0, p.world_from_local @ self.local[d][0],
                                                    p.sigma_m, p.sigma_rad, self.dim)))
                    for k in range(1, dd.n_kf) if p.every_keyframe else ():
                        out.append((("gps", d, k), F.prior(
                            F.pose_key(d, k), p.world_from_local @ self.local[d][k],
                            p.sigma_m, p.sigma_rad, self.dim)))
                else:
                    out.append((("anchor", d), F.prior(k0, self.frames[d] @ self.local[d][0],
                                                       c.anchor_sigma_m, c.anchor_sigma_rad,
                                                       self.dim)))
            if c.gravity_aligned and self.dim == 3:  # observed at every keyframe
                out.append((("gravity", d), F.gravity(k0, c.tilt_sigma_rad)))
                out += [(("gravity", d, k), F.gravity(F.pose_key(d, k), c.tilt_sigma_rad))
                        for k in range(1, dd.n_kf)]
            for e, known, fid, f in self._own_edges(d):
                if known or ("closure", d, e) in accepted:
                    out.append((fid, f))
            for o in range(len(dd.o_kf)):
                t = int(dd.o_tag[o])
                shared = t in self.shared_tags
                if shared and ("tag", d, t) not in accepted:
                    continue
                model = F.gaussian(dd.o_cov[o])
                if shared:
                    model = F.robust(model, kernel, c.dcs_phi)
                out.append((("obs", d, o), F.landmark(F.pose_key(d, dd.o_kf[o]), F.tag_key(t),
                                                      dd.o_pos[o], model)))
        for cl in self.links:
            out.append((cl.cid, self._edge_factor(cl.drone, cl.edge)))
        for cl in self.closures:
            if cl.cid not in accepted and cl.cid not in probed:
                continue
            out.append((cl.cid, self._edge_factor(cl.drone, cl.edge,
                                                  "dcs" if cl.cid in probed else kernel)))
        return out

    def _own_edges(self, d: int) -> list[tuple[int, bool, tuple, F.Factor]]:
        """(edge, known inlier, factor id, factor) of drone d's own edges in edge order,
        built once: every verification round lists them again."""
        got = self._own_edge_memo.get(d)
        if got is None:
            dd = self.data[d]
            trust = self.config.trust_intra_closures
            got = [(int(e), bool(dd.e_kind[e] == EdgeKind.ODOMETRY or trust), ("edge", d, int(e)),
                    self._edge_factor(d, int(e))) for e in np.flatnonzero(dd.intra_mask())]
            self._own_edge_memo[d] = got
        return got

    @property
    def closure_index(self) -> dict[Cid, int]:
        """closure id -> its index in self.closures (the closures are fixed)."""
        if self._closure_index is None:
            self._closure_index = {cl.cid: i for i, cl in enumerate(self.closures)}
        return self._closure_index

    def factor_keys(self, fid: tuple, f: F.Factor) -> tuple[int, ...]:
        """The keys of factor f, whose id is fid (an id names the same keys in every
        round), remembered: reading them from a GTSAM factor costs a call per factor."""
        keys = self._keys_memo.get(fid)
        if keys is None:
            keys = self._keys_memo[fid] = tuple(int(k) for k in f.keys())
        return keys

    def _edge_factor(self, d: int, e: int, kernel: str = "none") -> F.Factor:
        """The between factor of drone d's edge e (to the keyframe and drone the edge
        names), built once per kernel: the verification rounds rebuild the graph many
        times, and chi2 tests closures with the plain ("none") one."""
        key = (d, e, kernel)
        f = self._factor_memo.get(key)
        if f is None:
            dd = self.data[d]
            f = F.between(F.pose_key(d, dd.e_from[e]),
                          F.pose_key(int(dd.e_to_drone[e]), int(dd.e_to[e])), dd.e_rel[e],
                          F.robust(F.gaussian(dd.e_cov[e]), kernel, self.config.dcs_phi),
                          self.dim)
            self._factor_memo[key] = f
        return f

    def initial_values(self, accepted: set[Cid], estimate: gtsam.Values | None = None
                       ) -> gtsam.Values:
        """Values for every key the accepted graph uses: from estimate, else the alignment."""
        v = gtsam.Values()
        for d in self.ids:
            for k in range(self.data[d].n_kf):
                key = F.pose_key(d, k)
                if estimate is not None and estimate.exists(key):
                    v.insert(key, _pose(estimate, key, self.dim))
                else:
                    v.insert(key, to_gtsam(self.frames[d] @ self.local[d][k], self.dim))
        for t, ds in sorted(self.tag_drones.items()):
            key = F.tag_key(t)
            users = [d for d in ds if t not in self.shared_tags or ("tag", d, t) in accepted]
            if not users:
                continue
            if estimate is not None and estimate.exists(key):
                v.insert(key, estimate.atPoint3(key))
                continue
            pts = [self.frames[d][:3, :3] @ self.tag_local_m(d, t) + self.frames[d][:3, 3]
                   for d in users]
            v.insert(key, np.mean(pts, axis=0))
        return v

    # -- step 5 --
    def gate(self, dof: int) -> float:
        return chi2_ppf(self.config.chi2_quantile, dof)

    def closure_gate(self) -> float:
        """The chi2 gate of an inter-robot closure before any consensus: the nominal one,
        tightened by the scale of the drones' own graphs (own_scale_gates; self.own) with
        adaptive_gate_factor's allowance, but not below the chi2 their own edges' tail
        reaches (OwnScale.tail_chi2); never loosened."""
        nominal = self.gate(self.dof)
        if not self.own.applied:
            return nominal
        return min(nominal, max(self.config.adaptive_gate_factor * self.own.factor * nominal,
                                self.own.tail_chi2))

    def snoop_gate(self, n_tested: int) -> float:
        """The gate of the largest of n_tested deleted-residual chi2 (the merger's data
        snooping): closure_gate at the quantile that keeps the chance that any of n true
        closures fails it at 1 - chi2_quantile (Bonferroni). Not the prune phase's gate:
        that one is learnt from chi2 at estimates that hold the closures, smaller than
        the deleted residuals of the same closures (FR079 K=5: a true closure at 4.1
        against the calibrated 3.3)."""
        q = 1.0 - (1.0 - self.config.chi2_quantile) / max(n_tested, 1)
        return self.closure_gate() * chi2_ppf(q, self.dof) / self.gate(self.dof)

    def chi2(self, values: gtsam.Values) -> dict[Cid, float]:
        """Normalised squared residual of every provisional constraint at `values`.

        A closure: 2 x its Gaussian factor error (dof 3 or 6). A tag group: the mean
        per-observation chi2 (dof 3) against the tag's estimate (or, when no accepted group
        holds the tag, against the median of the groups' world positions).
        """
        out: dict[Cid, float] = {}
        approx = self._approx_closure_chi2(values)
        far = 10.0 * self.gate(self.dof)
        for i, cl in enumerate(self.closures):
            if approx[i] > far:  # clearly out: the exact value changes no decision
                out[cl.cid] = float(approx[i])
                continue
            out[cl.cid] = 2.0 * self._edge_factor(cl.drone, cl.edge).error(values)
        world: dict[Cid, np.ndarray] = {}
        for cid in self.tag_groups:
            _, d, t = cid
            dd = self.data[d]
            sel = np.flatnonzero(dd.o_tag == t)
            kf = np.array([from_gtsam(values.atPose3(F.pose_key(d, dd.o_kf[o]))) for o in sel])
            world[cid] = np.einsum("nab,nb->na", kf[:, :3, :3], dd.o_pos[sel]) + kf[:, :3, 3]
        for cid in self.tag_groups:
            _, d, t = cid
            key = F.tag_key(t)
            if values.exists(key):
                ref = np.asarray(values.atPoint3(key))
            else:  # no accepted group: test against the other aligned views
                others = [e for e in self.tag_drones[t] if e != d and self.known[e]]
                ref = (np.median([world[("tag", e, t)].mean(axis=0) for e in others], axis=0)
                       if others else world[cid].mean(axis=0))
            dd = self.data[d]
            sel = np.flatnonzero(dd.o_tag == t)
            kf = np.array([from_gtsam(values.atPose3(F.pose_key(d, dd.o_kf[o]))) for o in sel])
            res = np.einsum("nba,nb->na", kf[:, :3, :3], ref - kf[:, :3, 3]) - dd.o_pos[sel]
            info = np.linalg.inv(dd.o_cov[sel])
            out[cid] = float(np.mean(np.einsum("na,nab,nb->n", res, info, res)))
        return out

    def calibrate(self, chi: dict[Cid, float], trusted: set[Cid]) -> None:
        """Tighten the gates to the residual scale the trusted constraints show.

        Datasets often state covariances far looser than their real noise; then a random
        constraint can pass the nominal chi2 gate. With at least `adaptive_gate_min`
        trusted constraints of a kind, the covariances of that kind are rescaled by the
        robust factor s2 = median(chi2) / median of chi2(dof), and the gate becomes
        min(closure_gate, adaptive_gate_factor * s2 * nominal): the median ignores the few
        trusted ones an outlier may still distort. closure_gate is the nominal gate, or the
        one the drones' own graphs tighten it to (own_scale_gates): a consensus the
        outliers got into cannot loosen it again. A closure gate is not tightened below
        the chi2 the own edges' tail reaches (OwnScale.tail_chi2), as a median says
        nothing of a tail.
        """
        c = self.config
        self.gate_pose, self.gate_tag = self.closure_gate(), self.gate(3)
        if not c.adaptive_gate:
            return
        for kind, dof in (("closure", self.dof), ("tag", 3)):
            vals = [chi[x] for x in trusted if x[0] == kind and x in chi]
            if len(vals) < c.adaptive_gate_min:
                continue
            s2 = float(np.median(vals)) / chi2_ppf(0.5, dof)
            base = self.gate_pose if kind == "closure" else self.gate_tag
            tail = self.own.tail_chi2 if kind == "closure" and self.own.applied else 0.0
            gate = min(base, max(c.adaptive_gate_factor * s2 * self.gate(dof), tail))
            if kind == "closure":
                self.gate_pose = gate
            else:
                self.gate_tag = gate

    def _closure_residuals(self, values: gtsam.Values) -> tuple[np.ndarray, np.ndarray]:
        """(n, dof) residual (rotvec, translation; Pose2: x, y, theta) of z^-1 a^-1 b for
        every closure (equal to GTSAM's Logmap to first order, vectorised) and the
        closures' information matrices (n, dof, dof)."""
        n = len(self.closures)
        if n == 0:
            return np.zeros((0, self.dof)), np.zeros((0, self.dof, self.dof))
        if self._closure_arrays is None:
            rows: dict[tuple[int, int], int] = {}
            ia = [rows.setdefault((c.drone, int(self.data[c.drone].e_from[c.edge])), len(rows))
                  for c in self.closures]
            ib = [rows.setdefault((c.other, int(c.to_kf)), len(rows)) for c in self.closures]
            self._closure_arrays = _ClosureArrays(
                np.array([np.linalg.inv(self.data[c.drone].e_cov[c.edge])
                          for c in self.closures]),
                inverse(np.array([self.data[c.drone].e_rel[c.edge] for c in self.closures])),
                list(rows), np.array(ia), np.array(ib))
        arr = self._closure_arrays
        world = np.array([from_gtsam(_pose(values, F.pose_key(d, k), self.dim))
                          for d, k in arr.ends])
        info, zinv, a, b = arr.info, arr.zinv, world[arr.ia], world[arr.ib]
        dlt = zinv @ inverse(a) @ b
        r = dlt[:, :3, :3]
        ang = rotation_angle(r)
        axis = np.stack([r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0],
                         r[:, 1, 0] - r[:, 0, 1]], axis=1)
        scale = np.where(ang > 1e-9, ang / np.maximum(2.0 * np.sin(ang), 1e-12), 0.5)
        rotvec = axis * scale[:, None]
        if self.dim == 2:
            xi = np.column_stack([dlt[:, 0, 3], dlt[:, 1, 3], rotvec[:, 2]])
        else:
            xi = np.column_stack([rotvec, dlt[:, :3, 3]])
        return xi, info

    def loose_closure_chi2(self, values: gtsam.Values) -> np.ndarray:
        """(n,) each closure's squared residual at values weighed by its loosest precision:
        the smallest eigenvalue of its information matrix times |xi|^2 (xi as in
        _closure_residuals), a lower bound of its chi2.

        A closure precise in one direction reads as far out in chi2 for a residual the
        map gives up for nothing: manhattan's true closures know one direction to 0.35 mm
        and start the probe at chi2 up to 6e4, at most 688 so weighed (random ones there
        and on torus3D stay in the thousands)."""
        xi, info = self._closure_residuals(values)
        if self._loosest is None:  # the closures and their information are fixed
            self._loosest = np.linalg.eigvalsh(info)[:, 0] if len(info) else np.zeros(0)
        return np.asarray(self._loosest * np.einsum("na,na->n", xi, xi))

    def _approx_closure_chi2(self, values: gtsam.Values) -> np.ndarray:
        xi, info = self._closure_residuals(values)
        return np.asarray(np.einsum("na,nab,nb->n", xi, info, xi))

    def _path_m(self, d: int) -> np.ndarray:
        """(n_kf,) distance travelled along drone d's local map up to each keyframe."""
        cached = self._path_cache.get(d)
        if cached is None:
            t = self.local[d][:, :3, 3]
            cached = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(t, axis=0), axis=1))]
            self._path_cache[d] = cached
        return cached

    def innovation_chi2(self, values: gtsam.Values, accepted: set[Cid]) -> np.ndarray:
        """(n,) chi2 of each closure against the estimate, with the estimate's own
        uncertainty between the closure's two keyframes added to the closure's covariance.

        That uncertainty is the drift (droneswarm.mapping.drift) over the path from each
        keyframe to the nearest keyframe of its drone held by another accepted inter-robot
        constraint (or the drone's anchor): a closure far from every accepted one is
        tested against a loose prediction, one next to accepted ones against a tight one.
        A closure never counts as its own support. The drift is the stated odometry
        covariances' (the residual scale of a drone's loops says nothing of how far its
        chain wanders between them). Only drones whose maps are chain-like
        (few own loop closures, Drift.chain_like) drift so; a map closed on itself
        everywhere is held by its loops, and chain drift would let random closures in.
        """
        n = len(self.closures)
        if n == 0:
            return np.zeros(0)
        xi, info = self._closure_residuals(values)
        marks: dict[int, dict[int, int]] = {d: {} for d in self.ids}

        def mark(d: int, k: int, by: int) -> None:
            marks[d][k] = marks[d].get(k, 0) + by

        for d in self.anchored():
            mark(d, 0, 1 << 20)
        for cl in self.links:
            mark(cl.drone, int(self.data[cl.drone].e_from[cl.edge]), 1 << 20)
            mark(cl.other, cl.to_kf, 1 << 20)
        own = []
        for cl in self.closures:
            a = int(self.data[cl.drone].e_from[cl.edge])
            own.append((cl.drone, a, cl.other, cl.to_kf))
            if cl.cid in accepted:
                mark(cl.drone, a, 1)
                mark(cl.other, cl.to_kf, 1)
        for cid in accepted:
            if cid[0] == "tag":
                dd = self.data[cid[1]]
                for k in dd.o_kf[dd.o_tag == cid[2]]:
                    mark(cid[1], int(k), 1)
        self_w = np.array([1 if cl.cid in accepted else 0 for cl in self.closures])
        ends = np.array(own, dtype=np.int64).reshape(n, 4)  # (drone a, kf a, drone b, kf b)
        lengths = np.zeros((n, 2))
        for d, m in marks.items():
            keys = np.array(sorted(k for k, v in m.items() if v > 0), dtype=np.int64)
            counts = np.array([m[int(k)] for k in keys], dtype=np.int64)
            for side in (0, 1):
                sel = np.flatnonzero(ends[:, 2 * side] == d)
                if len(sel):
                    lengths[sel, side] = _gaps_m(self._path_m(d), ends[sel, 2 * side + 1],
                                                 self_w[sel], keys, counts)
        var_t = np.zeros(n)
        var_r = np.zeros(n)
        for i, (da, _, db, _) in enumerate(own):
            for d, length in ((da, lengths[i, 0]), (db, lengths[i, 1])):
                rho = self.drift[d]
                if not rho.chain_like:
                    continue  # loops everywhere: its map does not drift like a chain
                rt, rr = rho.stated_rho_t_m2_per_m, rho.stated_rho_r_rad2_per_m
                var_t[i] += rt * length + rr * length**3 / 3
                var_r[i] += rr * length
        cov = np.linalg.inv(info)
        nt = 2 if self.dim == 2 else 3
        t_idx = [0, 1] if self.dim == 2 else [3, 4, 5]
        r_idx = [2] if self.dim == 2 else [0, 1, 2]
        for j in t_idx:
            cov[:, j, j] += var_t / nt
        for j in r_idx:
            cov[:, j, j] += var_r / len(r_idx)
        sol = np.linalg.solve(cov, xi[:, :, None])[:, :, 0]
        return np.asarray(np.einsum("na,na->n", xi, sol))

    def _confirmed(self, values: gtsam.Values, pair: tuple[int, int],
                   idx: list[int], drift: bool = False,
                   support: tuple[int, ...] = (), min_agree: int = 1) -> set[Cid]:
        """The closures of idx (indices into self.closures) consistent with at least
        min_agree others of idx or of support (with drift: the pair's drift between them
        allowed, else none)."""
        mine = set(idx)
        rows = list(idx) + [i for i in support if i not in mine]
        if len(idx) < 1 or len(rows) < 1 + min_agree:
            return set()
        r, s = pair
        ps, qs, hs, vt, vr = [], [], [], [], []
        for i in rows:
            cl = self.closures[i]
            a = from_gtsam(_pose(values, F.pose_key(cl.drone, self.data[cl.drone].e_from[
                cl.edge]), self.dim))
            b = from_gtsam(_pose(values, F.pose_key(cl.other, cl.to_kf), self.dim))
            z = self.data[cl.drone].e_rel[cl.edge]
            if cl.drone == r:
                hs.append(a @ z @ inverse(b))
                ps.append(b[:3, 3])
                qs.append((a @ z)[:3, 3])
            else:
                hs.append(b @ inverse(a @ z))
                ps.append((a @ z)[:3, 3])
                qs.append(b[:3, 3])
            t, rr = cov_traces(self.data[cl.drone].e_cov[cl.edge], self.dim)
            vt.append(float(t[0]))
            vr.append(float(rr[0]))
        c = Correspondences(r, s)
        for p_, q_, h_, a_, b_ in zip(ps, qs, hs, vt, vr, strict=True):
            c.add(p_, q_, h_, (), a_, b_)
        full = self._noise(r, s, c)  # no drift between the two: the same revisit
        noise = full if drift else PairNoise(full.var_t_m2, full.var_r_rad2)
        p_m, q_m, h_m, o_m = c.arrays()
        adj = consistency_of(len(idx), p_m, q_m, h_m, o_m, noise, self.config)
        deg = adj.sum(axis=1) - 1
        return {self.closures[i].cid for i, dgr in zip(idx, deg, strict=True)
                if dgr >= min_agree}

    def verify(self, values: gtsam.Values, adaptive: bool = True,
               accepted: set[Cid] | None = None) -> tuple[set[Cid], dict[Cid, float]]:
        """The provisional constraints whose chi2 passes the gate, both ends aligned.

        adaptive=False uses the nominal chi2 gates (the growing phase); there, with the
        accepted set given, a closure not in it that fails its plain chi2 is re-tested
        against the estimate's uncertainty between its keyframes (innovation_chi2).
        """
        chi = self.chi2(values)
        ok: set[Cid] = set()
        g_pose, g_tag = ((self.gate_pose, self.gate_tag) if adaptive
                         else self.grow_gates or (self.gate(self.dof), self.gate(3)))
        innov = (self.innovation_chi2(values, accepted)
                 if accepted is not None and not adaptive and self.config.retest_with_drift
                 else None)
        passers: dict[tuple[int, int], list[int]] = {}
        for i, cl in enumerate(self.closures):
            if not (self.known[cl.drone] and self.known[cl.other]):
                continue
            if chi[cl.cid] < g_pose:
                ok.add(cl.cid)
            elif (innov is not None and accepted is not None and cl.cid not in accepted
                  and innov[i] < g_pose):
                pair = (min(cl.drone, cl.other), max(cl.drone, cl.other))
                passers.setdefault(pair, []).append(i)
        # a closure the drift re-test lets in must be confirmed by another one: two that
        # ask for the same correction of the estimate (PCM on the world-frame hypotheses,
        # with no drift allowed between them) are a revisit the map has not closed yet; a
        # lone random closure is not admitted
        self.retested = set()
        for pair, idx in sorted(passers.items()):
            self.retested |= self._confirmed(values, pair, idx)
        ok |= self.retested
        for cid in self.tag_groups:
            _, d, t = cid
            aligned = [e for e in self.tag_drones[t] if self.known[e]]
            if self.known[d] and (chi[cid] < g_tag or aligned == [d]):
                ok.add(cid)  # passes, or the only aligned view of the tag (nothing to test)
        self._quarantine(ok)
        return ok, chi

    def _quarantine(self, ok: set[Cid]) -> None:
        """A drone most of whose inter-robot constraints fail is not trusted to align.

        Counted on shared tags only (a drone that mislabels tags): most = fewer than
        quarantine_fraction of its tag groups pass, and fewer than quarantine_min_passed.
        Closures are judged one by one (random outlier closures hit every drone alike, and
        a weakly linked honest drone must not lose its few good ones with them).
        Its frame goes back to unknown (anchored on its own), its constraints are all
        rejected; the root drone and GPS-anchored drones are never quarantined.
        """
        own: dict[int, list[Cid]] = {}
        for cid in self.tag_groups:
            own.setdefault(cid[1], []).append(cid)
        fixed = set(self.priors) | {self.root}
        for d, cids in sorted(own.items()):
            if d in fixed or not self.known.get(d, False):
                continue
            passed = sum(1 for c in cids if c in ok)
            if (passed < self.config.quarantine_fraction * len(cids)
                    and passed < self.config.quarantine_min_passed):
                self.known[d] = False
                self.quarantined.add(d)
                ok.difference_update(cids)


def _gaps_m(path: np.ndarray, ks: np.ndarray, self_w: np.ndarray, keys: np.ndarray,
            counts: np.ndarray) -> np.ndarray:
    """(len(ks),) path distance from each keyframe ks[i] of one drone to the nearest marked
    keyframe (keys, sorted, each marked counts times; ks[i]'s own mark of weight self_w[i]
    discounted): 0 where another constraint marks ks[i] itself, the whole path when
    nothing else is marked. path: (n_kf,) distance travelled up to each keyframe. One
    array pass per drone: the verification asks it of every closure's two ends each round
    (w10000: 2.8 million calls, 12 s of a 157 s merge, one at a time)."""
    n_keys = len(keys)
    best = np.full(len(ks), float(path[-1]) if len(path) else 0.0)
    if n_keys == 0:
        return best
    pos = np.searchsorted(keys, ks)
    at = np.minimum(pos, n_keys - 1)
    here = (pos < n_keys) & (keys[at] == ks)
    others = np.where(here, counts[at], 0) - self_w > 0  # another constraint marks ks[i]
    at_k = path[ks]
    for off in (-1, 0, 1):
        j = pos + off
        jj = np.clip(j, 0, n_keys - 1)
        ok = (j >= 0) & (j < n_keys) & (keys[jj] != ks)
        best = np.where(ok, np.minimum(best, np.abs(path[keys[jj]] - at_k)), best)
    return np.where(others, 0.0, best)
