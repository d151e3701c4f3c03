"""Least distance between two drones' flights, in space ("paths") or in time ("timed").

- "paths" (conservative): the least 3-D distance between any leg of one drone and any
  leg of the other, whatever the timing: paths that cross conflict even if the drones
  would pass minutes apart.
- "timed": both start together and fly their legs at the plan's CHANGE_SPEED (else
  default_speed_mps), holding where the plan holds; the least distance between their
  positions at the same instant, exact for piecewise-linear motion (closed form per
  interval between the two timelines' knots).
Both exempt the vertical climb over each drone's home at take-off and the final descent
onto it (co-located launch pads are a ground-operations matter); "timed" stops when the
first drone has finished its plan.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from droneswarm.missions.geometry import segment_distances
from droneswarm.missions.model import Leg

Separation = Literal["paths", "timed"]


@dataclass(frozen=True)
class Closest:
    """The closest approach: distance, the item each drone flies to then, when (timed)."""

    distance_m: float
    item_a: int
    item_b: int
    time_s: float | None  # None for "paths"


def closest_approach(
    legs_a: list[Leg],
    home_a: np.ndarray,
    legs_b: list[Leg],
    home_b: np.ndarray,
    mode: Separation = "paths",
    default_speed_mps: float = 5.0,
) -> Closest | None:
    """Closest approach of two drones' legs (MissionPlan.legs()); None if nothing to compare."""
    hit: tuple[float, int, int, float | None] | None
    if mode == "paths":
        hit = _closest_paths(legs_a, legs_b, home_a, home_b)
    else:
        hit = _closest_timed(legs_a, legs_b, home_a, home_b, default_speed_mps)
    return None if hit is None else Closest(*hit)


def _exempt(leg: Leg, home: np.ndarray) -> bool:
    """A vertical leg over home: the take-off climb or the landing descent."""
    horiz = np.linalg.norm(leg.end_m[:2] - leg.start_m[:2])
    return bool(horiz < 0.5 and np.linalg.norm(leg.start_m[:2] - home[:2]) < 0.5)


def _kept(legs: list[Leg], home: np.ndarray) -> list[Leg]:
    return [leg for leg in legs if not _exempt(leg, home) and leg.length_m > 0]


def _closest_paths(
    la: list[Leg], lb: list[Leg], ha: np.ndarray, hb: np.ndarray
) -> tuple[float, int, int, None] | None:
    ka, kb = _kept(la, ha), _kept(lb, hb)
    if not ka or not kb:
        return None
    d = segment_distances(
        np.array([x.start_m for x in ka]),
        np.array([x.end_m for x in ka]),
        np.array([x.start_m for x in kb]),
        np.array([x.end_m for x in kb]),
    )
    i, j = np.unravel_index(int(np.argmin(d)), d.shape)
    return float(d[i, j]), ka[i].item_index, kb[j].item_index, None


def _timeline(
    legs: list[Leg], home: np.ndarray, default_speed_mps: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Knot times (K,), positions (K, 3), and per interval (K-1,) item index and exempt flag."""
    t, pts, idx, ex = [0.0], [legs[0].start_m if legs else home], [], []
    for leg in legs:
        speed = leg.speed_mps or default_speed_mps
        t.append(t[-1] + leg.length_m / speed)
        pts.append(leg.end_m)
        idx.append(leg.item_index)
        ex.append(_exempt(leg, home))
        if leg.hold_s > 0:
            t.append(t[-1] + leg.hold_s)
            pts.append(leg.end_m)
            idx.append(leg.item_index)
            ex.append(False)
    return np.array(t), np.array(pts), np.array(idx, dtype=int), np.array(ex, dtype=bool)


def _closest_timed(
    la: list[Leg], lb: list[Leg], ha: np.ndarray, hb: np.ndarray, default_speed_mps: float
) -> tuple[float, int, int, float] | None:
    ta, pa, ia, ea = _timeline(la, ha, default_speed_mps)
    tb, pb, ib, eb = _timeline(lb, hb, default_speed_mps)
    end = min(ta[-1], tb[-1])  # after that one drone has finished (landed or holding)
    knots = np.unique(np.concatenate([ta[ta <= end], tb[tb <= end], [end]]))
    if len(knots) < 2:
        return None
    xa = np.stack([np.interp(knots, ta, pa[:, k]) for k in range(3)], axis=1)
    xb = np.stack([np.interp(knots, tb, pb[:, k]) for k in range(3)], axis=1)
    mid = 0.5 * (knots[:-1] + knots[1:])
    sa = np.clip(np.searchsorted(ta, mid) - 1, 0, max(len(ia) - 1, 0))
    sb = np.clip(np.searchsorted(tb, mid) - 1, 0, max(len(ib) - 1, 0))
    if len(ia) == 0 or len(ib) == 0:
        return None
    active = ~ea[sa] & ~eb[sb]
    d0, d1 = xa[:-1] - xb[:-1], xa[1:] - xb[1:]
    dd = d1 - d0
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.clip(-np.einsum("ij,ij->i", d0, dd) / np.einsum("ij,ij->i", dd, dd), 0.0, 1.0)
    u = np.nan_to_num(u)
    dist = np.linalg.norm(d0 + u[:, None] * dd, axis=1)
    dist = np.where(active, dist, math.inf)
    k = int(np.argmin(dist))
    if not math.isfinite(dist[k]):
        return None
    when = float(knots[k] + u[k] * (knots[k + 1] - knots[k]))
    return float(dist[k]), int(ia[sa[k]]), int(ib[sb[k]]), when
