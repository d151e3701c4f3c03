"""Survey: split a convex polygon into one lawnmower region per drone and plan each.

1. Sweep lines run along `SurveyConfig.sweep_angle_deg` (default: the polygon's longest
   edge, which minimises turns); line spacing is the camera's across-track footprint at
   alt_m times (1 - overlap) (alt_step_m layers drones higher, which only widens it).
2. The polygon is cut across the sweep direction into contiguous strips of equal area,
   one per drone (strips ordered along the cut axis).
3. Each strip gets evenly spaced lines (never wider apart than the spacing); each line
   spans the strip's extent within its band, so every point of the polygon lies under
   some line's footprint.
   A line may end outside the polygon, by up to half a spacing times the slope of a
   slanted edge, so that the footprint reaches the corners: give a geofence that margin.
4. Drones are assigned to strips minimising transit (home -> first waypoint and last
   waypoint -> home, best of the 4 ways to fly each lawnmower) with
   scipy.optimize.linear_sum_assignment.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from droneswarm.geo import GeoOrigin
from droneswarm.missions.errors import PlanningError
from droneswarm.missions.geometry import as_polygon, clip_band, is_convex, polygon_area
from droneswarm.missions.model import MissionItem, MissionPlan, vector3
from droneswarm.missions.rtl import ENDINGS, Ending, ending_items


@dataclass(frozen=True)
class CameraConfig:
    """A nadir camera's field of view; across-track is the one that sets line spacing."""

    hfov_deg: float = 70.0  # across track
    vfov_deg: float = 55.0  # along track

    def footprint_m(self, alt_m: float) -> tuple[float, float]:
        """(across, along) ground footprint in metres at alt_m above flat ground."""
        across = 2.0 * alt_m * math.tan(math.radians(self.hfov_deg) / 2.0)
        along = 2.0 * alt_m * math.tan(math.radians(self.vfov_deg) / 2.0)
        return across, along


@dataclass(frozen=True)
class SurveyConfig:
    alt_m: float = 30.0  # above each drone's home
    speed_mps: float = 5.0
    overlap: float = 0.2  # side overlap fraction between neighbouring lines, [0, 1)
    camera: CameraConfig = field(default_factory=CameraConfig)
    end: Ending = "rtl"
    sweep_angle_deg: float | None = None  # direction of the lines from north; None: longest edge
    acceptance_radius_m: float = 2.0
    alt_step_m: float = 0.0  # drone k (by sysid) flies at alt_m + k * alt_step_m: layered transit

    def altitude_m(self, rank: int) -> float:
        return self.alt_m + rank * self.alt_step_m

    def __post_init__(self) -> None:
        if not self.alt_m > 0:
            raise PlanningError(f"SurveyConfig.alt_m must be > 0, got {self.alt_m}")
        if not self.alt_step_m >= 0:
            raise PlanningError(f"SurveyConfig.alt_step_m must be >= 0, got {self.alt_step_m}")
        if not self.speed_mps > 0:
            raise PlanningError(f"SurveyConfig.speed_mps must be > 0, got {self.speed_mps}")
        if not 0.0 <= self.overlap < 1.0:
            raise PlanningError(f"SurveyConfig.overlap must be in [0, 1), got {self.overlap}")
        if not 0.0 < self.camera.hfov_deg < 180.0:
            raise PlanningError(
                f"CameraConfig.hfov_deg must be in (0, 180), got {self.camera.hfov_deg}"
            )
        if self.end not in ENDINGS:
            raise PlanningError(f"SurveyConfig.end must be one of {ENDINGS}, got {self.end!r}")

    def line_spacing_m(self) -> float:
        return self.camera.footprint_m(self.alt_m)[0] * (1.0 - self.overlap)


@dataclass(frozen=True)
class SurveyResult:
    """plans and regions by sysid; lines_m[sysid]: (L, 2, 2) line endpoints (north, east)."""

    plans: dict[int, MissionPlan]
    regions_m: dict[int, np.ndarray]
    lines_m: dict[int, np.ndarray]
    line_spacing_m: float
    footprint_m: tuple[float, float]


