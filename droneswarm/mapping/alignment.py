"""Robust initial frame alignment from any verified evidence, grown by support.

For each pair of drones with inter-robot constraints, consensus sets (droneswarm.mapping.
consistency: the maximum consistent set, then the best of what is left, up to
`alignment_hypotheses`) are fitted in closed form (Umeyama / Horn; yaw-only for
gravity-aligned or planar frames): each is a hypothesis of r_from_s, even one closure
(a relative pose fixes a frame on its own). Inter-robot odometry edges are exact
hypotheses that outrank any closure set.

The frames grow like Prim's tree, from the GPS world when some drone has a frame prior,
else from the drone with the most evidence (constraints and links, ties by id): at each
step, every hypothesis that would place a not-yet-aligned drone is scored by how many of
that drone's constraints to *all* aligned drones agree with the frame it gives (not only
the pair's own), and the best one is taken. So a weakly linked drone is placed by the
hypothesis the rest of the swarm supports, and a robot with one true closure among
outliers is placed by the closure whose frame the other robots' closures confirm. A
drone no hypothesis reaches keeps its own frame, frame_known = False, with the reason;
one whose best hypotheses tie is aligned and its reason says it was ambiguous.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from droneswarm.mapping.agreement import StackedPairs, agreeing
from droneswarm.mapping.config import MappingConfig
from droneswarm.mapping.consistency import (
    PairNoise,
    consistency_matrix,
    drift_variances,
    max_clique,
    prefilter,
)
from droneswarm.mapping.geometry import inverse, project_yaw, umeyama
from droneswarm.rotations import rotation_angle

WORLD = -1  # the node of the GPS world frame in the alignment tree


@dataclass
class Correspondences:
    """Constraints between frames r (q side) and s (p side), one row each.

    ids: the constraint ids each row stands for (a tag row stands for two groups);
    var_t / var_r: each row's translation (m^2) / rotation (rad^2) variance.
    """

    r: int
    s: int
    p_m: list[np.ndarray] = field(default_factory=list)
    q_m: list[np.ndarray] = field(default_factory=list)
    h: list[np.ndarray] = field(default_factory=list)
    oriented: list[bool] = field(default_factory=list)
    ids: list[tuple[tuple, ...]] = field(default_factory=list)
    var_t: list[float] = field(default_factory=list)
    var_r: list[float] = field(default_factory=list)

    def add(self, p_m: np.ndarray, q_m: np.ndarray, h: np.ndarray | None,
            ids: tuple[tuple, ...], var_t_m2: float = 0.0, var_r_rad2: float = 0.0) -> None:
        self.p_m.append(np.asarray(p_m, dtype=float))
        self.q_m.append(np.asarray(q_m, dtype=float))
        self.h.append(np.eye(4) if h is None else h)
        self.oriented.append(h is not None)
        self.ids.append(ids)
        self.var_t.append(float(var_t_m2))
        self.var_r.append(float(var_r_rad2))

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """p (n, 3), q (n, 3), h (n, 4, 4), oriented (n,) (cached once rows stop coming)."""
        n = len(self.p_m)
        cached = self.__dict__.get("_arrays")
        if cached is None or len(cached[0]) != n:
            cached = (np.array(self.p_m).reshape(-1, 3), np.array(self.q_m).reshape(-1, 3),
                      np.array(self.h).reshape(-1, 4, 4), np.array(self.oriented, dtype=bool))
            self.__dict__["_arrays"] = cached
        return cached


@dataclass(frozen=True)
class PairAlignment:
    """r_from_s (4, 4) fitted on `inliers` (row indices) of the pair's correspondences."""

    r: int
    s: int
    r_from_s: np.ndarray
    inliers: np.ndarray
    support: int


@dataclass(frozen=True)
class Link:
    """An exact hypothesis from an inter-robot odometry edge: r_from_s (4, 4)."""

    r: int
    s: int
    r_from_s: np.ndarray


