"""Revisit: send drones where the map is weakest, best information gain per metre first.

The gain of one more look at a landmark with covariance P (3x3, m^2) through an
observation of covariance R = obs_sigma_m^2 I is the drop in trace:
    gain = tr(P) - tr((P^-1 + R^-1)^-1) = tr(P (P + R)^-1 P)      [m^2]
(the second form needs no inverse of P). Drones pick landmarks greedily: at each step
the (drone, landmark) pair with the largest gain / metres from the drone's last point
wins, until every landmark is taken or every drone holds max_landmarks_per_drone.
Ties go to the lower (sysid, tag_id), so the same world gives the same plans.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from droneswarm.missions.errors import PlanningError
from droneswarm.missions.fleet import usable_drones
from droneswarm.missions.model import MissionItem, MissionPlan, vector3
from droneswarm.missions.rtl import ENDINGS, Ending, ending_items
from droneswarm.world import DroneEstimate, LandmarkEstimate, WorldModel


@dataclass(frozen=True)
class RevisitConfig:
    max_landmarks_per_drone: int = 3
    alt_m: float = 15.0  # above each drone's home
    hold_s: float = 5.0  # hover over each landmark to observe it
    speed_mps: float = 5.0
    obs_sigma_m: float = 0.5  # expected 1-sigma of one more observation, per axis
    min_sigma_m: float = 0.0  # landmarks already tighter than this are left alone
    min_leg_m: float = 1.0  # floor on the distance in gain / metre
    takeoff: bool = True
    end: Ending = "rtl"

    def __post_init__(self) -> None:
        if self.max_landmarks_per_drone < 1:
            raise PlanningError("RevisitConfig.max_landmarks_per_drone must be >= 1")
        for name in ("alt_m", "speed_mps", "obs_sigma_m", "min_leg_m"):
            if not getattr(self, name) > 0:
                raise PlanningError(f"RevisitConfig.{name} must be > 0, got {getattr(self, name)}")
        if self.end not in ENDINGS:
            raise PlanningError(f"RevisitConfig.end must be one of {ENDINGS}, got {self.end!r}")


@dataclass(frozen=True)
class RevisitResult:
    plans: dict[int, MissionPlan]
    assignment: dict[int, list[int]]  # sysid -> tag ids in flying order
    gain_m2: dict[int, float]  # tag id -> expected trace reduction of one more look


def information_gain_m2(cov_m2: np.ndarray, obs_sigma_m: float) -> float:
    """Expected tr(cov) reduction in m^2 from one observation with isotropic obs_sigma_m."""
    p = np.asarray(cov_m2, dtype=float)
    r = np.eye(3) * obs_sigma_m**2
    return float(np.trace(p @ np.linalg.solve(p + r, p)))


def plan_revisit(
    world: WorldModel,
    config: RevisitConfig | None = None,
    *,
    drones: Mapping[int, DroneEstimate] | None = None,
    homes_m: Mapping[int, object] | None = None,
) -> RevisitResult:
    """Plans from the drones' current positions. drones default to `fleet.usable_drones`;
    homes_m (sysid -> (3,) NED launch point) default to the drones' positions."""
    cfg = config or RevisitConfig()
    if not world.landmarks:
        raise PlanningError(
            f"world model version {world.version} has no landmarks yet: nothing to revisit "
            "(fly a survey first)"
        )
    fleet = dict(drones) if drones is not None else usable_drones(world)
    if not fleet:
        raise PlanningError("no usable drones to revisit with (all faulty or without link)")
    homes = {
        s: vector3(homes_m[s] if homes_m and s in homes_m else d.position_m, f"homes_m[{s}]")
        for s, d in sorted(fleet.items())
    }
    candidates: dict[int, LandmarkEstimate] = {
        t: lm for t, lm in sorted(world.landmarks.items()) if lm.sigma_m >= cfg.min_sigma_m
    }
    gains = {t: information_gain_m2(lm.cov_m2, cfg.obs_sigma_m) for t, lm in candidates.items()}
    tails = {s: np.array(d.position_m, dtype=float) for s, d in sorted(fleet.items())}
    order: dict[int, list[int]] = {s: [] for s in tails}
    while candidates:
        best: tuple[float, int, int] | None = None
        for s, tail in tails.items():
            if len(order[s]) >= cfg.max_landmarks_per_drone:
                continue
            for t, lm in candidates.items():
                aim = _aim(lm, homes[s], cfg)
                score = gains[t] / max(cfg.min_leg_m, float(np.linalg.norm(aim - tail)))
                if best is None or score > best[0]:
                    best = (score, s, t)
        if best is None:
            break
        _, s, t = best
        order[s].append(t)
        tails[s] = _aim(candidates.pop(t), homes[s], cfg)
    plans = {s: _plan(world, s, fleet[s], homes[s], order[s], cfg) for s in order if order[s]}
    return RevisitResult(plans, {s: v for s, v in order.items() if v}, gains)


def _aim(lm: LandmarkEstimate, home: np.ndarray, cfg: RevisitConfig) -> np.ndarray:
    return np.array([lm.position_m[0], lm.position_m[1], home[2] - cfg.alt_m])


def _plan(
    world: WorldModel,
    sysid: int,
    drone: DroneEstimate,
    home: np.ndarray,
    tags: list[int],
    cfg: RevisitConfig,
) -> MissionPlan:
    items: list[MissionItem] = []
    if cfg.takeoff:
        items.append(MissionItem.takeoff([home[0], home[1], home[2] - cfg.alt_m]))
    items.append(MissionItem.change_speed(cfg.speed_mps))
    items += [MissionItem.loiter(_aim(world.landmarks[t], home, cfg), cfg.hold_s) for t in tags]
    items += ending_items(cfg.end, home)
    start = None if cfg.takeoff else drone.position_m
    return MissionPlan(
        sysid=sysid, items=tuple(items), origin=world.origin, home_m=home, start_m=start
    )