def plan_survey(
    polygon_m: object,
    homes_m: Mapping[int, object],
    origin: GeoOrigin,
    config: SurveyConfig | None = None,
    *,
    starts_m: Mapping[int, object] | None = None,
) -> SurveyResult:
    """polygon_m: (N, 2) convex, world NED (north, east); homes_m: sysid -> (3,) launch point.

    starts_m (sysid -> (3,) NED), for drones already in the air: their plan starts there
    without a TAKEOFF item, and transit is measured from there.
    """
    cfg = config or SurveyConfig()
    poly = as_polygon(polygon_m, "survey polygon")
    if not is_convex(poly):
        raise PlanningError("survey polygon must be convex (split it into convex parts first)")
    if not homes_m:
        raise PlanningError("no drones to survey with")
    homes = {s: vector3(h, f"homes_m[{s}]") for s, h in sorted(homes_m.items())}
    starts = {s: vector3(p, f"starts_m[{s}]") for s, p in (starts_m or {}).items() if s in homes}
    u_hat = _sweep_axis(poly, cfg.sweep_angle_deg)
    v_hat = np.array([-u_hat[1], u_hat[0]])
    spacing = cfg.line_spacing_m()
    cuts = _equal_area_cuts(poly, v_hat, len(homes))
    strips = [
        _strip_lines(poly, u_hat, v_hat, lo, hi, spacing)
        for lo, hi in zip(cuts[:-1], cuts[1:], strict=True)
    ]
    sysids = list(homes)
    cost = np.zeros((len(sysids), len(strips)))
    best: dict[tuple[int, int], np.ndarray] = {}
    for i, s in enumerate(sysids):
        for j, lines in enumerate(strips):
            route, cost[i, j] = _best_route(lines, starts.get(s, homes[s])[:2], homes[s][:2])
            best[(i, j)] = route
    rows, cols = linear_sum_assignment(cost)
    plans: dict[int, MissionPlan] = {}
    regions: dict[int, np.ndarray] = {}
    lines_out: dict[int, np.ndarray] = {}
    for i, j in zip(rows, cols, strict=True):
        s, home = sysids[i], homes[sysids[i]]
        z = home[2] - cfg.altitude_m(i)
        radius = cfg.acceptance_radius_m
        items = [] if s in starts else [MissionItem.takeoff([home[0], home[1], z])]
        items.append(MissionItem.change_speed(cfg.speed_mps))
        items += [
            MissionItem.waypoint([p[0], p[1], z], acceptance_radius_m=radius) for p in best[(i, j)]
        ]
        items += ending_items(cfg.end, home)
        plans[s] = MissionPlan(
            sysid=s, items=tuple(items), origin=origin, home_m=home, start_m=starts.get(s)
        )
        regions[s] = clip_band(poly, v_hat, cuts[j], cuts[j + 1])
        lines_out[s] = strips[j]
    return SurveyResult(plans, regions, lines_out, spacing, cfg.camera.footprint_m(cfg.alt_m))


def _sweep_axis(poly: np.ndarray, angle_deg: float | None) -> np.ndarray:
    if angle_deg is not None:
        a = math.radians(angle_deg)
        return np.array([math.cos(a), math.sin(a)])
    edges = np.roll(poly, -1, axis=0) - poly
    e = edges[int(np.argmax(np.linalg.norm(edges, axis=1)))]
    return np.asarray(e / np.linalg.norm(e))


def _equal_area_cuts(poly: np.ndarray, v_hat: np.ndarray, k: int) -> list[float]:
    """k+1 offsets along v_hat cutting poly into k strips of equal area (bisection)."""
    v = poly @ v_hat
    lo, hi = float(v.min()), float(v.max())
    total = abs(polygon_area(poly))

    def area_below(c: float) -> float:
        q = clip_band(poly, v_hat, lo, c)
        return abs(polygon_area(q)) if len(q) >= 3 else 0.0

    cuts = [lo]
    for n in range(1, k):
        a, b = cuts[-1], hi
        for _ in range(60):
            mid = 0.5 * (a + b)
            a, b = (mid, b) if area_below(mid) < total * n / k else (a, mid)
        cuts.append(0.5 * (a + b))
    return cuts + [hi]


