"""Validation before anything leaves: geofence, altitude, separation, battery.

`validate_plans` returns a ValidationReport listing every broken rule, each message
naming the drone, the item index and the rule ("drone 3 item 7: outside geofence by
12.4 m"). Only a passing report hands out `UploadablePlans`, the one type the upload
path should accept, so a plan that failed validation cannot be uploaded by mistake.
Plans are immutable (frozen dataclasses, read-only arrays), so a cleared plan cannot be
changed after its check either.

Not modelled: an autopilot's own RTL climb (PX4 RTL_RETURN_ALT, ArduPilot RTL_ALT): RTL
is checked as level flight home at the last altitude, so keep those parameters within
max_alt_m; wind, and the time spent accelerating.

Separation (`SafetyRules.separation`, see droneswarm.missions.separation): "paths"
(default, conservative: in space, whatever the timing) or "timed" (same instant, drones
starting together at their planned speeds).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from droneswarm.mavlink.mission_items import MissionItemInt
from droneswarm.missions.errors import MissionValidationError, PlanningError
from droneswarm.missions.frames import DroneFrame, to_drone_frame
from droneswarm.missions.geometry import (
    as_polygon,
    contains,
    distance_to_boundary,
    segment_crosses_polygon,
)
from droneswarm.missions.model import Autopilot, Leg, MissionCommand, MissionPlan
from droneswarm.missions.separation import Separation, closest_approach
from droneswarm.world import DroneEstimate


@dataclass(frozen=True)
class BatteryModel:
    """Energy use as percent of a full battery: per km flown and per minute hovering."""

    pct_per_km: float
    reserve_pct: float = 20.0
    hover_pct_per_min: float = 0.0

    @classmethod
    def from_wh(
        cls,
        cruise_wh_per_km: float,
        capacity_wh: float,
        reserve_pct: float = 20.0,
        hover_w: float = 0.0,
    ) -> BatteryModel:
        """From cruise energy per km, pack capacity and hover power."""
        if not capacity_wh > 0:
            raise PlanningError(f"capacity_wh must be > 0, got {capacity_wh}")
        return cls(
            100.0 * cruise_wh_per_km / capacity_wh,
            reserve_pct,
            100.0 * hover_w / 60.0 / capacity_wh,
        )

    def used_pct(self, length_m: float, hold_s: float) -> float:
        return self.pct_per_km * length_m / 1000.0 + self.hover_pct_per_min * hold_s / 60.0


@dataclass(frozen=True)
class SafetyRules:
    """geofence_ned_m: (N, 2) inclusion polygon (north, east) or None; altitudes above home."""

    geofence_ned_m: np.ndarray | None = None
    min_alt_m: float = 2.0
    max_alt_m: float = 120.0
    min_separation_m: float = 0.0  # 0 disables the separation check
    separation: Separation = "paths"
    battery: BatteryModel | None = None
    default_speed_mps: float = 5.0  # for "timed" separation where a plan sets no speed

    def __post_init__(self) -> None:
        if self.geofence_ned_m is not None:
            fence = as_polygon(self.geofence_ned_m, "SafetyRules.geofence_ned_m")
            fence.setflags(write=False)
            object.__setattr__(self, "geofence_ned_m", fence)
        if not self.min_alt_m <= self.max_alt_m:
            raise PlanningError(
                f"SafetyRules: min_alt_m {self.min_alt_m} > max_alt_m {self.max_alt_m}"
            )
        if self.separation not in ("paths", "timed"):
            raise PlanningError(
                f"SafetyRules.separation must be 'paths' or 'timed', got {self.separation!r}"
            )
        if not self.default_speed_mps > 0:
            raise PlanningError("SafetyRules.default_speed_mps must be > 0")


@dataclass(frozen=True)
class Violation:
    sysid: int
    item_index: int | None  # None: the plan as a whole or its home
    rule: str  # "plan", "altitude", "geofence", "separation", "battery"
    message: str


_TOKEN = object()
_ON_FENCE_M = 0.01  # a point this close to the fence line counts as on it (inside)


class UploadablePlans:
    """Plans that passed validation; obtainable only from a passing ValidationReport."""

    def __init__(self, plans: Mapping[int, MissionPlan], rules: SafetyRules, token: object):
        if token is not _TOKEN:
            raise TypeError("UploadablePlans come from check_plans / ValidationReport.uploadable")
        self.plans: Mapping[int, MissionPlan] = MappingProxyType(dict(plans))
        self.rules = rules

    @property
    def sysids(self) -> list[int]:
        return sorted(self.plans)

    def upload_rows(self, sysid: int, frame: DroneFrame | None = None) -> list[MissionItemInt]:
        """Rows for `DroneAdapter.upload_mission`: no home row (the mission protocol client
        adds ArduPilot's seq 0 itself). frame: the drone's own frame when it is not the
        world frame (GPS-denied drones; see droneswarm.missions.frames)."""
        plan = self.plans[sysid]
        return (plan if frame is None else to_drone_frame(plan, frame)).to_mission_items("px4")

    def items_for(self, sysid: int, autopilot: Autopilot = "px4") -> list[MissionItemInt]:
        """The rows as files hold them: ArduPilot's with its home row at seq 0."""
        return self.plans[sysid].to_mission_items(autopilot)


@dataclass(frozen=True)
class ValidationReport:
    plans: Mapping[int, MissionPlan]
    rules: SafetyRules
    violations: tuple[Violation, ...] = field(default=())

    @property
    def ok(self) -> bool:
        return not self.violations

    def messages(self) -> list[str]:
        return [v.message for v in self.violations]

    def for_drone(self, sysid: int) -> list[Violation]:
        return [v for v in self.violations if v.sysid == sysid]

    def uploadable(self) -> UploadablePlans:
        """The plans, cleared for upload; MissionValidationError if any rule is broken."""
        if self.violations:
            n = len(self.violations)
            head = f"{n} mission rule violation{'s' if n > 1 else ''}: "
            raise MissionValidationError(head + "; ".join(self.messages()), self.violations)
        return UploadablePlans(self.plans, self.rules, _TOKEN)


def check_plans(
    plans: Mapping[int, MissionPlan],
    rules: SafetyRules,
    drones: Mapping[int, DroneEstimate] | None = None,
) -> UploadablePlans:
    """validate_plans(...).uploadable(): the plans, or MissionValidationError naming each rule."""
    return validate_plans(plans, rules, drones).uploadable()


def validate_plans(
    plans: Mapping[int, MissionPlan],
    rules: SafetyRules,
    drones: Mapping[int, DroneEstimate] | None = None,
) -> ValidationReport:
    """Check every rule on every plan. drones (optional) give each drone's battery_pct;
    without them a full battery is assumed."""
    found: list[Violation] = []
    legs = {s: plans[s].legs() for s in sorted(plans)}
    for sysid in sorted(plans):
        plan = plans[sysid]
        if plan.sysid != sysid:
            found.append(
                Violation(sysid, None, "plan", f"drone {sysid}: plan is for drone {plan.sysid}")
            )
        if not plan.items:
            found.append(Violation(sysid, None, "plan", f"drone {sysid}: plan has no items"))
        found += _altitude(plan, rules)
        if rules.geofence_ned_m is not None:
            found += _geofence(plan, legs[sysid], rules.geofence_ned_m)
        if rules.battery is not None:
            pct = 100.0
            if drones is not None and sysid in drones:
                pct = float(drones[sysid].battery_pct)
            found += _battery(plan, legs[sysid], rules.battery, pct)
    if rules.min_separation_m > 0:
        found += _separation(plans, legs, rules)
    return ValidationReport(MappingProxyType(dict(plans)), rules, tuple(found))


def _altitude(plan: MissionPlan, rules: SafetyRules) -> list[Violation]:
    out = []
    for i, it in enumerate(plan.items):
        if it.position_m is None or it.command is MissionCommand.LAND:
            continue
        alt = float(plan.home_m[2] - it.position_m[2])
        if alt < rules.min_alt_m:
            msg = f"altitude {alt:.1f} m below min_alt_m {rules.min_alt_m:g} m"
        elif alt > rules.max_alt_m:
            msg = f"altitude {alt:.1f} m above max_alt_m {rules.max_alt_m:g} m"
        else:
            continue
        out.append(Violation(plan.sysid, i, "altitude", f"drone {plan.sysid} item {i}: {msg}"))
    return out


def _geofence(plan: MissionPlan, legs: list[Leg], fence: np.ndarray) -> list[Violation]:
    out = []
    s = plan.sysid
    home = plan.home_m[:2]
    d = distance_to_boundary(fence, home)
    if not contains(fence, home)[0] and d > _ON_FENCE_M:
        out.append(Violation(s, None, "geofence", f"drone {s} home: outside geofence by {d:.1f} m"))
    flagged: set[int] = set()
    for i, it in enumerate(plan.items):
        if it.position_m is not None and not contains(fence, it.position_m[:2])[0]:
            d = distance_to_boundary(fence, it.position_m[:2])
            if d <= _ON_FENCE_M:
                continue
            flagged.add(i)
            out.append(
                Violation(s, i, "geofence", f"drone {s} item {i}: outside geofence by {d:.1f} m")
            )
    for leg in legs:
        ends_inside = contains(fence, np.array([leg.start_m[:2], leg.end_m[:2]]))
        if leg.item_index in flagged or not ends_inside.all():
            continue  # a leg from or to a point outside is already reported by that point
        if segment_crosses_polygon(fence, leg.start_m[:2], leg.end_m[:2]):
            flagged.add(leg.item_index)
            out.append(
                Violation(
                    s,
                    leg.item_index,
                    "geofence",
                    f"drone {s} item {leg.item_index}: leg to it leaves the geofence",
                )
            )
    return out


def _battery(
    plan: MissionPlan, legs: list[Leg], model: BatteryModel, battery_pct: float
) -> list[Violation]:
    total_m = sum(leg.length_m for leg in legs)
    total_pct = model.used_pct(total_m, sum(leg.hold_s for leg in legs))
    budget = battery_pct - model.reserve_pct
    used = 0.0
    for leg in legs:
        used += model.used_pct(leg.length_m, leg.hold_s)
        if used > budget + 1e-9:
            s, i = plan.sysid, leg.item_index
            msg = (
                f"drone {s} item {i}: battery would fall below the {model.reserve_pct:g}% "
                f"reserve (plan of {total_m / 1000:.2f} km needs {total_pct:.1f}%, "
                f"{battery_pct:.1f}% available)"
            )
            return [Violation(s, i, "battery", msg)]
    return []


def _separation(
    plans: Mapping[int, MissionPlan], legs: Mapping[int, list[Leg]], rules: SafetyRules
) -> list[Violation]:
    out = []
    sysids = sorted(plans)
    for k, a in enumerate(sysids):
        for b in sysids[k + 1 :]:
            hit = closest_approach(
                legs[a],
                plans[a].home_m,
                legs[b],
                plans[b].home_m,
                rules.separation,
                rules.default_speed_mps,
            )
            if hit is None or hit.distance_m >= rules.min_separation_m:
                continue
            d, ia, ib, when = hit.distance_m, hit.item_a, hit.item_b, hit.time_s
            mode = "paths" if when is None else f"at t={when:.1f} s"
            out.append(
                Violation(
                    a,
                    ia,
                    "separation",
                    (
                        f"drone {a} item {ia}: {d:.1f} m from drone {b} item {ib} ({mode}), below "
                        f"min_separation_m {rules.min_separation_m:g} m"
                    ),
                )
            )
    return out