def fit_rows(p: np.ndarray, q: np.ndarray, h: np.ndarray, oriented: np.ndarray,
             rows: np.ndarray, yaw_only: bool) -> np.ndarray:
    """Closed-form r_from_s (4, 4) of the given rows (oriented rows count their rotation)."""
    src, dst = [p[rows]], [q[rows]]
    o = rows[oriented[rows]]
    if len(o):
        # an oriented row carries H = r_from_s, so p + u maps to q + R_H u for any u
        for u in np.eye(3):
            src.append(p[o] + u)
            dst.append(q[o] + np.einsum("nab,b->na", h[o, :3, :3], u))
    t = umeyama(np.vstack(src), np.vstack(dst), yaw_only=yaw_only)
    return project_yaw(t) if yaw_only else t


def fit_pair(c: Correspondences, noise: PairNoise, config: MappingConfig,
             yaw_only: bool) -> list[PairAlignment]:
    """Up to `alignment_hypotheses` consensus sets of one pair, largest first."""
    p, q, h, oriented = c.arrays()
    left = prefilter(p, q, h, oriented, noise, config)
    out: list[PairAlignment] = []
    while len(left) and len(out) < config.alignment_hypotheses:
        adj = consistency_matrix(p[left], q[left], h[left], oriented[left], noise.take(left),
                                 config)
        clique = left[max_clique(adj)]
        if not np.any(oriented[clique]) and len(clique) < 3:
            break  # tags alone: two points fix no frame
        if len(clique) < config.min_alignment_support:
            break
        out.append(PairAlignment(c.r, c.s, fit_rows(p, q, h, oriented, clique, yaw_only),
                                 clique, len(clique)))
        left = np.setdiff1d(left, clique)
    return out


def agreeing_rows(c: Correspondences, noise: PairNoise, r_from_s: np.ndarray,
                  anchor_p: np.ndarray, anchor_q: np.ndarray,
                  config: MappingConfig) -> np.ndarray:
    """(n,) bool: which rows of c agree with the transform r_from_s, fitted at anchor_p
    (s side) / anchor_q (r side); gates grow with the distance from the anchor."""
    p, q, h, oriented = c.arrays()
    lp = np.linalg.norm(p - anchor_p, axis=1)
    lq = np.linalg.norm(q - anchor_q, axis=1)
    var_t, var_r = drift_variances(
        2.0 * noise.var_t_m2, 2.0 * noise.var_r_rad2,
        (noise.rho_t_r, noise.rho_t_s, noise.rho_r_r, noise.rho_r_s), lp, lq)
    k = config.pcm_k_sigma
    gate_t = np.maximum(k * np.sqrt(var_t), config.pcm_gate_m)
    gate_r = np.maximum(k * np.sqrt(var_r), config.pcm_gate_rad)
    pred = p @ r_from_s[:3, :3].T + r_from_s[:3, 3]
    ok = np.linalg.norm(pred - q, axis=1) < gate_t
    if np.any(oriented):
        ang = rotation_angle(np.swapaxes(h[:, :3, :3], 1, 2) @ r_from_s[:3, :3])
        ok &= ~oriented | (ang < gate_r)
    return ok


@dataclass
class Frames:
    """world_from_local per drone, whether it is known, why not (or why in doubt), the root,
    and the hypotheses the tree used."""

    frames: dict[int, np.ndarray]
    known: dict[int, bool]
    reasons: dict[int, str]
    root: int
    tree: list[PairAlignment | Link]


Candidate = tuple[int, int, np.ndarray, np.ndarray, np.ndarray, PairAlignment | Link]
# one candidate's support still to count: (new drone, its placement w (4, 4), its anchor
# on the new drone's side (3,), the aligned (drone, world_from_local) to count against)
SupportTerm = tuple[int, np.ndarray, np.ndarray, list[tuple[int, np.ndarray]]]