def _strip_lines(
    poly: np.ndarray, u_hat: np.ndarray, v_hat: np.ndarray, lo: float, hi: float, spacing: float
) -> np.ndarray:
    """(L, 2, 2) sweep lines (north, east) covering the strip lo <= v <= hi."""
    n = max(1, math.ceil((hi - lo) / spacing - 1e-9))
    step = (hi - lo) / n
    lines = []
    for j in range(n):
        vc = lo + (j + 0.5) * step
        band = clip_band(poly, v_hat, vc - step / 2, vc + step / 2)
        if len(band) < 3:
            continue
        u = band @ u_hat
        lines.append([u.min() * u_hat + vc * v_hat, u.max() * u_hat + vc * v_hat])
    return np.array(lines, dtype=float).reshape(-1, 2, 2)


def _best_route(
    lines: np.ndarray, start_xy: np.ndarray, home_xy: np.ndarray
) -> tuple[np.ndarray, float]:
    """The lawnmower vertices (M, 2) of the 4 orientations with least transit, and it."""
    if len(lines) == 0:
        raise PlanningError("a survey strip has no sweep lines (polygon too thin?)")
    best: tuple[np.ndarray, float] | None = None
    for order in (lines, lines[::-1]):
        for flip in (False, True):
            pts = []
            for j, (a, b) in enumerate(order):
                forward = (j % 2 == 0) != flip
                pts += [a, b] if forward else [b, a]
            route = np.array(pts)
            cost = float(np.linalg.norm(route[0] - start_xy) + np.linalg.norm(route[-1] - home_xy))
            if best is None or cost < best[1]:
                best = (route, cost)
    assert best is not None  # four candidates were scored
    return best


class LostRegions:
    """Which survey regions must be flown again, because the drone flying them dropped out.

    Every drone owes the regions it was given (its survey strip, then any share of a lost
    drone's region it took over). When it drops out, all it owed is handed back, once, in
    sysid order, for the drones still flying to re-plan; a drone lost while flying a
    re-plan hands back that share too. Nothing a lost drone was given is forgotten.
    """

    def __init__(self, survey: SurveyResult) -> None:
        self._owed: dict[int, list[np.ndarray]] = {}
        self._handed_back: set[int] = set()
        self.assign(survey)

    def assign(self, survey: SurveyResult) -> None:
        """Each drone of `survey` now also owes its region there."""
        for s, region in sorted(survey.regions_m.items()):
            self._owed.setdefault(s, []).append(region)

    def owed(self, sysid: int) -> list[np.ndarray]:
        """The regions drone sysid was given, in the order it was given them."""
        return list(self._owed.get(sysid, ()))

    def take(self, lost: set[int] | frozenset[int]) -> list[tuple[int, np.ndarray]]:
        """(lost sysid, region) for every region owed by a lost drone not handed back
        yet, in sysid order, then in the order given; each drone is handed back once."""
        out: list[tuple[int, np.ndarray]] = []
        for s in sorted(set(lost) - self._handed_back):
            self._handed_back.add(s)
            out += [(s, region) for region in self._owed.get(s, ())]
        return out


def replan_lost_region(
    result: SurveyResult,
    lost_sysid: int,
    homes_m: Mapping[int, object],
    origin: GeoOrigin,
    config: SurveyConfig | None = None,
    *,
    starts_m: Mapping[int, object] | None = None,
) -> SurveyResult:
    """Split the region of a drone that dropped out among the drones in homes_m.

    The whole region is re-flown (what the lost drone covered before it went is not
    known for sure). Each remaining drone gets a plan for its share, to fly after its own.
    """
    if lost_sysid not in result.regions_m:
        raise PlanningError(f"drone {lost_sysid} had no survey region")
    rest = {s: h for s, h in homes_m.items() if s != lost_sysid}
    if not rest:
        raise PlanningError(f"no drones left to take over drone {lost_sysid}'s region")
    starts = {s: p for s, p in (starts_m or {}).items() if s != lost_sysid}
    return plan_survey(result.regions_m[lost_sysid], rest, origin, config, starts_m=starts)
