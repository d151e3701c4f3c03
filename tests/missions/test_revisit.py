"""Revisit: most information gain per metre first; planners say when there is nothing."""

from __future__ import annotations

import numpy as np
import pytest

from droneswarm.geo import GeoOrigin
from droneswarm.missions import (
    MissionCommand,
    PlanningError,
    RevisitConfig,
    information_gain_m2,
    plan_revisit,
)
from droneswarm.world import DroneEstimate, LandmarkEstimate, WorldModel

ORIGIN = GeoOrigin(47.397742, 8.545594, 488.0)


def _drone(sysid: int, n: float, e: float, faulty: bool = False) -> DroneEstimate:
    return DroneEstimate(
        sysid=sysid,
        time_us=0,
        position_m=np.array([n, e, 0.0]),
        yaw_rad=0.0,
        world_from_local=np.eye(4),
        frame_known=True,
        battery_pct=90.0,
        mode="HOLD",
        armed=False,
        link_ok=True,
        faulty=faulty,
    )


def _lm(tag: int, n: float, e: float, sigma_m: float) -> LandmarkEstimate:
    return LandmarkEstimate(
        tag_id=tag,
        position_m=np.array([n, e, 0.0]),
        cov_m2=np.eye(3) * sigma_m**2,
        n_accepted=3,
        n_rejected=0,
        rule="information-sum",
    )


def _world(landmarks, drones) -> WorldModel:
    return WorldModel(
        version=7,
        time_us=0,
        origin=ORIGIN,
        landmarks={lm.tag_id: lm for lm in landmarks},
        drones={d.sysid: d for d in drones},
    )


def test_gain_matches_the_information_form_update() -> None:
    rng = np.random.default_rng(3)
    a = rng.normal(size=(3, 3))
    p = a @ a.T + 0.1 * np.eye(3)
    r = np.eye(3) * 0.5**2
    posterior = np.linalg.inv(np.linalg.inv(p) + np.linalg.inv(r))
    assert information_gain_m2(p, 0.5) == pytest.approx(np.trace(p) - np.trace(posterior))


def test_prefers_the_largest_covariance_at_equal_distance() -> None:
    world = _world([_lm(1, 50, 0, 0.3), _lm(2, -50, 0, 2.0), _lm(3, 0, 50, 0.8)], [_drone(1, 0, 0)])
    one = plan_revisit(world, RevisitConfig(max_landmarks_per_drone=1))
    assert one.assignment == {1: [2]}
    three = plan_revisit(world, RevisitConfig(max_landmarks_per_drone=3))
    assert three.assignment[1][0] == 2
    assert set(three.assignment[1]) == {1, 2, 3}


def test_gain_is_per_metre_flown() -> None:
    # Tag 1 is a little less uncertain but ten times closer: per metre it wins.
    world = _world([_lm(1, 10, 0, 1.0), _lm(2, 100, 0, 1.2)], [_drone(1, 0, 0)])
    res = plan_revisit(world, RevisitConfig(max_landmarks_per_drone=1))
    assert res.assignment == {1: [1]}


def test_drones_share_the_work_and_faulty_ones_stay_home() -> None:
    lms = [_lm(1, 0, -100, 1.0), _lm(2, 0, -110, 1.0), _lm(3, 0, 100, 1.0), _lm(4, 0, 110, 1.0)]
    drones = [_drone(1, 0, -90), _drone(2, 0, 90), _drone(3, 0, 0, faulty=True)]
    res = plan_revisit(_world(lms, drones), RevisitConfig(max_landmarks_per_drone=2, hold_s=4.0))
    assert res.assignment == {1: [1, 2], 2: [3, 4]}
    plan = res.plans[1]
    cmds = [it.command for it in plan.items]
    assert cmds == [
        MissionCommand.TAKEOFF,
        MissionCommand.CHANGE_SPEED,
        MissionCommand.LOITER_TIME,
        MissionCommand.LOITER_TIME,
        MissionCommand.RTL,
    ]
    assert plan.items[2].hold_s == 4.0
    assert np.allclose(plan.items[2].position_m, [0, -100, -15.0])


def test_no_landmarks_yet_is_a_clear_error() -> None:
    with pytest.raises(PlanningError, match="no landmarks yet"):
        plan_revisit(_world([], [_drone(1, 0, 0)]))


def test_no_usable_drones_is_a_clear_error() -> None:
    with pytest.raises(PlanningError, match="no usable drones"):
        plan_revisit(_world([_lm(1, 0, 0, 1.0)], [_drone(1, 0, 0, faulty=True)]))
