"""Connectivity of the merged graph: what the accepted constraints join, what floats.

A factor graph with a piece that no prior holds (a drone whose aligning constraints
were all rejected, a trajectory split by a gap in its odometry) is indeterminate and
GTSAM refuses it. `float_anchors` gives each such piece a weak prior at its current
guess (on its lowest key), so the rest is solved and the piece keeps its own shape;
`connected_to` says which drones the accepted constraints join to the root.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import gtsam
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from droneswarm.mapping import factors as F
from droneswarm.mapping.geometry import from_gtsam

if TYPE_CHECKING:
    from droneswarm.mapping.problem import MergeProblem

FLOAT_SIGMA_M = 1e3  # a weak prior: it fixes the gauge, not the shape
FLOAT_SIGMA_RAD = 1.0


def connected_to(root: int, links: list[tuple[int, int]]) -> set[int]:
    """Nodes reachable from root over undirected links."""
    adj: dict[int, set[int]] = {}
    for a, b in links:
        adj.setdefault(a, set()).add(b)
        adj.setdefault(b, set()).add(a)
    seen, stack = {root}, [root]
    while stack:
        for b in adj.get(stack.pop(), ()):
            if b not in seen:
                seen.add(b)
                stack.append(b)
    return seen


def float_anchors(wanted: list[tuple[tuple, F.Factor]], initial: gtsam.Values,
                  p: MergeProblem) -> list[tuple[tuple, F.Factor]]:
    """Weak priors (id ("float", key)) for the pieces of `wanted` that no prior holds."""
    fkeys = [p.factor_keys(fid, f) for fid, f in wanted]
    keys = sorted({k for ks_ in fkeys for k in ks_})
    if not keys:
        return []
    index = {k: i for i, k in enumerate(keys)}
    rows, cols = [], []
    held = np.zeros(len(keys), dtype=bool)
    for (fid, _f), fk in zip(wanted, fkeys, strict=True):
        ks = [index[k] for k in fk]
        if len(ks) == 1 and fid[0] in ("gps", "anchor", "float"):
            held[ks[0]] = True
        for a in ks[1:]:
            rows.append(ks[0])
            cols.append(a)
    g = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(len(keys), len(keys)))
    n, label = connected_components(g, directed=False)
    out: list[tuple[tuple, F.Factor]] = []
    if n == 1 and held.any():
        return out
    has_prior = np.zeros(n, dtype=bool)
    has_prior[label[held]] = True
    for c in range(n):
        if has_prior[c]:
            continue
        members = [keys[i] for i in np.flatnonzero(label == c)]
        poses = [k for k in members if gtsam.Symbol(k).chr() != ord("l")]
        if not poses:
            continue
        k0 = poses[0]
        pose = initial.atPose2(k0) if p.dim == 2 else initial.atPose3(k0)
        out.append((("float", k0), F.prior(k0, from_gtsam(pose), FLOAT_SIGMA_M,
                                           FLOAT_SIGMA_RAD, p.dim)))
    return out
