"""The residual scale of the stated covariances, learnt from the drones' own graphs only.

Public pose graphs (and some sensors) state covariances far looser than their noise: the
w100 family of gtsam's data states 1 m / 1 rad per step where the residuals show 20-30x
less. Every covariance-scaled gate is then wide, and random inter-robot closures pass it.
The scale has to come from evidence no inter-robot outlier can reach, before the first
consensus: each drone's own graph (odometry + its own loop closures, trusted), solved alone
(refine_local). At that solve the sum of the own edges' chi2 is the classical a-posteriori
variance factor times its redundancy r = dof x (edges - keyframes + components), the
number of independent cycles the own closures close (odometry alone fits itself exactly
and says nothing). Pooled over the drones:

    s2_hat   = sum chi2 / sum r
    s2_upper = sum chi2 / chi2.ppf(1 - confidence, sum r)   (a one-sided upper bound)

The factor applied is clip(s2_upper, floor, 1): it only ever tightens, it is loose when the
evidence is thin (a few dof give an upper bound far above s2_hat), and below min_dof
redundant dof it is not applied at all (factor 1, the stated covariances kept).

The factor is a variance: it says how wide the bulk is, not how far the tail reaches. Some
graphs' own closures are far heavier-tailed than a Gaussian at that scale (cubicle K=3: 103
of 6,051 own closures over that scale's chi2 quantile, 11 even over the merge's first gate
with its 10x allowance, where the quantile promises fewer than one). tail_chi2 is what
the own edges show of the tail: the chi2 that at most (1 - quantile) of them exceed. No
gate is tightened below it (MergeProblem.closure_gate, calibrate): a gate that would reject
the closures a drone trusts in its own graph rejects true inter-robot closures of the same
sensor as well.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from droneswarm.mapping.drift import edge_chi2
from droneswarm.mapping.store import DroneData
from droneswarm.mapping.submap import dof_of
from droneswarm.stats import chi2_ppf


@dataclass(frozen=True)
class OwnScale:
    """The pooled residual scale of the drones' own graphs and the factor it gives.

    chi2: sum of own-edge chi2 at the refined local maps; dof: their redundancy;
    s2_hat, s2_upper: the variance factor and its upper bound (nan without evidence);
    factor: what the stated covariances are multiplied by in the gates, in [floor, 1]
    (1 when not applied); applied: False with fewer than min_dof redundant dof.
    """

    chi2: float
    dof: int
    s2_hat: float
    s2_upper: float
    factor: float
    applied: bool
    drones: tuple[int, ...]  # the drones whose own graphs gave evidence
    tail_chi2: float = 0.0  # at most (1 - quantile) of the own edges' chi2 exceed it
    learnt_from: str = ""  # set when the factor came from elsewhere (pair_scale): says what

    @property
    def reason(self) -> str:
        if self.applied and self.learnt_from:
            return f"{self.learnt_from}: gates scaled by {self.factor:.3g}"
        if self.applied:
            return (f"own graphs of drones {list(self.drones)}: variance factor "
                    f"{self.s2_hat:.3g} ({self.dof} dof), upper bound {self.s2_upper:.3g}, "
                    f"gates scaled by {self.factor:.3g}, never below the own edges' tail "
                    f"chi2 {self.tail_chi2:.3g}")
        return f"stated covariances kept: {self.dof} redundant dof in the drones' own graphs"


NOT_MEASURED = OwnScale(0.0, 0, float("nan"), float("nan"), 1.0, False, ())  # factor 1


def own_edge_chi2(d: DroneData, local: np.ndarray) -> tuple[np.ndarray, int]:
    """(m,) chi2 of drone d's own edges (odometry and own closures) at its local poses
    local (n_kf, 4, 4) (drift.edge_chi2, the residual closure_scale2 measures), and the
    redundancy (dof) of its own graph."""
    sel = np.flatnonzero(d.intra_mask())
    dof = dof_of(d.dim)
    if len(sel) == 0 or d.n_kf == 0:
        return np.zeros(0), 0
    frm, to = d.e_from[sel].astype(np.int64), d.e_to[sel].astype(np.int64)
    graph = coo_matrix((np.ones(len(sel)), (frm, to)), shape=(d.n_kf, d.n_kf))
    n_comp = int(connected_components(graph, directed=False)[0])
    redundancy = dof * max(len(sel) - (d.n_kf - n_comp), 0)
    return edge_chi2(d, local, sel), redundancy


def own_scale(drones: Mapping[int, DroneData], local: Mapping[int, np.ndarray],
              min_dof: int, confidence: float, floor: float, quantile: float) -> OwnScale:
    """The pooled OwnScale of drones (id -> data) at their refined local poses
    (id -> (n_kf, 4, 4)); quantile: the gates' chi2 quantile (tail_chi2). See the module
    docstring."""
    total, red, used = 0.0, 0, []
    tails = []
    for i in sorted(drones):
        chi, r = own_edge_chi2(drones[i], local[i])
        if r > 0:
            total += float(np.sum(chi))
            red += r
            used.append(i)
            tails.append(chi)
    if red == 0:
        return NOT_MEASURED
    s2_hat = total / red
    s2_upper = total / chi2_ppf(1.0 - confidence, red)
    applied = red >= min_dof and np.isfinite(s2_upper)
    factor = float(np.clip(s2_upper, floor, 1.0)) if applied else 1.0
    return OwnScale(total, red, s2_hat, s2_upper, factor, bool(applied), tuple(used),
                    tail_chi2(np.concatenate(tails), quantile))


def tail_chi2(chi: np.ndarray, quantile: float) -> float:
    """The chi2 that at most floor((1 - quantile) n) of the n values chi exceed (0 for
    none): the largest one when n < 1 / (1 - quantile)."""
    finite = np.sort(chi[np.isfinite(chi)])
    if finite.size == 0:
        return 0.0
    allowed = int(np.floor((1.0 - quantile) * finite.size))
    return float(finite[finite.size - 1 - min(allowed, finite.size - 1)])
