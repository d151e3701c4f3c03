"""A geofence derived from the survey field, checked against the vehicles' real homes.

Real vehicles stand where they are, not where a scenario put them: their homes come from
HOME_POSITION, and they may be beside the field. `fence_from_field` makes the inclusion
fence = the field's convex hull grown by `margin_m` on every side (a polygon that contains
the disk of margin_m around every hull point, so the whole field plus margin is inside).
Every home must then be inside the fence by at least `home_clearance_m`; one that is not
is refused with a FenceError naming the drone and by how much it is outside, before any
mission is uploaded. `extend_to_homes_m` > 0 lets the fence grow to take in homes up to
that far outside it (the grown fence is the hull of the field and of each home's disk).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull

from droneswarm.missions.errors import PlanningError
from droneswarm.missions.geometry import as_polygon, contains, distance_to_boundary

_CIRCLE_POINTS = 16


class FenceError(PlanningError):
    """The fence cannot contain every home; `outside` maps sysid -> metres outside."""

    def __init__(self, message: str, outside: Mapping[int, float]) -> None:
        super().__init__(message)
        self.outside = dict(outside)


@dataclass(frozen=True)
class DerivedFence:
    polygon_ned_m: np.ndarray  # (M, 2) convex, counter-clockwise in (north, east)
    margin_m: float
    home_inside_m: dict[int, float]  # sysid -> distance from home to the fence line
    extended_for: tuple[int, ...]  # sysids whose homes made the fence grow


def _grown_hull(points: np.ndarray, radius_m: float) -> np.ndarray:
    """Convex hull of the disks of radius_m around points, as a polygon that contains them."""
    if radius_m > 0:
        r = radius_m / math.cos(math.pi / _CIRCLE_POINTS)  # polygon circumscribes the circle
        ang = 2 * math.pi * np.arange(_CIRCLE_POINTS) / _CIRCLE_POINTS
        ring = r * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        points = (points[:, None, :] + ring[None, :, :]).reshape(-1, 2)
    hull = ConvexHull(points)
    return points[hull.vertices]


def fence_from_field(
    field_ned_m: np.ndarray,
    homes_ned_m: Mapping[int, np.ndarray],
    *,
    margin_m: float = 20.0,
    home_clearance_m: float = 2.0,
    extend_to_homes_m: float = 0.0,
) -> DerivedFence:
    """field_ned_m (N, 2); homes (2,) or (3,) NED per sysid. See the module docstring."""
    field = as_polygon(field_ned_m, "field")
    for name, v in (("margin_m", margin_m), ("home_clearance_m", home_clearance_m),
                    ("extend_to_homes_m", extend_to_homes_m)):  # fmt: skip
        if not (math.isfinite(v) and v >= 0):
            raise PlanningError(f"{name} must be a finite number >= 0, got {v!r}")
    fence = _grown_hull(field, margin_m)
    homes = {s: np.asarray(h, dtype=float)[:2] for s, h in homes_ned_m.items()}

    def outside_by(poly: np.ndarray) -> dict[int, float]:
        """sysid -> metres by which a home misses being home_clearance_m inside poly."""
        out = {}
        for s, h in homes.items():
            d = distance_to_boundary(poly, h)
            inside = bool(contains(poly, h[None, :])[0])
            if not inside or d < home_clearance_m:
                out[s] = (d if not inside else -d) + home_clearance_m
        return out

    missing = outside_by(fence)
    extended: tuple[int, ...] = ()
    if missing and extend_to_homes_m > 0:
        reach = {s: d for s, d in missing.items() if d <= extend_to_homes_m + home_clearance_m}
        if len(reach) == len(missing):
            home_pts = np.array([homes[s] for s in reach])
            disks = _grown_hull(home_pts, home_clearance_m + 0.01)
            fence = _grown_hull(np.vstack([fence, disks]), 0.0)
            extended = tuple(sorted(reach))
            missing = outside_by(fence)
    if missing:
        worst = ", ".join(
            f"drone {s} home is {d:.1f} m outside" for s, d in sorted(missing.items())
        )
        raise FenceError(
            f"geofence (field + {margin_m:g} m margin) cannot contain every home with "
            f"{home_clearance_m:g} m clearance: {worst}", missing
        )  # fmt: skip
    inside = {s: distance_to_boundary(fence, h) for s, h in homes.items()}
    return DerivedFence(fence, margin_m, inside, extended)
