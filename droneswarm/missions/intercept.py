"""Intercept: assign drones to moving targets and fly to where each target will be.

Time to intercept a target from a drone's position p at speed v is the fixed point of
    t = |target.predict_m(now + t) - p| / v
(with the aim point lifted to the flying altitude), found by a few iterations from
t = 0; it converges whenever the drone is faster than the target. Drones and targets are
then paired to minimise the summed intercept time with
scipy.optimize.linear_sum_assignment (rectangular: spare drones or targets stay unpaired).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from droneswarm.missions.errors import PlanningError
from droneswarm.missions.fleet import usable_drones
from droneswarm.missions.model import MissionItem, MissionPlan, vector3
from droneswarm.missions.rtl import ENDINGS, Ending, ending_items
from droneswarm.world import DroneEstimate, TargetEstimate, WorldModel


@dataclass(frozen=True)
class InterceptConfig:
    speed_mps: float = 8.0
    alt_m: float = 20.0  # above each drone's home
    hold_s: float = 10.0  # loiter over the predicted point
    iterations: int = 5
    takeoff: bool = False  # drones are usually airborne when a target is chased
    end: Ending = "rtl"

    def __post_init__(self) -> None:
        if not self.speed_mps > 0 or not self.alt_m > 0 or self.iterations < 1:
            raise PlanningError("InterceptConfig needs speed_mps > 0, alt_m > 0, iterations >= 1")
        if self.end not in ENDINGS:
            raise PlanningError(f"InterceptConfig.end must be one of {ENDINGS}, got {self.end!r}")


@dataclass(frozen=True)
class InterceptResult:
    plans: dict[int, MissionPlan]
    assignment: dict[int, int]  # sysid -> target id
    time_s: dict[int, float]  # sysid -> predicted time to intercept
    aim_m: dict[int, np.ndarray]  # sysid -> (3,) NED point flown to
    cost_s: np.ndarray  # (D, T) intercept times, rows sysids ascending, cols target ids ascending


def predict_capped_m(target: TargetEstimate, time_us: int,
                     max_predict_s: float = math.inf) -> np.ndarray:
    """(3,) the constant-velocity prediction at time_us, held at max_predict_s past the
    newest sighting (and never before it)."""
    t_us = time_us if math.isinf(max_predict_s) else min(
        time_us, target.time_us + int(round(max_predict_s * 1e6)))
    return target.predict_m(max(t_us, target.time_us))


def time_to_intercept(
    start_m: np.ndarray,
    target: TargetEstimate,
    now_us: int,
    speed_mps: float,
    fly_z_m: float,
    iterations: int,
    max_predict_s: float = math.inf,
) -> tuple[float, np.ndarray]:
    """(seconds, (3,) aim point at fly_z_m) for a drone at start_m (3,) chasing target from
    now_us: the fixed point of t = |aim(now + t) - start| / speed, the target predicted
    at most max_predict_s past its newest sighting (the planner's one-shot aim and
    pursuit's re-aim both)."""
    t_s = 0.0
    aim = np.zeros(3)
    for _ in range(iterations + 1):
        p = predict_capped_m(target, now_us + int(round(t_s * 1e6)), max_predict_s)
        aim = np.array([p[0], p[1], fly_z_m])
        t_s = float(np.linalg.norm(aim - start_m)) / speed_mps
    return t_s, aim


def plan_intercept(
    world: WorldModel,
    config: InterceptConfig | None = None,
    *,
    drones: Mapping[int, DroneEstimate] | None = None,
    homes_m: Mapping[int, object] | None = None,
) -> InterceptResult:
    """drones default to `fleet.usable_drones`; homes_m default to the drones' positions."""
    cfg = config or InterceptConfig()
    if not world.targets:
        raise PlanningError(f"world model version {world.version} has no targets to intercept")
    fleet = dict(sorted((drones if drones is not None else usable_drones(world)).items()))
    if not fleet:
        raise PlanningError("no usable drones to intercept with (all faulty or without link)")
    homes = {
        s: vector3(homes_m[s] if homes_m and s in homes_m else d.position_m, f"homes_m[{s}]")
        for s, d in fleet.items()
    }
    sysids, tids = list(fleet), sorted(world.targets)
    cost = np.zeros((len(sysids), len(tids)))
    aims = np.zeros((len(sysids), len(tids), 3))
    for i, s in enumerate(sysids):
        for j, t in enumerate(tids):
            cost[i, j], aims[i, j] = time_to_intercept(
                np.asarray(fleet[s].position_m, dtype=float),
                world.targets[t],
                world.time_us,
                cfg.speed_mps,
                homes[s][2] - cfg.alt_m,
                cfg.iterations,
            )
    rows, cols = linear_sum_assignment(cost)
    result = InterceptResult({}, {}, {}, {}, cost)
    for i, j in zip(rows, cols, strict=True):
        s = sysids[i]
        items: list[MissionItem] = []
        if cfg.takeoff:
            h = homes[s]
            items.append(MissionItem.takeoff([h[0], h[1], h[2] - cfg.alt_m]))
        items += [
            MissionItem.change_speed(cfg.speed_mps),
            MissionItem.loiter(aims[i, j], cfg.hold_s),
        ]
        items += ending_items(cfg.end, homes[s])
        result.plans[s] = MissionPlan(
            sysid=s,
            items=tuple(items),
            origin=world.origin,
            home_m=homes[s],
            start_m=None if cfg.takeoff else fleet[s].position_m,
        )
        result.assignment[s] = tids[j]
        result.time_s[s] = float(cost[i, j])
        result.aim_m[s] = aims[i, j].copy()
    return result
