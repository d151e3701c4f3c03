"""Is a merge's wrong decision wrong, or does the reference itself not decide it?

bench/posegraph.py scores rejection against the split's labels: a closure of the file is
an inlier, an injected one an outlier. The file's stated covariances can contradict the
labels. A true closure whose deleted-residual chi2 at the reference (how well all the
file's other edges predict it) fails the merge's chi2 gate is one the file's own edges
reject at its stated noise (gtsam's pose3example: information 10,000 on every edge,
reference cost 18,853); an injected closure whose innovation chi2 against the reference
(the others' prediction, their uncertainty included) passes the gate is one no test at the
stated noise can tell from a true closure (a random closure within the 1 m / 1 rad that
noisyToyGraph states). A run whose every wrong decision is of these kinds is "ambiguous":
its reference is not a ground truth for it, and the table says so instead of hiding it.
The same question of the ATE (ReferenceModel.chi2_excess, UNDECIDED_CHI2): an estimate
the file's own
edges find no worse than the reference, to within a 99% likelihood-ratio test, is one
the reference does not decide either, however far from it it lies.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gtsam
import numpy as np
from scipy.stats import chi2 as chi2_dist

from droneswarm.mapping import factors as F
from droneswarm.mapping.g2o import PoseGraphData
from droneswarm.mapping.geometry import to_gtsam
from droneswarm.mapping.leave_one_out import innovation_chi2, loo_chi2
from droneswarm.mapping.submap import EdgeKind, Submap

MAX_CHECKED = 50  # wrong decisions per run looked at (plain LM accepts every outlier)
# an estimate whose chi2 excess over the reference (ReferenceModel.chi2_excess) is under
# this, chi2(1 dof, 0.99) = 6.63, is one no test along the line between the two tells from
# it at 99% (a likelihood-ratio test): on a graph whose far poses are known to hundreds of
# metres (ais2klinik) an estimate tens of metres from the reference can cost a hundredth
# more, and its ATE is then not a miss of the merge but of what the reference can say
UNDECIDED_CHI2 = float(chi2_dist.ppf(0.99, 1))


@dataclass
class Verdict:
    """The wrong decisions of one run and which of them the reference does not decide.

    rejected_true / accepted_out: (constraint id, chi2) of true closures rejected (their
    deleted-residual chi2 at the reference) and of injected closures accepted (their
    innovation chi2 against the reference); gate: the chi2 gate they were compared to.
    """

    gate: float
    rejected_true: list[tuple[tuple, float]] = field(default_factory=list)
    accepted_out: list[tuple[tuple, float]] = field(default_factory=list)
    checked: bool = True

    @property
    def n_wrong(self) -> int:
        return len(self.rejected_true) + len(self.accepted_out)

    @property
    def n_undecided(self) -> int:
        """Wrong decisions the stated covariances do not decide either."""
        return (sum(1 for _, c in self.rejected_true if c > self.gate)
                + sum(1 for _, c in self.accepted_out if c < self.gate))

    @property
    def ambiguous(self) -> bool:
        return self.checked and self.n_wrong > 0 and self.n_undecided == self.n_wrong

    def describe(self) -> str:
        parts = []
        if self.rejected_true:
            cs = ", ".join(f"{c:.4g}" for _, c in self.rejected_true)
            parts.append(f"{len(self.rejected_true)} true closure(s) rejected, "
                         f"deleted-residual chi2 at the reference {cs}")
        if self.accepted_out:
            cs = ", ".join(f"{c:.4g}" for _, c in self.accepted_out)
            parts.append(f"{len(self.accepted_out)} injected closure(s) accepted, "
                         f"innovation chi2 against the reference {cs}")
        return f"{'; '.join(parts)} (gate {self.gate:.3g})"


class ReferenceModel:
    """The reference solve's graph and marginals, built on first use (large graphs)."""

    def __init__(self, data: PoseGraphData, ref: np.ndarray, quantile: float) -> None:
        """ref: (N, 4, 4) reference poses in id order; quantile: the merge's chi2 gate."""
        self.data = data
        self.ids = sorted(data.poses)
        self.ref = ref
        self.values = gtsam.Values()
        for n, i in enumerate(self.ids):
            self.values.insert(i, to_gtsam(ref[n], data.dim))
        self.gate = float(chi2_dist.ppf(quantile, 3 if data.dim == 2 else 6))
        self._graph: gtsam.NonlinearFactorGraph | None = None
        self._cost: float | None = None

    def graph(self) -> gtsam.NonlinearFactorGraph:
        if self._graph is None:
            d = self.data
            g = gtsam.NonlinearFactorGraph()
            g.add(F.prior(self.ids[0], d.poses[self.ids[0]], 1e-6, 1e-6, d.dim))
            for i, j, rel, cov in d.edges:
                g.add(F.between(i, j, rel, F.gaussian(cov), d.dim))
            self._graph = g
        return self._graph

    def chi2_excess(self, est: np.ndarray) -> float:
        """2 x (cost of est - cost of the reference) on the outlier-free graph (every edge
        of the file, est's first pose moved onto the reference's so the gauge prior costs
        the same): how much worse the file's own edges find est than the reference.
        est: (N, 4, 4) poses in id order. inf if est holds a non-finite pose."""
        if not np.all(np.isfinite(est)):
            return float("inf")
        g = self.graph()
        if self._cost is None:
            self._cost = float(g.error(self.values))
        shift = self.ref[0] @ np.linalg.inv(est[0])
        v = gtsam.Values()
        for n, i in enumerate(self.ids):
            v.insert(i, to_gtsam(shift @ est[n], self.data.dim))
        return 2.0 * (float(g.error(v)) - self._cost)

    def _factor(self, subs: list[Submap], bounds: list[int], cid: tuple) -> F.Factor:
        _, r, e = cid
        s = subs[r]
        a = self.ids[bounds[r] + int(s.edge_from[e])]
        b = self.ids[bounds[int(s.edge_to_drone[e])] + int(s.edge_to[e])]
        return F.between(a, b, s.edge_rel[e], F.gaussian(s.edge_cov[e]), self.data.dim)

    def judge(self, subs: list[Submap], bounds: list[int], outliers: set,
              rejected: set) -> Verdict:
        """The Verdict of a run that rejected `rejected` (constraint ids) of the split."""
        v = Verdict(self.gate)
        closures = [("closure", r, int(e)) for r, s in enumerate(subs)
                    for e in np.flatnonzero((s.edge_kind == EdgeKind.CLOSURE)
                                            & (s.edge_to_drone != r))]
        wrong_true = [c for c in closures if c in rejected and c not in outliers]
        wrong_out = [c for c in closures if c in outliers and c not in rejected]
        if not wrong_true and not wrong_out:
            return v
        if len(wrong_true) + len(wrong_out) > MAX_CHECKED:
            v.checked = False
            v.rejected_true = [(c, float("nan")) for c in wrong_true]
            v.accepted_out = [(c, float("nan")) for c in wrong_out]
            return v
        graph = self.graph()
        if wrong_true:
            loo = loo_chi2(graph, self.values,
                           {c: self._factor(subs, bounds, c) for c in wrong_true})
            v.rejected_true = [(c, loo[c]) for c in wrong_true]
        v.accepted_out = [(c, innovation_chi2(graph, self.values,
                                              self._factor(subs, bounds, c)))
                          for c in wrong_out]
        return v