def growth_start(drones: list[int], corr: dict[tuple[int, int], Correspondences],
                 fits: dict[tuple[int, int], list[PairAlignment]], links: list[Link],
                 priors: dict[int, np.ndarray]
                 ) -> tuple[dict[int, np.ndarray], int, list[Candidate]]:
    """grow_frames' start: the root's frame (the world when there are GPS priors, else
    the drone with the most evidence), the root, and every candidate (r, s, r_from_s,
    anchor on s's side (3,), anchor on r's side (3,), hypothesis) in a fixed order."""
    frames: dict[int, np.ndarray] = {}
    if priors:
        root = WORLD
        frames[WORLD] = np.eye(4)
    else:
        evidence = {d: 0.0 for d in drones}
        for (r, s), fl in fits.items():
            for f in fl[:1]:
                evidence[r] += f.support
                evidence[s] += f.support
        for ln in links:
            evidence[ln.r] += 1e6
            evidence[ln.s] += 1e6
        root = min(drones, key=lambda d: (-evidence[d], d))
        frames[root] = np.eye(4)
    cands: list[Candidate] = []
    for d, t in sorted(priors.items()):
        cands.append((WORLD, d, np.asarray(t, dtype=float), np.zeros(3), np.zeros(3),
                      Link(WORLD, d, np.asarray(t, dtype=float))))
    for ln in links:
        cands.append((ln.r, ln.s, ln.r_from_s, np.zeros(3), np.zeros(3), ln))
    for key in sorted(fits):
        p, q, _, _ = corr[key].arrays()
        for f in fits[key]:
            cands.append((f.r, f.s, f.r_from_s, p[f.inliers].mean(axis=0),
                          q[f.inliers].mean(axis=0), f))
    return frames, root, cands


def grow_frames(drones: list[int], corr: dict[tuple[int, int], Correspondences],
                noise: dict[tuple[int, int], PairNoise],
                fits: dict[tuple[int, int], list[PairAlignment]], links: list[Link],
                priors: dict[int, np.ndarray], config: MappingConfig) -> Frames:
    """Prim-style growth (see the module docstring). Deterministic: ties by drone ids."""
    if not drones:
        return Frames({}, {}, {}, WORLD, [])
    frames, root, cands = growth_start(drones, corr, fits, links, priors)
    reasons: dict[int, str] = {}
    tree: list[PairAlignment | Link] = []
    # a candidate's placement w of its new drone is fixed once its other end is aligned,
    # and its support is a sum over the aligned drones: each round adds only the terms of
    # the drones aligned since the candidate was last scored (the same integer sums as
    # re-scoring against every aligned drone, at a cost linear in the rounds)
    placed: dict[int, tuple[int, np.ndarray, int, int]] = {}  # n -> new, w, support, seen
    stacked = _stacked(corr, noise)
    while True:
        best: tuple | None = None
        per_drone: dict[int, list[tuple[int, np.ndarray]]] = {}
        aligned = list(frames.items())
        active: list[int] = []
        terms: list[SupportTerm] = []  # the new support terms of this round, all at once
        for n, (a, b, t, ap, aq, hyp) in enumerate(cands):
            if (a in frames) == (b in frames):
                continue
            if n not in placed:
                new, w = (b, frames[a] @ t) if a in frames else (a, frames[b] @ inverse(t))
                placed[n] = (new, w, 0, 0)
            active.append(n)
            new, w, _, seen = placed[n]
            if not isinstance(hyp, Link):
                # the anchor of the hypothesis on the new drone's side
                terms.append((new, w, ap if new == b else aq, aligned[seen:]))
        added = iter(_supports(terms, stacked, config))
        for n in active:
            hyp = cands[n][5]
            new, w, support, _ = placed[n]
            if isinstance(hyp, Link):
                score = (1, 0)
            else:
                support += next(added)
                score = (0, support)
            placed[n] = (new, w, support, len(aligned))
            per_drone.setdefault(new, []).append((score[1] if not score[0] else -1, w))
            own = hyp.support if isinstance(hyp, PairAlignment) else 0
            rank = (-score[0], -score[1], -own, new, n)  # ties: the larger consensus set
            if best is None or rank < best[0]:
                best = (rank, new, w, hyp)
        if best is None:
            break
        _, new, w, hyp = best
        frames[new] = w
        tree.append(hyp)
        if not isinstance(hyp, Link):
            top = [s for s, _ in per_drone[new] if s == -best[0][1]]
            if len(top) > 1 and _distinct(per_drone[new], -best[0][1], w):
                reasons[new] = (f"aligned by one of {len(top)} hypotheses with equal support "
                                f"({-best[0][1]} constraints): ambiguous")
    known = {d: d in frames for d in drones}
    for d in drones:
        if not known[d]:
            reasons[d] = "no consistent constraint links it to an aligned drone"
    out = {d: frames.get(d, np.eye(4)) for d in drones}
    return Frames(out, known, reasons, root, tree)


