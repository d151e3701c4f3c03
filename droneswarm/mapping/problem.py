"""MergeProblem: one snapshot of all drones' data turned into factors, guesses and tests.

Steps (the merger runs them in this order):
1. local refinement: each drone's own graph (odometry + its own loop closures) is solved
   alone, so alignment works on the best local shape (cached per drone version);
2. inter-robot constraints: closures to other drones' keyframes, and shared tags (a tag
   seen by two or more drones; a tag only one drone saw is a plain local landmark);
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
from scipy.stats import chi2 as chi2_dist

from droneswarm.mapping import factors as F
from droneswarm.mapping.alignment import Correspondences, PairAlignment, fit_pair, spanning_frames
from droneswarm.mapping.config import MappingConfig
from droneswarm.mapping.errors import MappingError
from droneswarm.mapping.geometry import from_gtsam, inverse, to_gtsam
from droneswarm.mapping.store import DroneData
from droneswarm.mapping.submap import EdgeKind, dof_of
from droneswarm.rotations import rotation_angle

Cid = tuple[str, int, int]  # ("closure", drone, edge index) | ("tag", drone, tag id)


@dataclass(frozen=True)
class FramePrior:
    """GPS-given world_from_local (4, 4) of a drone and its sigmas."""

    world_from_local: np.ndarray
    sigma_m: float
    sigma_rad: float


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
        self.pending: list[InterClosure] = []
        self._collect_closures()
        self.tag_drones: dict[int, list[int]] = {}
        for d in self.ids:
            for t in sorted(set(self.data[d].o_tag.tolist())):
                self.tag_drones.setdefault(int(t), []).append(d)
        self.shared_tags = {t for t, ds in self.tag_drones.items() if len(ds) > 1}
        self.tag_groups: list[Cid] = [("tag", d, t) for t in sorted(self.shared_tags)
                                      for d in self.tag_drones[t]]
        self.tag_groups.sort(key=lambda c: (c[1], c[2]))
        self._between_cache: dict[Cid, F.Factor] = {}
        self._closure_arrays: tuple[np.ndarray, np.ndarray] | None = None
        self.frames: dict[int, np.ndarray] = {}
        self.known: dict[int, bool] = {}
        self.tree: list[PairAlignment] = []
        self.initial_accepted: set[Cid] = set()
        self.gate_pose, self.gate_tag = self.gate(self.dof), self.gate(3)
        self.gate_loo = self.gate(self.dof)
        self.quarantined: set[int] = set()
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
                else:
                    self.closures.append(c)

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
    def align(self) -> None:
        pairs: dict[tuple[int, int], Correspondences] = {}
        for c in self.closures:
            a = self.local[c.drone][self.data[c.drone].e_from[c.edge]]
            b = self.local[c.other][c.to_kf]
            z = self.data[c.drone].e_rel[c.edge]
            r, s = min(c.drone, c.other), max(c.drone, c.other)
            corr = pairs.setdefault((r, s), Correspondences(r, s))
            if c.drone == r:  # a in r, b in s: r_from_s = a z b^-1
                h = a @ z @ inverse(b)
                corr.add(b[:3, 3], (a @ z)[:3, 3], h, (c.cid,))
            else:  # a in s, b in r: r_from_s = b (a z)^-1
                h = b @ inverse(a @ z)
                corr.add((a @ z)[:3, 3], b[:3, 3], h, (c.cid,))
        for t in sorted(self.shared_tags):
            ds = self.tag_drones[t]
            for i, r in enumerate(ds):
                for s in ds[i + 1:]:
                    corr = pairs.setdefault((r, s), Correspondences(r, s))
                    corr.add(self.tag_local_m(s, t), self.tag_local_m(r, t), None,
                             (("tag", r, t), ("tag", s, t)))
        yaw_only = self.config.gravity_aligned or self.dim == 2
        fits = []
        for key in sorted(pairs):
            pa = fit_pair(pairs[key], self.config, yaw_only)
            if pa is not None:
                fits.append(pa)
        priors = {d: p.world_from_local for d, p in self.priors.items()}
        self.frames, self.known, self.tree = spanning_frames(self.ids, fits, priors)
        accepted: set[Cid] = set()
        tree = {(pa.r, pa.s) for pa in self.tree}
        for pa in fits:
            if (pa.r, pa.s) not in tree and not self._agrees_with_tree(pairs[(pa.r, pa.s)], pa):
                continue
            for i in pa.inliers:
                accepted.update(pairs[(pa.r, pa.s)].ids[int(i)])
        self.initial_accepted = accepted

    def _agrees_with_tree(self, corr: Correspondences, pa: PairAlignment) -> bool:
        """Does a pair's own consensus agree with the frames the tree composed for it?"""
        if not (self.known[pa.r] and self.known[pa.s]):
            return False
        t = inverse(self.frames[pa.r]) @ self.frames[pa.s]
        p = np.array(corr.p_m)[pa.inliers]
        q = np.array(corr.q_m)[pa.inliers]
        res = np.linalg.norm(p @ t[:3, :3].T + t[:3, 3] - q, axis=1)
        spread = float(np.sqrt(np.mean(np.sum((p - p.mean(axis=0)) ** 2, axis=1))))
        c = self.config
        return bool(np.median(res) < c.pcm_gate_m + c.pcm_drift_per_m * spread)

    # -- step 4 --
    def anchored(self) -> list[int]:
        """Drones that get a prior on their first keyframe (GPS, reference, or unaligned)."""
        if self.priors:
            return [d for d in self.ids if d in self.priors or not self.known[d]]
        root = self.ids[0] if self.ids else None
        return [d for d in self.ids if d == root or not self.known[d]]

    def factors(self, accepted: set[Cid], kernel: str = "none") -> list[tuple[tuple, F.Factor]]:
        """(factor id, factor) in canonical order for the accepted provisional constraints."""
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
                else:
                    out.append((("anchor", d), F.prior(k0, self.frames[d] @ self.local[d][0],
                                                       c.anchor_sigma_m, c.anchor_sigma_rad,
                                                       self.dim)))
            if c.gravity_aligned and self.dim == 3:
                out.append((("gravity", d), F.gravity(k0, c.tilt_sigma_rad)))
            for e in np.flatnonzero(dd.intra_mask()):
                known = dd.e_kind[e] == EdgeKind.ODOMETRY or c.trust_intra_closures
                if not known and ("closure", d, int(e)) not in accepted:
                    continue
                out.append((("edge", d, int(e)), F.between(
                    F.pose_key(d, dd.e_from[e]), F.pose_key(d, dd.e_to[e]), dd.e_rel[e],
                    F.gaussian(dd.e_cov[e]), self.dim)))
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
        for cl in self.closures:
            if cl.cid not in accepted:
                continue
            dd = self.data[cl.drone]
            model = F.robust(F.gaussian(dd.e_cov[cl.edge]), kernel, c.dcs_phi)
            out.append((cl.cid, F.between(F.pose_key(cl.drone, dd.e_from[cl.edge]),
                                          F.pose_key(cl.other, cl.to_kf), dd.e_rel[cl.edge],
                                          model, self.dim)))
        return out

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
        return float(chi2_dist.ppf(self.config.chi2_quantile, dof))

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
            f = self._between_cache.get(cl.cid)
            if f is None:
                dd = self.data[cl.drone]
                f = F.between(F.pose_key(cl.drone, dd.e_from[cl.edge]),
                              F.pose_key(cl.other, cl.to_kf), dd.e_rel[cl.edge],
                              F.gaussian(dd.e_cov[cl.edge]), self.dim)
                self._between_cache[cl.cid] = f
            out[cl.cid] = 2.0 * f.error(values)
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
        min(nominal, adaptive_gate_factor * s2 * nominal): the median ignores the few
        trusted ones an outlier may still distort.
        """
        c = self.config
        self.gate_pose, self.gate_tag = self.gate(self.dof), self.gate(3)
        if not c.adaptive_gate:
            return
        for kind, dof in (("closure", self.dof), ("tag", 3)):
            vals = [chi[x] for x in trusted if x[0] == kind and x in chi]
            if len(vals) < c.adaptive_gate_min:
                continue
            s2 = float(np.median(vals)) / float(chi2_dist.ppf(0.5, dof))
            gate = min(self.gate(dof), c.adaptive_gate_factor * s2 * self.gate(dof))
            if kind == "closure":
                self.gate_pose = gate
            else:
                self.gate_tag = gate

    def _approx_closure_chi2(self, values: gtsam.Values) -> np.ndarray:
        """(n,) chi2 of every closure with the residual (rotvec, translation) of
        z^-1 a^-1 b: equal to GTSAM's Logmap to first order, vectorised."""
        n = len(self.closures)
        if n == 0:
            return np.zeros(0)
        if self._closure_arrays is None:
            info = np.array([np.linalg.inv(self.data[c.drone].e_cov[c.edge])
                             for c in self.closures])
            zinv = inverse(np.array([self.data[c.drone].e_rel[c.edge] for c in self.closures]))
            self._closure_arrays = (info, zinv)
        info, zinv = self._closure_arrays
        world = {d: np.array([from_gtsam(_pose(values, F.pose_key(d, k), self.dim))
                              for k in range(self.data[d].n_kf)]) for d in self.ids}
        a = np.array([world[c.drone][self.data[c.drone].e_from[c.edge]] for c in self.closures])
        b = np.array([world[c.other][c.to_kf] for c in self.closures])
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
        return np.asarray(np.einsum("na,nab,nb->n", xi, info, xi))

    def verify(self, values: gtsam.Values, adaptive: bool = True
               ) -> tuple[set[Cid], dict[Cid, float]]:
        """The provisional constraints whose chi2 passes the gate, both ends aligned.

        adaptive=False uses the nominal chi2 gates (the growing phase).
        """
        chi = self.chi2(values)
        ok: set[Cid] = set()
        g_pose, g_tag = ((self.gate_pose, self.gate_tag) if adaptive
                         else (self.gate(self.dof), self.gate(3)))
        for cl in self.closures:
            if self.known[cl.drone] and self.known[cl.other] and chi[cl.cid] < g_pose:
                ok.add(cl.cid)
        for cid in self.tag_groups:
            _, d, t = cid
            aligned = [e for e in self.tag_drones[t] if self.known[e]]
            if self.known[d] and (chi[cid] < g_tag or aligned == [d]):
                ok.add(cid)  # passes, or the only aligned view of the tag (nothing to test)
        self._quarantine(ok)
        return ok, chi

    def _quarantine(self, ok: set[Cid]) -> None:
        """A drone most of whose inter-robot constraints fail is not trusted to align.

        Most = fewer than quarantine_fraction of them pass, and fewer than
        min_alignment_support (so a drone with many good closures among many outliers stays).
        Its frame goes back to unknown (anchored on its own), its constraints are all
        rejected; the reference drone and GPS-anchored drones are never quarantined.
        """
        own: dict[int, list[Cid]] = {}
        for cid in self.provisional:
            own.setdefault(cid[1], []).append(cid)
        for cl in self.closures:
            own.setdefault(cl.other, []).append(cl.cid)
        fixed = set(self.priors) | ({self.ids[0]} if not self.priors else set())
        for d, cids in sorted(own.items()):
            if d in fixed or not self.known.get(d, False):
                continue
            passed = sum(1 for c in cids if c in ok)
            if (passed < self.config.quarantine_fraction * len(cids)
                    and passed < self.config.min_alignment_support):
                self.known[d] = False
                self.quarantined.add(d)
                ok.difference_update(cids)
