"""Pursuit: the aim (intercept point far away, lead_s ahead close by, never predicted past
max_predict_s), when it is re-sent, when arrival is declared; and, in closed loop against
the default scenario's target (a square loop it turns at each corner), that re-aiming
arrives over the true target where a one-shot aim misses it."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from droneswarm.geo import GeoOrigin
from droneswarm.missions import MissionItem, MissionPlan, PlanningError, SafetyRules, check_plans
from droneswarm.missions.pursuit import (
    Pursuit,
    PursuitConfig,
    aim_at,
    inside_fence_m,
    predict_capped_m,
    search_geometry,
    spiral_m,
)
from droneswarm.world import DroneEstimate, TargetEstimate, WorldModel
from sitl.scenario import load_scenario, scenario_path
from sitl.world import TargetMotion

ORIGIN = GeoOrigin(47.397742, 8.545594, 488.0)
FLY_Z = -20.0


def _target(pos, vel, time_us: int, tid: int = 1) -> TargetEstimate:
    return TargetEstimate(target_id=tid, time_us=time_us, position_m=np.asarray(pos, float),
                          velocity_mps=np.asarray(vel, float), cov=np.eye(6), n_accepted=5)


def _world(target: TargetEstimate | None, drone_m, now_us: int, sysid: int = 3) -> WorldModel:
    drone = DroneEstimate(sysid=sysid, time_us=now_us, position_m=np.asarray(drone_m, float),
                          yaw_rad=0.0, world_from_local=np.eye(4), frame_known=True,
                          battery_pct=80.0, mode="GUIDED", armed=True, link_ok=True)
    return WorldModel(version=1, time_us=now_us, origin=ORIGIN,
                      targets={} if target is None else {target.target_id: target},
                      drones={sysid: drone})


def test_far_away_the_aim_is_where_the_target_will_be_on_arrival() -> None:
    cfg = PursuitConfig(speed_mps=8.0, max_predict_s=60.0)
    tg = _target([50.0, 0.0, 0.0], [0.0, 1.5, 0.0], time_us=10_000_000)
    aim = aim_at(tg, np.array([0.0, 0.0, FLY_Z]), 10_000_000, FLY_Z, cfg)
    assert aim.time_to_go_s > cfg.lead_s
    flown_s = float(np.linalg.norm(aim.aim_m[:2])) / cfg.speed_mps
    there = tg.predict_m(10_000_000 + int(flown_s * 1e6))
    assert np.linalg.norm(there[:2] - aim.aim_m[:2]) < 0.05  # fixed point reached
    assert aim.aim_m[2] == FLY_Z and aim.distance_m == pytest.approx(50.0)


def test_close_by_the_aim_leads_the_target_by_lead_s() -> None:
    cfg = PursuitConfig(lead_s=1.5)
    tg = _target([10.0, 10.0, 0.0], [1.5, 0.0, 0.0], time_us=5_000_000)
    aim = aim_at(tg, np.array([10.0, 10.0, FLY_Z]), 5_000_000, FLY_Z, cfg)
    np.testing.assert_allclose(aim.aim_m[:2], [10.0 + 1.5 * 1.5, 10.0], atol=1e-9)
    assert aim.predict_s == pytest.approx(1.5)


def test_a_stale_track_is_never_predicted_past_max_predict_s() -> None:
    cfg = PursuitConfig(max_predict_s=4.0)
    tg = _target([0.0, 0.0, 0.0], [2.0, 0.0, 0.0], time_us=0)
    aim = aim_at(tg, np.array([100.0, 0.0, FLY_Z]), 30_000_000, FLY_Z, cfg)  # 30 s old
    np.testing.assert_allclose(aim.aim_m[:2], [8.0, 0.0])
    np.testing.assert_allclose(aim.target_now_m[:2], [8.0, 0.0])
    assert aim.predict_s == 4.0 and aim.track_age_s == 30.0


@settings(derandomize=True, max_examples=200, deadline=None)
@given(pos=st.tuples(*[st.floats(-200, 200)] * 2), vel=st.tuples(*[st.floats(-3, 3)] * 2),
       drone=st.tuples(*[st.floats(-200, 200)] * 2), age_s=st.floats(-2, 60),
       horizon_s=st.floats(0, 10), lead_s=st.floats(0, 5))
def test_aim_properties(pos, vel, drone, age_s, horizon_s, lead_s) -> None:  # type: ignore[no-untyped-def]
    """The aim is at the flying altitude, on the track's line, never more than
    max_predict_s past the sighting; the distance is the horizontal one to target_now."""
    cfg = PursuitConfig(lead_s=lead_s, max_predict_s=horizon_s)
    now_us = 100_000_000
    tg = _target([*pos, 0.0], [*vel, 0.0], time_us=now_us - int(age_s * 1e6))
    p = np.array([*drone, FLY_Z])
    aim = aim_at(tg, p, now_us, FLY_Z, cfg)
    assert aim.aim_m[2] == FLY_Z
    assert 0.0 <= aim.predict_s <= horizon_s + 1e-9
    off = aim.aim_m[:2] - np.asarray(pos)
    np.testing.assert_allclose(off, np.asarray(vel) * aim.predict_s, atol=1e-6)
    assert aim.distance_m == pytest.approx(float(np.linalg.norm(aim.target_now_m[:2] - p[:2])))
    assert np.all(np.isfinite(predict_capped_m(tg, now_us, horizon_s)))


def test_resend_only_when_the_aim_moved_or_time_went_by() -> None:
    cfg = PursuitConfig(resend_m=0.5, resend_s=2.0, lead_s=0.0)
    pur = Pursuit(3, 1, FLY_Z, cfg)
    tg = _target([20.0, 20.0, 0.0], [0.0, 0.0, 0.0], time_us=1_000_000)
    first = pur.step(_world(tg, [0.0, 0.0, FLY_Z], 1_000_000), 1_000_000)
    assert first is not None and first.send
    pur.mark_sent(first, 1_000_000)
    same = pur.step(_world(tg, [1.0, 1.0, FLY_Z], 1_500_000), 1_500_000)
    assert same is not None and not same.send  # the aim did not move
    moved = _target([20.4, 20.4, 0.0], [0.0, 0.0, 0.0], time_us=1_500_000)  # 0.57 m
    step = pur.step(_world(moved, [1.0, 1.0, FLY_Z], 1_600_000), 1_600_000)
    assert step is not None and step.send
    late = pur.step(_world(tg, [1.0, 1.0, FLY_Z], 3_000_000), 3_000_000)  # 2 s after
    assert late is not None and late.send
    assert pur.n_sent == 1


def test_arrival_needs_a_fresh_track_and_the_estimate_within_arrive_m() -> None:
    cfg = PursuitConfig(arrive_m=1.5, fresh_s=3.0)
    now = 20_000_000
    here = _target([10.0, 10.0, 0.0], [0.0, 0.0, 0.0], time_us=now - 1_000_000)
    near = Pursuit(3, 1, FLY_Z, cfg).step(_world(here, [11.0, 10.5, FLY_Z], now), now)
    assert near is not None and near.arrived and not near.holding
    far = Pursuit(3, 1, FLY_Z, cfg).step(_world(here, [12.0, 10.0, FLY_Z], now), now)
    assert far is not None and not far.arrived
    stale = _target([10.0, 10.0, 0.0], [0.0, 0.0, 0.0], time_us=now - 3_500_000)
    old = Pursuit(3, 1, FLY_Z, cfg).step(_world(stale, [10.0, 10.0, FLY_Z], now), now)
    assert old is not None and not old.arrived  # right over it, but the track is old
    fresher = Pursuit(3, 1, FLY_Z, cfg).step(_world(here, [40.0, 40.0, FLY_Z], now), now,
                                             np.array([10.2, 10, FLY_Z]))
    assert fresher is not None and fresher.arrived  # the given position wins


def test_nothing_to_act_on_without_the_target_or_the_drone() -> None:
    pur = Pursuit(3, 1, FLY_Z)
    assert pur.step(_world(None, [0.0, 0.0, FLY_Z], 0), 0) is None
    other = _target([1.0, 1.0, 0.0], [0.0, 0.0, 0.0], 0, tid=2)
    assert pur.step(_world(other, [0.0, 0.0, FLY_Z], 0), 0) is None
    assert Pursuit(9, 1, FLY_Z).step(_world(other, [0, 0, FLY_Z], 0), 0) is None


@pytest.mark.parametrize("bad", [{"speed_mps": 0.0}, {"lead_s": -1.0}, {"arrive_m": 0.0},
                                 {"iterations": 0}, {"resend_s": float("nan")}])
def test_bad_config_is_refused_by_name(bad) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(PlanningError, match=next(iter(bad))):
        PursuitConfig(**bad)


def test_a_drone_position_that_is_not_finite_is_refused() -> None:
    tg = _target([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], 0)
    with pytest.raises(PlanningError, match="finite"):
        aim_at(tg, np.array([np.nan, 0.0, 0.0]), 0, FLY_Z, PursuitConfig())


# ---- closed loop against the sitl target's motion ----------------------------------------
KP_1PS = 1.0  # the sitl position controller: speed per metre of error near the goal
DT_S = 0.1


def _chase(start_m: np.ndarray, t0_s: float, reaim: bool, seed: int,
           latency_s: float = 1.0, budget_s: float = 90.0) -> tuple[float | None, float]:
    """Fly a point-mass drone (sitl's speed law: min(v_max, KP * distance)) after the default
    scenario's target, tracked from sightings every 0.5 s (0.3 m noise, velocity from the
    last 1 s of sightings) that reach the planner latency_s late. Returns (true horizontal
    distance when arrival was declared, or None; closest true distance)."""
    rng = np.random.default_rng(seed)
    motion = TargetMotion(load_scenario(scenario_path("default")).targets[0])
    cfg = PursuitConfig()
    pur = Pursuit(3, 1, FLY_Z, cfg)
    drone = start_m.astype(float).copy()
    goal: np.ndarray | None = None
    sightings: list[tuple[float, np.ndarray]] = []
    closest = float("inf")
    for k in range(1, int(budget_s / DT_S)):
        t = t0_s + k * DT_S
        tick = k % 5 == 0  # every 0.5 s: a sighting, and a world version
        if tick:
            sightings.append((t, motion.position_m(t) + rng.normal(0.0, 0.3, 3)))
        seen = [(ts, p) for ts, p in sightings if ts <= t - latency_s + 1e-9]
        if len(seen) >= 3 and tick:
            ts, p = seen[-1]
            ts0, p0 = next((s, q) for s, q in seen if s >= ts - 1.0 - 1e-9)
            vel = (p - p0) / (ts - ts0) if ts > ts0 else np.zeros(3)
            world = _world(_target(p, vel, int(round(ts * 1e6))), drone, int(round(t * 1e6)))
            step = pur.step(world, int(round(t * 1e6)))
            assert step is not None
            if step.send and (reaim or goal is None):
                goal = step.aim.aim_m
                pur.mark_sent(step, int(round(t * 1e6)))
            if reaim and step.arrived:
                return float(np.linalg.norm(drone[:2] - motion.position_m(t)[:2])), closest
        if goal is not None:
            err = goal - drone
            d = float(np.linalg.norm(err))
            if d > 1e-9:
                drone += err / d * min(cfg.speed_mps, KP_1PS * d) * DT_S
            if not reaim and d < 0.5:  # one shot: arrival is reaching the aim point
                return float(np.linalg.norm(drone[:2] - motion.position_m(t)[:2])), closest
        closest = min(closest, float(np.linalg.norm(drone[:2] - motion.position_m(t)[:2])))
    return None, closest


@pytest.mark.parametrize("seed", range(6))
def test_reaiming_arrives_over_the_turning_target_where_one_shot_misses(seed: int) -> None:
    rng = np.random.default_rng(1000 + seed)
    start = np.array([*rng.uniform(-10.0, 110.0, 2), FLY_Z])
    t0_s = float(rng.uniform(0.0, 100.0))
    miss, _ = _chase(start, t0_s, reaim=True, seed=seed)
    assert miss is not None and miss < 3.0, (start, t0_s, miss)
    one_shot, _ = _chase(start, t0_s, reaim=False, seed=seed)
    assert one_shot is not None and one_shot > miss


FENCE = np.array([[-30.0, -30.0], [60.0, -30.0], [60.0, 60.0], [-30.0, 60.0]])


def _inside(p: np.ndarray, poly: np.ndarray) -> bool:
    a, b = poly, np.roll(poly, -1, axis=0)
    cross = (b - a)[:, 0] * (p[1] - a[:, 1]) - (b - a)[:, 1] * (p[0] - a[:, 0])
    return bool(np.all(cross >= -1e-9) or np.all(cross <= 1e-9))


def test_an_aim_inside_the_fence_is_kept_and_one_outside_is_brought_to_its_edge() -> None:
    inside = np.array([10.0, 20.0, FLY_Z])
    np.testing.assert_array_equal(inside_fence_m(inside, FENCE), inside)
    out = inside_fence_m(np.array([80.0, 20.0, FLY_Z]), FENCE, margin_m=1.0)
    assert out[1] == pytest.approx(20.0) and out[2] == FLY_Z
    assert 59.0 <= out[0] <= 60.0 - 0.5  # on the edge pulled in (vertices by 1 m, edges 0.71)
    with pytest.raises(PlanningError, match="fence"):
        inside_fence_m(inside, FENCE[:2])


@settings(derandomize=True, max_examples=200, deadline=None)
@given(n=st.floats(-300, 300), e=st.floats(-300, 300))
def test_the_fenced_aim_passes_the_geofence_rule(n: float, e: float) -> None:
    aim = inside_fence_m(np.array([n, e, FLY_Z]), FENCE, margin_m=1.0)
    assert _inside(aim, FENCE) and aim[2] == FLY_Z
    plan = MissionPlan(sysid=1, items=(MissionItem.waypoint(aim),), origin=ORIGIN,
                       home_m=np.array([0.0, 0.0, 0.0]), start_m=np.array([0.0, 0.0, FLY_Z]))
    check_plans({1: plan}, SafetyRules(geofence_ned_m=FENCE))  # raises if outside


def test_the_search_spiral_grows_ring_by_ring_then_winds_back_in_without_a_jump() -> None:
    c = np.array([10.0, -5.0])
    np.testing.assert_allclose(spiral_m(c, 0.0, 15.0, 40.0), c)
    pts = np.array([spiral_m(c, s, 15.0, 40.0) for s in np.arange(0.0, 800.0, 0.5)])
    r = np.linalg.norm(pts - c, axis=1)
    assert r.max() <= 40.0 + 1e-9
    steps = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    assert np.all(steps <= 1.6) and np.median(steps) == pytest.approx(0.5, rel=0.02)  # no jump
    out_end = int(np.argmax(r))  # out to 40 m, then back along the same spiral
    assert r[out_end] == pytest.approx(40.0, abs=0.1)
    assert np.all(np.diff(r[: out_end + 1]) >= -1e-9)
    turn = 2 * out_end  # as long back in as out
    assert r[turn] < 1.0 and np.all(np.diff(r[out_end: turn + 1]) <= 1e-9)  # shrinking
    np.testing.assert_allclose(pts[out_end + 10], pts[out_end - 10], atol=1.0)  # retraced


SITL_CAMERA = (70.0, 640, 480, 60.0)  # hfov_deg, width_px, height_px, range_m


def test_the_search_geometry_of_the_sitl_camera() -> None:
    geo = search_geometry(*SITL_CAMERA, speed_mps=8.0, target_speed_mps=1.5)
    tan_w = np.tan(np.radians(35.0))
    tan_h = tan_w * 480 / 640
    corner_m = geo.alt_m * np.sqrt(1 + tan_w ** 2 + tan_h ** 2)
    assert corner_m == pytest.approx(0.95 * 60.0)  # the image corners are within range
    assert geo.alt_m == pytest.approx(42.9, abs=0.1)
    assert geo.half_height_m == pytest.approx(geo.alt_m * tan_h)
    assert geo.spacing_m == pytest.approx(0.8 * 2 * geo.half_height_m)  # the short side
    assert geo.outrun_radius_m == pytest.approx(geo.spacing_m * 8.0 / (2 * np.pi * 1.5))
    at_chase = search_geometry(*SITL_CAMERA, speed_mps=8.0, target_speed_mps=1.5,
                               max_alt_m=20.0)
    assert at_chase.alt_m == 20.0 and at_chase.half_height_m == pytest.approx(10.5, abs=0.01)
    assert geo.spacing_m > 2 * at_chase.spacing_m  # climbing more than doubles the rings
    with pytest.raises(PlanningError, match="search_geometry"):
        search_geometry(0.0, 640, 480, 60.0, speed_mps=8.0, target_speed_mps=1.5)


@settings(derandomize=True, max_examples=200, deadline=None)
@given(hfov=st.floats(10.0, 160.0), w=st.integers(16, 4000), h=st.integers(16, 4000),
       rng_m=st.floats(1.0, 500.0), lo=st.floats(0.5, 200.0), span=st.floats(0.0, 200.0))
def test_search_geometry_properties(hfov: float, w: int, h: int, rng_m: float, lo: float,
                                    span: float) -> None:
    geo = search_geometry(hfov, w, h, rng_m, speed_mps=8.0, target_speed_mps=1.0,
                          min_alt_m=lo, max_alt_m=lo + span)
    assert lo - 1e-9 <= geo.alt_m <= lo + span + 1e-9
    short = 2 * min(geo.half_width_m, geo.half_height_m)
    assert 0 < geo.spacing_m <= short + 1e-9  # no gap between the rings' footprints
    corner_m = np.sqrt(geo.alt_m ** 2 + geo.half_width_m ** 2 + geo.half_height_m ** 2)
    if geo.alt_m < lo + 1e-9 or geo.alt_m > lo + span - 1e-9:
        return  # clipped: the limits, not the range, decide
    assert corner_m <= rng_m + 1e-6


def test_a_stale_track_at_its_point_turns_into_a_search_and_a_fresh_one_back() -> None:
    cfg = PursuitConfig(fresh_s=3.0, arrive_m=1.5)
    pur = Pursuit(3, 1, FLY_Z, cfg)
    now = 60_000_000
    stale = _target([30.0, 30.0, 0.0], [0.0, 0.0, 0.0], time_us=now - 20_000_000)
    far = pur.step(_world(stale, [0.0, 0.0, FLY_Z], now), now)
    assert far is not None and not far.searching  # not there yet: fly to it first
    near = pur.step(_world(stale, [30.0, 35.5, FLY_Z], now), now)
    assert near is not None and not near.searching  # 5.5 m: not yet (search_start_m 5)
    there = pur.step(_world(stale, [30.0, 34.0, FLY_Z], now), now)  # 4 m off its point
    assert there is not None and there.searching and not there.arrived
    later = pur.step(_world(stale, [30.0, 30.5, FLY_Z], now + 5_000_000), now + 5_000_000)
    assert later is not None and later.searching
    assert np.linalg.norm(later.aim.aim_m[:2] - [30.0, 30.0]) > 5.0  # out along the spiral
    seen = _target([50.0, 30.0, 0.0], [1.0, 0.0, 0.0], time_us=now + 5_500_000)
    back = pur.step(_world(seen, [45.0, 30.0, FLY_Z], now + 6_000_000), now + 6_000_000)
    assert back is not None and not back.searching and back.aim.aim_m[0] > 50.0


def _search(seed: int, climb: bool) -> float | None:
    """The last sighting is 60-700 s old; the drone sees the target only inside its camera's
    footprint at its altitude (the short side of the sitl camera's image, as a disc: the
    yaw is not modelled) and must find it on its loop from where the old track points,
    within the intercept's 120 s budget. The time it arrived (s), or None."""
    rng = np.random.default_rng(2000 + seed)
    motion = TargetMotion(load_scenario(scenario_path("default")).targets[0])
    geo = search_geometry(*SITL_CAMERA, speed_mps=8.0, target_speed_mps=2.0,
                          max_alt_m=120.0 if climb else -FLY_Z, min_alt_m=-FLY_Z)
    cfg = PursuitConfig(search_spacing_m=geo.spacing_m if climb else 15.0,
                        search_radius_m=60.0 if climb else 40.0)
    pur = Pursuit(3, 1, FLY_Z, cfg, search_z_m=-geo.alt_m)
    tan_h = np.tan(np.radians(35.0)) * 480 / 640
    t0 = float(rng.uniform(700.0, 800.0))
    seen_s = t0 - float(rng.uniform(60.0, 700.0))
    last = (seen_s, motion.position_m(seen_s), motion.velocity_mps(seen_s))
    drone = np.array([*rng.uniform(0.0, 100.0, 2), FLY_Z])
    goal: np.ndarray | None = None
    for k in range(int(120.0 / DT_S)):
        t = t0 + k * DT_S
        footprint_m = -drone[2] * tan_h
        if np.linalg.norm(drone[:2] - motion.position_m(t)[:2]) < footprint_m and k % 5 == 0:
            last = (t, motion.position_m(t) + rng.normal(0.0, 0.3, 3), motion.velocity_mps(t))
        if k % 2 == 0:
            ts, p, v = last
            world = _world(_target(p, v, int(round(ts * 1e6))), drone, int(round(t * 1e6)))
            step = pur.step(world, int(round(t * 1e6)))
            assert step is not None
            if step.arrived:
                assert np.linalg.norm(drone[:2] - motion.position_m(t)[:2]) < 3.0
                return k * DT_S
            if step.send:
                goal = step.aim.aim_m
                pur.mark_sent(step, int(round(t * 1e6)))
        if goal is not None:
            err = goal - drone
            d = float(np.linalg.norm(err))
            if d > 1e-9:
                drone += err / d * min(cfg.speed_mps, KP_1PS * d) * DT_S
    return None


