"""Survey: the regions cover the polygon under the camera footprint, balanced by area,
assigned to drones with least transit."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from droneswarm.geo import GeoOrigin
from droneswarm.missions import (
    LostRegions,
    MissionCommand,
    PlanningError,
    SafetyRules,
    SurveyConfig,
    plan_survey,
    replan_lost_region,
    validate_plans,
)
from droneswarm.missions.geometry import contains, polygon_area

ORIGIN = GeoOrigin(47.397742, 8.545594, 488.0)
POLYGON = np.array([[0.0, 0.0], [180.0, -20.0], [260.0, 90.0], [200.0, 210.0], [20.0, 170.0]])
HOMES = {1: [-10.0, -10.0, 0.0], 2: [-10.0, 0.0, 0.0], 3: [-10.0, 10.0, 0.0], 7: [0, 20, 0]}


def _sweeps(plan) -> np.ndarray:
    """(L, 2, 2) sweep lines flown: the survey waypoints in pairs."""
    wps = [it.position_m for it in plan.items if it.command is MissionCommand.WAYPOINT]
    pts = np.array(wps)[:, :2]
    return pts.reshape(-1, 2, 2)


def _covered(points: np.ndarray, lines: np.ndarray, across_m: float, along_m: float) -> np.ndarray:
    hit = np.zeros(len(points), dtype=bool)
    for a, b in lines:
        d = b - a
        length = float(np.linalg.norm(d))
        u_hat = d / length
        rel = points - a
        u = rel @ u_hat
        v = rel @ np.array([-u_hat[1], u_hat[0]])
        hit |= (np.abs(v) <= across_m / 2) & (u >= -along_m / 2) & (u <= length + along_m / 2)
    return hit


@pytest.mark.parametrize("n_drones", [1, 3, 4])
def test_regions_cover_the_polygon_and_balance_area(n_drones) -> None:
    homes = dict(list(HOMES.items())[:n_drones])
    cfg = SurveyConfig(alt_m=25.0, overlap=0.25)
    result = plan_survey(POLYGON, homes, ORIGIN, cfg)
    assert sorted(result.plans) == sorted(homes)
    # A fine grid inside the polygon, checked against the footprints actually flown.
    n, e = np.meshgrid(np.arange(-30, 270, 1.0), np.arange(-30, 220, 1.0))
    grid = np.column_stack([n.ravel(), e.ravel()])
    grid = grid[contains(POLYGON, grid)]
    across, along = cfg.camera.footprint_m(cfg.alt_m)
    lines = np.concatenate([_sweeps(p) for p in result.plans.values()])
    coverage = _covered(grid, lines, across, along).mean()
    assert coverage >= 0.99, f"coverage {coverage:.4f}"
    # Lines never further apart than the configured spacing.
    assert result.line_spacing_m == pytest.approx(across * 0.75)
    areas = [abs(polygon_area(r)) for r in result.regions_m.values()]
    assert sum(areas) == pytest.approx(abs(polygon_area(POLYGON)), rel=1e-6)
    assert max(areas) - min(areas) <= 0.01 * np.mean(areas)


def test_each_plan_takes_off_and_returns_per_config() -> None:
    for end, last in (("rtl", MissionCommand.RTL), ("land", MissionCommand.LAND)):
        result = plan_survey(POLYGON, HOMES, ORIGIN, SurveyConfig(alt_m=30.0, end=end))
        for sysid, plan in result.plans.items():
            assert plan.items[0].command is MissionCommand.TAKEOFF
            assert plan.items[1].command is MissionCommand.CHANGE_SPEED
            assert plan.items[-1].command is last
            wps = plan.waypoints_m()
            assert np.allclose(wps[:-1, 2] if end == "land" else wps[:, 2], -30.0)
            assert np.allclose(plan.home_m, HOMES[sysid])


def _orientations(lines: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    out = []
    for order in (lines, lines[::-1]):
        for flip in (False, True):
            first = order[0] if not flip else order[0][::-1]
            k = len(order) - 1
            last_forward = (k % 2 == 0) != flip
            last = order[-1][1] if last_forward else order[-1][0]
            out.append((first[0], last))
    return out


def test_assignment_minimises_transit_vs_brute_force() -> None:
    homes = {1: [300.0, 100.0, 0.0], 2: [-50.0, 0.0, 0.0], 3: [100.0, 260.0, 0.0]}
    result = plan_survey(POLYGON, homes, ORIGIN, SurveyConfig(alt_m=30.0))
    regions = list(result.lines_m.values())

    def transit(sysid: int, lines: np.ndarray) -> float:
        h = np.asarray(homes[sysid][:2])
        return min(np.linalg.norm(a - h) + np.linalg.norm(b - h) for a, b in _orientations(lines))

    best = min(
        sum(transit(s, regions[j]) for s, j in zip(homes, perm, strict=True))
        for perm in itertools.permutations(range(len(regions)))
    )
    ours = 0.0
    for s, plan in result.plans.items():
        wps = _sweeps(plan).reshape(-1, 2)
        h = np.asarray(homes[s][:2])
        ours += float(np.linalg.norm(wps[0] - h) + np.linalg.norm(wps[-1] - h))
    assert ours == pytest.approx(best, rel=1e-9)


def test_layered_altitudes_keep_close_launch_pads_separated() -> None:
    rules = SafetyRules(min_separation_m=5.0)
    flat = plan_survey(POLYGON, HOMES, ORIGIN, SurveyConfig(alt_m=30.0))
    assert not validate_plans(flat.plans, rules).ok
    layered = plan_survey(POLYGON, HOMES, ORIGIN, SurveyConfig(alt_m=30.0, alt_step_m=6.0))
    report = validate_plans(layered.plans, rules)
    assert report.ok, report.messages()
    alts = sorted(-p.waypoints_m()[1, 2] for p in layered.plans.values())
    assert alts == pytest.approx([30.0, 36.0, 42.0, 48.0])


def test_bad_input_is_named() -> None:
    with pytest.raises(PlanningError, match="convex"):
        plan_survey([[0, 0], [100, 0], [10, 10], [0, 100]], HOMES, ORIGIN)
    with pytest.raises(PlanningError, match="N>=3, 2"):
        plan_survey([[0, 0], [100, 0]], HOMES, ORIGIN)
    with pytest.raises(PlanningError, match="no drones"):
        plan_survey(POLYGON, {}, ORIGIN)
    with pytest.raises(PlanningError, match="overlap"):
        SurveyConfig(overlap=1.0)


def test_sweep_angle_sets_line_direction() -> None:
    square = [[0, 0], [100, 0], [100, 100], [0, 100]]
    res = plan_survey(square, {1: [0, 0, 0]}, ORIGIN, SurveyConfig(sweep_angle_deg=90.0))
    d = np.diff(_sweeps(res.plans[1]), axis=1)[:, 0]
    assert np.allclose(d[:, 0], 0.0, atol=1e-9)  # lines run east-west
    assert math.isclose(abs(d[0, 1]), 100.0)


def test_lost_drone_region_is_shared_by_the_rest_from_where_they_are() -> None:
    cfg = SurveyConfig(alt_m=25.0)
    first = plan_survey(POLYGON, HOMES, ORIGIN, cfg)
    starts = {1: [100.0, 50.0, -25.0], 2: [120.0, 80.0, -25.0], 3: [50.0, 150.0, -25.0]}
    again = replan_lost_region(first, 7, HOMES, ORIGIN, cfg, starts_m=starts)
    assert sorted(again.plans) == [1, 2, 3]
    lost_area = abs(polygon_area(first.regions_m[7]))
    assert sum(abs(polygon_area(r)) for r in again.regions_m.values()) == pytest.approx(lost_area)
    for s, plan in again.plans.items():
        assert plan.items[0].command is MissionCommand.CHANGE_SPEED  # airborne: no take-off
        assert np.allclose(plan.start_m, starts[s])
        assert np.allclose(plan.path_m()[0], starts[s])
    with pytest.raises(PlanningError, match="no drones left"):
        replan_lost_region(first, 7, {7: HOMES[7]}, ORIGIN, cfg)
    with pytest.raises(PlanningError, match="drone 9 had no survey region"):
        replan_lost_region(first, 9, HOMES, ORIGIN, cfg)


def test_two_drones_lost_in_the_survey_both_regions_are_handed_back() -> None:
    """The fly job used to re-plan the second lost drone from the first re-plan, whose
    regions are the first lost drone's shares: 'drone 7 had no survey region'."""
    cfg = SurveyConfig(alt_m=25.0)
    first = plan_survey(POLYGON, HOMES, ORIGIN, cfg)
    owed = LostRegions(first)
    todo = owed.take({7, 3})
    assert [s for s, _r in todo] == [3, 7]
    for (s, region) in todo:
        assert np.array_equal(region, first.regions_m[s])
    rest = {s: h for s, h in HOMES.items() if s not in (3, 7)}
    areas = 0.0
    for _s, region in todo:
        again = plan_survey(region, rest, ORIGIN, cfg)
        owed.assign(again)
        areas += sum(abs(polygon_area(r)) for r in again.regions_m.values())
    assert areas == pytest.approx(abs(polygon_area(first.regions_m[3]))
                                  + abs(polygon_area(first.regions_m[7])))
    assert owed.take({7, 3}) == []  # handed back once


def test_a_drone_lost_in_a_re_plan_hands_back_its_share_too() -> None:
    cfg = SurveyConfig(alt_m=25.0)
    first = plan_survey(POLYGON, HOMES, ORIGIN, cfg)
    owed = LostRegions(first)
    (lost, region), = owed.take({7})
    again = plan_survey(region, {1: HOMES[1], 2: HOMES[2], 3: HOMES[3]}, ORIGIN, cfg)
    owed.assign(again)
    todo = owed.take({7, 2})  # drone 2 drops out while flying its share of 7's region
    assert [s for s, _r in todo] == [2, 2]
    assert np.array_equal(todo[0][1], first.regions_m[2])
    assert np.array_equal(todo[1][1], again.regions_m[2])
    assert owed.owed(9) == []
