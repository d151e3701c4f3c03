"""Intercept: the assignment is optimal (vs brute force) and the aim is where the target
will be when the drone arrives."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from droneswarm.geo import GeoOrigin
from droneswarm.missions import InterceptConfig, MissionCommand, PlanningError, plan_intercept
from droneswarm.world import DroneEstimate, TargetEstimate, WorldModel

ORIGIN = GeoOrigin(47.397742, 8.545594, 488.0)
NOW_US = 50_000_000


def _drone(sysid: int, pos) -> DroneEstimate:
    return DroneEstimate(
        sysid=sysid,
        time_us=NOW_US,
        position_m=np.asarray(pos, dtype=float),
        yaw_rad=0.0,
        world_from_local=np.eye(4),
        frame_known=True,
        battery_pct=80.0,
        mode="AUTO",
        armed=True,
        link_ok=True,
    )


def _target(tid: int, pos, vel, time_us: int = NOW_US - 2_000_000) -> TargetEstimate:
    return TargetEstimate(
        target_id=tid,
        time_us=time_us,
        position_m=np.asarray(pos, float),
        velocity_mps=np.asarray(vel, float),
        cov=np.eye(6),
        n_accepted=5,
    )


def _random_world(rng: np.random.Generator, n_drones: int, n_targets: int) -> WorldModel:
    drones = {s: _drone(s, [*rng.uniform(-200, 200, 2), -20.0]) for s in range(1, n_drones + 1)}
    targets = {
        t: _target(t, [*rng.uniform(-200, 200, 2), 0.0], [*rng.uniform(-3, 3, 2), 0.0])
        for t in range(10, 10 + n_targets)
    }
    return WorldModel(version=1, time_us=NOW_US, origin=ORIGIN, targets=targets, drones=drones)


@pytest.mark.parametrize(("n_drones", "n_targets"), [(3, 3), (4, 2), (2, 4), (5, 5)])
def test_assignment_is_optimal_vs_brute_force(n_drones, n_targets) -> None:
    rng = np.random.default_rng(100 * n_drones + n_targets)
    for _ in range(5):
        world = _random_world(rng, n_drones, n_targets)
        res = plan_intercept(world, InterceptConfig(speed_mps=10.0, alt_m=20.0))
        cost = res.cost_s
        k = min(n_drones, n_targets)
        if n_drones >= n_targets:
            best = min(
                sum(cost[d, t] for t, d in enumerate(p))
                for p in itertools.permutations(range(n_drones), k)
            )
        else:
            best = min(
                sum(cost[d, t] for d, t in enumerate(p))
                for p in itertools.permutations(range(n_targets), k)
            )
        assert sum(res.time_s.values()) == pytest.approx(best, rel=1e-12)
        assert len(res.assignment) == k
        assert len(set(res.assignment.values())) == k


def test_aim_is_the_predicted_position_at_arrival() -> None:
    target = _target(5, [300.0, 0.0, 0.0], [0.0, 4.0, 0.0])
    world = WorldModel(
        version=1,
        time_us=NOW_US,
        origin=ORIGIN,
        targets={5: target},
        drones={1: _drone(1, [0.0, 0.0, -20.0])},
    )
    res = plan_intercept(world, InterceptConfig(speed_mps=10.0, alt_m=20.0, iterations=8))
    t = res.time_s[1]
    aim = res.aim_m[1]
    at_arrival = target.predict_m(NOW_US + int(t * 1e6))
    assert np.allclose(aim[:2], at_arrival[:2], atol=0.05)  # converged fixed point
    assert np.linalg.norm(aim - [0, 0, -20.0]) / 10.0 == pytest.approx(t, rel=1e-3)
    assert aim[1] > 4.0 * 30  # the target moved east for the 2 s of age plus ~30 s of flight
    plan = res.plans[1]
    assert [it.command for it in plan.items] == [
        MissionCommand.CHANGE_SPEED,
        MissionCommand.LOITER_TIME,
        MissionCommand.RTL,
    ]
    assert np.allclose(plan.start_m, [0, 0, -20.0])


def test_no_targets_is_a_clear_error() -> None:
    world = WorldModel(version=3, time_us=0, origin=ORIGIN, drones={1: _drone(1, [0, 0, 0])})
    with pytest.raises(PlanningError, match="no targets"):
        plan_intercept(world)