def _distinct(hyps: list[tuple[int, np.ndarray]], score: int, w0: np.ndarray) -> bool:
    """Does another top-scoring hypothesis place the drone differently from the chosen w0
    (> 1 m or 0.1 rad)?"""
    top = [w for s, w in hyps if s == score]
    for w in top:
        d = inverse(w0) @ w
        if np.linalg.norm(d[:3, 3]) > 1.0 or float(rotation_angle(d[:3, :3])) > 0.1:
            return True
    return False


def _support(new: int, w: np.ndarray, anchor_new: np.ndarray,
             aligned: Iterable[tuple[int, np.ndarray]],
             corr: dict[tuple[int, int], Correspondences], noise: dict[tuple[int, int],
                                                                         PairNoise],
             config: MappingConfig) -> int:
    """How many constraints between `new` (placed at w) and the aligned drones (drone,
    world_from_local) agree: one agreeing_rows call per aligned drone (the definition
    the batched _supports, which grow_frames uses, is tested against)."""
    total = 0
    for f, wf in aligned:
        if f == WORLD:
            continue
        key = (min(new, f), max(new, f))
        c = corr.get(key)
        if c is None:
            continue
        r, s = key
        wr, ws = (w, wf) if r == new else (wf, w)
        t = inverse(wr) @ ws
        p, q, _, _ = c.arrays()
        # anchor in the other frame: the new drone's anchor mapped through the hypothesis
        if r == new:
            aq, ap = anchor_new, (inverse(t) @ np.r_[anchor_new, 1.0])[:3]
        else:
            ap, aq = anchor_new, (t @ np.r_[anchor_new, 1.0])[:3]
        total += int(np.sum(agreeing_rows(c, noise[key], t, ap, aq, config)))
    return total


def _stacked(corr: dict[tuple[int, int], Correspondences],
             noise: dict[tuple[int, int], PairNoise]) -> tuple[StackedPairs, dict[tuple[int, int],
                                                                                  int]]:
    """Every pair's rows stacked once for _supports, and each pair's index in the stack."""
    keys = sorted(corr)
    return (StackedPairs.of([(*corr[k].arrays(), noise[k]) for k in keys]),
            {k: i for i, k in enumerate(keys)})


def _supports(terms: list[SupportTerm],
              stacked: tuple[StackedPairs, dict[tuple[int, int], int]],
              config: MappingConfig) -> list[int]:
    """_support of every term (with the pairs `_stacked`), the same integers, counted in
    one batched pass (droneswarm.mapping.agreement) instead of one agreeing_rows call per
    term and aligned drone."""
    stack, index = stacked
    entry_term: list[int] = []
    entry_pair: list[int] = []
    new_is_r: list[bool] = []
    w_new: list[np.ndarray] = []
    w_other: list[np.ndarray] = []
    anchors: list[np.ndarray] = []
    for i, (new, w, anchor_new, aligned) in enumerate(terms):
        for f, wf in aligned:
            if f == WORLD:
                continue
            key = (min(new, f), max(new, f))
            if key in index:
                entry_term.append(i)
                entry_pair.append(index[key])
                new_is_r.append(key[0] == new)
                w_new.append(w)
                w_other.append(wf)
                anchors.append(anchor_new)
    totals = [0] * len(terms)
    if not entry_term:
        return totals
    is_r = np.array(new_is_r)
    w, wf = np.array(w_new), np.array(w_other)
    wr = np.where(is_r[:, None, None], w, wf)
    ws = np.where(is_r[:, None, None], wf, w)
    t = inverse(wr) @ ws
    # anchor in the other frame: the new drone's anchor mapped through the hypothesis
    anchor_new = np.array(anchors)
    a1 = np.concatenate([anchor_new, np.ones((len(anchors), 1))], axis=1)[:, :, None]
    other = np.where(is_r[:, None], (inverse(t) @ a1)[:, :3, 0], (t @ a1)[:, :3, 0])
    ap = np.where(is_r[:, None], other, anchor_new)
    aq = np.where(is_r[:, None], anchor_new, other)
    counts = agreeing(stack, np.array(entry_pair), t, ap, aq, config).counts()
    for i, c in zip(entry_term, counts.tolist(), strict=True):
        totals[i] += c
    return totals
