"""Robust initial frame alignment: PCM consensus + closed-form rigid fit, then a tree.

For each pair of drones with inter-robot constraints, the maximum consistent set
(droneswarm.mapping.consistency) is fitted in closed form (Umeyama / Horn; yaw-only for
gravity-aligned or planar frames), which gives r_from_s and its support. A maximum-support
spanning tree from the reference (the world when some drone has a GPS frame prior, else the
lowest drone id) composes every reachable drone's world_from_local. Drones out of reach
keep their own frame and are reported frame_known = False.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from droneswarm.mapping.config import MappingConfig
from droneswarm.mapping.consistency import consistency_matrix, max_clique, prefilter
from droneswarm.mapping.geometry import inverse, project_yaw, umeyama

WORLD = -1  # the node of the GPS world frame in the alignment tree


@dataclass
class Correspondences:
    """Constraints between frames r (q side) and s (p side), one row each.

    ids: the constraint ids each row stands for (a tag row stands for two groups).
    """

    r: int
    s: int
    p_m: list[np.ndarray] = field(default_factory=list)
    q_m: list[np.ndarray] = field(default_factory=list)
    h: list[np.ndarray] = field(default_factory=list)
    oriented: list[bool] = field(default_factory=list)
    ids: list[tuple[tuple, ...]] = field(default_factory=list)

    def add(self, p_m: np.ndarray, q_m: np.ndarray, h: np.ndarray | None,
            ids: tuple[tuple, ...]) -> None:
        self.p_m.append(np.asarray(p_m, dtype=float))
        self.q_m.append(np.asarray(q_m, dtype=float))
        self.h.append(np.eye(4) if h is None else h)
        self.oriented.append(h is not None)
        self.ids.append(ids)


@dataclass(frozen=True)
class PairAlignment:
    """r_from_s (4, 4) fitted on `inliers` (row indices) of the pair's correspondences."""

    r: int
    s: int
    r_from_s: np.ndarray
    inliers: np.ndarray
    support: int


def fit_pair(c: Correspondences, config: MappingConfig, yaw_only: bool) -> PairAlignment | None:
    """Consensus + closed-form fit for one pair, None when support is too small."""
    n = len(c.p_m)
    if n == 0:
        return None
    p, q = np.array(c.p_m), np.array(c.q_m)
    h, oriented = np.array(c.h), np.array(c.oriented, dtype=bool)
    keep = prefilter(p, q, h, oriented, config)
    clique = keep[max_clique(consistency_matrix(p[keep], q[keep], h[keep], oriented[keep],
                                                config))]
    support = len(clique)
    if support < config.min_alignment_support:
        return None
    src, dst = [p[clique]], [q[clique]]
    o = clique[oriented[clique]]
    if len(o):
        # an oriented row carries H = r_from_s, so p + u maps to q + R_H u for any u
        for u in np.eye(3):
            src.append(p[o] + u)
            dst.append(q[o] + np.einsum("nab,b->na", h[o, :3, :3], u))
    t = umeyama(np.vstack(src), np.vstack(dst), yaw_only=yaw_only)
    if yaw_only:
        t = project_yaw(t)
    return PairAlignment(c.r, c.s, t, clique, support)


def spanning_frames(drones: list[int], pairs: list[PairAlignment],
                    priors: dict[int, np.ndarray]) -> tuple[dict[int, np.ndarray],
                                                            dict[int, bool], list[PairAlignment]]:
    """world_from_local per drone, frame_known per drone, and the tree's pair alignments.

    priors: drone -> world_from_local (4, 4) from GPS. Deterministic: heaviest edge first,
    ties by drone ids.
    """
    if not drones:
        return {}, {}, []
    root = WORLD if priors else min(drones)
    frames: dict[int, np.ndarray] = {}
    if priors:
        frames[WORLD] = np.eye(4)
    else:
        frames[root] = np.eye(4)
    edges: list[tuple[float, int, int, np.ndarray, PairAlignment | None]] = []
    for d, t in sorted(priors.items()):
        edges.append((float("inf"), WORLD, d, np.asarray(t, dtype=float), None))
    for fit in pairs:
        edges.append((float(fit.support), fit.r, fit.s, fit.r_from_s, fit))
    tree: list[PairAlignment] = []
    while True:
        best: tuple | None = None
        for w, a, b, t, pa in edges:
            if (a in frames) == (b in frames):
                continue
            key = (-w, min(a, b), max(a, b))
            if best is None or key < best[0]:
                best = (key, a, b, t, pa)
        if best is None:
            break
        _, a, b, t, pa_best = best
        if a in frames:
            frames[b] = frames[a] @ t
        else:
            frames[a] = frames[b] @ inverse(t)
        if pa_best is not None:
            tree.append(pa_best)
    known = {d: d in frames for d in drones}
    out = {d: frames.get(d, np.eye(4)) for d in drones}
    return out, known, tree
