"""The residual scale of the stated covariances, learnt from the tightest large cluster of
inter-robot closures, for graphs whose own graphs measure nothing.

own_scale learns how much the stated covariances overstate the noise from the drones' own
loops. A split with no own loops (each drone flew once, every loop closes between drones:
gtsam's w100_30 at K=3 / 5, which states 1 m / 1 rad per step where its noise is 20-30x
smaller) gives it nothing, and at the stated scale every random inter-robot closure is
consistent with every other: the first consensus took all 13 of 13 outliers in (ATE 1.8-
3.9 m, recall 0.08-0.65 at p 0.3-0.9).

The evidence left is the closures' agreement among themselves. True closures of one drone
pair agree on r_from_s up to their noise and the drift between them; random ones do not
agree at that scale. PCM's pairwise test at a variance factor f (every variance and drift
rate times f) is monotone in f, so each pair (i, j) of a drone pair's closures has a
smallest factor f_ij at which it passes; for a cluster of true closures at noise factor s,
f_ij is about s D / k^2 (k = pcm_k_sigma, D the squared normalised error, of order 1). The
scale of a set is read as k^2 times the median over its members of each member's median
f_ij (a member with half the set agreeing with it at f): that holds while more than half
of the set are true closures, which the iteration makes so:

    f = f0; repeat: C = PCM's maximum clique at f; f = min(f, margin k^2 med_i med_j f_ij)

until f stops falling by 10%. It starts at f0, the smallest factor of a descending grid
whose maximum clique is consistent by its own scale (`_start`): from 1, a clique mostly of
random closures (consistent with one another at the stated scale) is a fixed point, while
at a tighter factor they fall apart and a true cluster holds (w100_30 at p 0.9: 28 true
closures among 121). f_ij is read on a log grid (GRID_STEPS from `floor` to f), on the
variances alone (PCM's absolute floors, which pass a tight cluster at any factor, are left
out while it is read); a pair of more than MAX_ROWS closures and a clique of more than
MAX_MEMBERS are read on evenly spaced subsets (a scale needs no more, and each grid step
is a consistency matrix). `margin` (2) takes D's median as 1/2, the looser end of where it
lies, so the factor errs wide. Of the drone pairs whose final clique holds at least
`min_closures`, the tightest gives the factor, clipped to [floor, 1] (random closures do
not form such a clique at a tight factor, and a pair of only random closures reads near
1); with none, nothing is learnt. A cluster tighter than the grid reaches reads as its
bottom (margin k^2 floor = 0.0032 at floor 1e-4): it is then at most that.

Random closures are what this rejects; closures that agree with one another (a repeated
structure seen twice) are a cluster like true ones, and their spread is still the sensor's.
droneswarm's flights are unchanged: their inter-robot evidence is shared tags, not closures.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from droneswarm.mapping.config import MappingConfig
from droneswarm.mapping.consistency import PairNoise, consistency_matrix, max_clique

GRID_STEPS = 24  # log-spaced factors between floor and the current one
MAX_ROUNDS = 8
MAX_MEMBERS = 64  # a larger clique's scale is read on this many of its members
MAX_ROWS = 400  # a pair with more closures is read on this many of them
MARGIN = 2.0
FLOOR_FREE = 1e-12  # PCM's absolute floors while the scale is read
START_STEPS = 9  # the start's grid: 1 to floor in steps of 10^0.5 (floor 1e-4)


@dataclass(frozen=True)
class PairClosures:
    """One drone pair's relative-pose closures, as PCM takes them: p_m, q_m (n, 3), h
    (n, 4, 4) r_from_s hypotheses, noise at the stated scale."""

    pair: tuple[int, int]
    p_m: np.ndarray
    q_m: np.ndarray
    h: np.ndarray
    noise: PairNoise


@dataclass(frozen=True)
class PairScale:
    """factor: what the stated covariances are multiplied by, in [floor, 1]; pair and
    members: the drone pair and the size of the clique it was read on (None, 0 when
    nothing was learnt); rounds: iterations."""

    factor: float
    pair: tuple[int, int] | None
    members: int
    rounds: int

    @property
    def applied(self) -> bool:
        return self.pair is not None and self.factor < 1.0


NOT_LEARNT = PairScale(1.0, None, 0, 0)


def _spread(n: int, m: int) -> np.ndarray:
    """m indices spread evenly over 0..n-1 (m < n; no repeats)."""
    return np.unique(np.linspace(0, n - 1, m).round().astype(np.int64))


def _subset(pc: PairClosures, idx: np.ndarray) -> PairClosures:
    return PairClosures(pc.pair, pc.p_m[idx], pc.q_m[idx], pc.h[idx], pc.noise.take(idx))


def _factor_matrix(pc: PairClosures, idx: np.ndarray, grid: np.ndarray,
                   config: MappingConfig) -> np.ndarray:
    """(m, m) the smallest grid factor at which each pair of rows idx passes PCM (inf
    where none does); the test is monotone in the factor."""
    m = len(idx)
    need = np.full((m, m), np.inf)
    ori = np.ones(m, dtype=bool)
    noise = pc.noise.take(idx)
    for f in grid[::-1]:  # largest first: a pair failing at f fails below it
        ok = consistency_matrix(pc.p_m[idx], pc.q_m[idx], pc.h[idx], ori, noise.scaled(f),
                                config)
        need[ok] = f
        if not ok.any():
            break
    return need


def _set_scale(pc: PairClosures, idx: np.ndarray, f: float, floor: float,
               config: MappingConfig) -> float:
    """k^2 x the median over members of their median pairwise factor (see the module
    docstring), read on a log grid from floor to f."""
    if len(idx) > MAX_MEMBERS:  # evenly spaced: deterministic, the same replica to replica
        idx = idx[_spread(len(idx), MAX_MEMBERS)]
    grid = np.geomspace(floor, f, GRID_STEPS)
    need = _factor_matrix(pc, idx, grid, config)
    np.fill_diagonal(need, np.nan)
    per_member = np.nanmedian(need, axis=1)
    return MARGIN * config.pcm_k_sigma**2 * float(np.median(per_member))


def _clique(pc: PairClosures, f: float, config: MappingConfig) -> np.ndarray:
    """PCM's maximum clique of pc's closures at variance factor f."""
    ori = np.ones(len(pc.p_m), dtype=bool)
    return max_clique(consistency_matrix(pc.p_m, pc.q_m, pc.h, ori, pc.noise.scaled(f),
                                         config))


_Read = tuple[np.ndarray, float]  # a clique at some factor and its _set_scale


def _start(pc: PairClosures, floor: float, min_closures: int, config: MappingConfig
           ) -> tuple[float, _Read | None]:
    """Where the iteration starts: the smallest factor of a descending log grid (1 to
    floor, START_STEPS) whose maximum clique, of at least min_closures, is consistent at
    that factor by its own scale (_set_scale <= f), with that clique and scale (the
    iteration's first round at it); 1 and None when none is. From 1 a clique mostly of
    random closures (consistent with one another at the stated scale) is a fixed point
    of the iteration; at a tighter factor they fall apart while a true cluster holds."""
    best: tuple[float, _Read | None] = (1.0, None)
    for f in np.geomspace(1.0, floor, START_STEPS)[1:]:
        clique = _clique(pc, float(f), config)
        if len(clique) < min_closures:
            break  # (a tighter factor keeps fewer)
        scale = _set_scale(pc, clique, float(f), floor, config)
        if scale <= f:
            best = (float(f), (clique, scale))
        elif best[1] is not None:
            break  # below the cluster's own scale
    return best


def pair_scale(pairs: Sequence[PairClosures], config: MappingConfig, floor: float,
               min_closures: int) -> PairScale:
    """The PairScale of the drone pairs' closures (see the module docstring)."""
    # PCM's absolute floors (pcm_gate_m, pcm_gate_rad) pass a tight cluster at any factor,
    # which would read as the bottom of the grid: the scale is read on the variances alone
    config = dataclasses.replace(config, pcm_gate_m=FLOOR_FREE, pcm_gate_rad=FLOOR_FREE)
    best = NOT_LEARNT
    for pc in sorted(pairs, key=lambda x: x.pair):
        n = len(pc.p_m)
        if n < min_closures:
            continue
        if n > MAX_ROWS:  # evenly spaced: deterministic; a scale needs no more
            pc = _subset(pc, _spread(n, MAX_ROWS))
        f, read = _start(pc, floor, min_closures, config)
        members, rounds = 0, 0
        while rounds < MAX_ROUNDS:
            if read is None:
                clique = _clique(pc, f, config)
                if len(clique) < min_closures:
                    break  # (at a tightened f: the factor before it stands, with its clique)
                read = (clique, _set_scale(pc, clique, f, floor, config))
            (clique, scale), read = read, None
            members, rounds = int(len(clique)), rounds + 1
            new = min(f, scale)
            if not np.isfinite(new) or new >= 0.9 * f:
                break
            f = max(new, floor)
        f = float(np.clip(f, floor, 1.0))
        if members >= min_closures and (best.pair is None or f < best.factor):
            best = PairScale(f, pc.pair, members, rounds)
    return best