@pytest.mark.parametrize("seed", range(8))
def test_the_search_finds_a_target_the_stale_track_lost(seed: int) -> None:
    took_s = _search(seed, climb=True)
    assert took_s is not None, f"not found in 120 s (seed {seed})"


def test_climbing_to_the_search_altitude_finds_sooner_and_more_often_than_at_20_m() -> None:
    high = [_search(s, climb=True) for s in range(16)]
    low = [_search(s, climb=False) for s in range(16)]  # the old pattern: 20 m, rings 15 m
    assert all(t is not None for t in high) and None in low, (high, low)
    high_s = np.median([t for t in high if t is not None])
    low_s = np.median([120.0 if t is None else t for t in low])
    assert high_s < 0.75 * low_s, (high, low)


def test_after_arrival_it_follows_the_target_led_by_its_velocity_and_never_searches() -> None:
    cfg = PursuitConfig(hold_lead_s=1.0, hold_resend_m=0.25, fresh_s=3.0)
    pur = Pursuit(3, 1, FLY_Z, cfg, search_z_m=-40.0)
    now = 10_000_000
    tg = _target([10.0, 10.0, 0.0], [1.5, 0.0, 0.0], time_us=now - 500_000)
    first = pur.step(_world(tg, [10.5, 10.0, FLY_Z], now), now)
    assert first is not None and first.arrived and not first.holding
    pur.mark_sent(first, now)
    later = now + 5_000_000  # the track is 5.5 s old: a chase would search now
    step = pur.step(_world(tg, [15.0, 10.0, FLY_Z], later), later)
    assert step is not None and step.holding and step.arrived and not step.searching
    now_m = predict_capped_m(tg, later, cfg.max_predict_s)
    np.testing.assert_allclose(step.aim.aim_m, [now_m[0] + 1.5, now_m[1], FLY_Z])
    pur.mark_sent(step, later)
    near = pur.step(_world(tg, [15.0, 10.0, FLY_Z], later + 100_000), later + 100_000)
    assert near is not None and not near.send  # the aim moved < hold_resend_m


def test_the_re_aim_and_the_planner_share_one_time_to_intercept() -> None:
    from droneswarm.missions.intercept import time_to_intercept
    cfg = PursuitConfig(speed_mps=6.0, max_predict_s=3.0)
    tg = _target([40.0, -20.0, 0.0], [1.0, 2.0, 0.0], time_us=1_000_000)
    p = np.array([0.0, 0.0, FLY_Z])
    aim = aim_at(tg, p, 2_000_000, FLY_Z, cfg)
    t_s, _ = time_to_intercept(p, tg, 2_000_000, 6.0, FLY_Z, cfg.iterations, 3.0)
    assert aim.time_to_go_s == t_s
    uncapped, _ = time_to_intercept(p, tg, 2_000_000, 6.0, FLY_Z, cfg.iterations)
    assert uncapped > t_s  # the target flees: predicting past 3 s puts it further
