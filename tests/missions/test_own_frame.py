"""A chaser's own frame: the sigma read from a frame covariance, the precise / able rule
against the arrival radius, the ranking of chasers (GPS-like frames first), the frame
read from a world build, and, in closed loop, that a GPS-denied chaser whose merged frame
is off by about its sigma never says it arrived when the truth is beyond the radius."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from droneswarm.geo import GeoOrigin
from droneswarm.missions import PlanningError
from droneswarm.missions.own_frame import (
    FrameRule,
    OwnFrame,
    frame_sigma_m,
    own_frames,
    rank_chasers,
)
from droneswarm.missions.pursuit import Pursuit, PursuitConfig
from droneswarm.world import DroneEstimate, TargetEstimate, WorldModel
from droneswarm.world.build import DroneFrame, WorldBuild

ORIGIN = GeoOrigin(47.397742, 8.545594, 488.0)
FLY_Z = -20.0


def _rot_z(yaw_rad: float, t_m: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    t = np.eye(4)
    t[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    t[:3, 3] = t_m
    return t


def test_the_sigma_is_the_largest_horizontal_axis_and_ignores_the_vertical() -> None:
    cov = np.diag([0.04, 0.25, 100.0])  # 0.2 m north, 0.5 m east, 10 m down
    assert frame_sigma_m(cov) == pytest.approx(0.5)
    r = _rot_z(0.7)[:3, :3]
    assert frame_sigma_m(r @ cov @ r.T) == pytest.approx(0.5)  # any horizontal rotation


@pytest.mark.parametrize("bad", [np.eye(2), np.full((3, 3), np.nan)])
def test_a_bad_covariance_is_refused_by_name(bad: np.ndarray) -> None:
    with pytest.raises(PlanningError, match="frame covariance"):
        frame_sigma_m(bad)


def test_the_rule_from_the_numbers() -> None:
    rule = FrameRule()  # 3 m, 3 sigma, a quarter of the radius
    assert rule.precise(0.03) and rule.precise(0.25) and not rule.precise(0.26)
    assert rule.able(0.99) and not rule.able(1.0)
    assert rule.arrival_ok(1.5, 0.5) and not rule.arrival_ok(1.51, 0.5)
    assert not rule.arrival_ok(0.0, 1.01)  # the frame alone could put it > 3 m off
    with pytest.raises(PlanningError, match="FrameRule"):
        FrameRule(frame_share=0.0)


def test_gps_frames_are_preferred_over_merged_ones_whatever_the_trust_order() -> None:
    sigma = {3: 0.5, 1: 0.03, 4: 0.3, 2: 0.05}
    rank = rank_chasers((3, 4, 1, 2), sigma)
    assert rank.precise and rank.chasers == (1, 2)  # in the trust order given
    assert set(rank.left_out) == {3, 4} and "precise chaser is free" in rank.left_out[3]


def test_with_no_precise_frame_the_able_ones_go_by_sigma_and_hopeless_ones_stay_home() -> None:
    rank = rank_chasers((3, 4, 5, 6), {3: 0.6, 4: 0.4, 5: 1.2})
    assert not rank.precise and rank.chasers == (4, 3)
    assert "could never be sure" in rank.left_out[5]
    assert rank.left_out[6] == "no frame estimate"
    assert rank_chasers((5,), {5: 1.2}).chasers == ()


@settings(derandomize=True, max_examples=200, deadline=None)
@given(sig=st.dictionaries(st.integers(1, 20), st.floats(0.0, 3.0), max_size=8),
       order=st.permutations(list(range(1, 21))))
def test_ranking_properties(sig: dict[int, float], order: list[int]) -> None:
    """Every chaser ranked can arrive (3 sigma < radius); precise ones win whenever there
    is one; each allowed drone is either ranked or has a reason, never both."""
    rule = FrameRule()
    allowed = tuple(order[:10])
    rank = rank_chasers(allowed, sig, rule)
    assert all(rule.able(sig[s]) for s in rank.chasers)
    any_precise = any(s in sig and rule.precise(sig[s]) for s in allowed)
    assert rank.precise == any_precise
    if any_precise:
        assert all(rule.precise(sig[s]) for s in rank.chasers)
    assert set(rank.chasers) | set(rank.left_out) == set(allowed)
    assert not set(rank.chasers) & set(rank.left_out)


@settings(derandomize=True, max_examples=100, deadline=None)
@given(yaw=st.floats(-np.pi, np.pi), t=st.tuples(*[st.floats(-200, 200)] * 3),
       p=st.tuples(*[st.floats(-200, 200)] * 3))
def test_world_and_local_are_inverse(yaw: float, t: tuple[float, float, float],
                                     p: tuple[float, float, float]) -> None:
    f = OwnFrame(_rot_z(yaw, t), 0.1)
    np.testing.assert_allclose(f.world_m(f.local_m(np.array(p))), p, atol=1e-9)


def _drone(sysid: int, t_us: int, known: bool = True) -> DroneEstimate:
    return DroneEstimate(sysid=sysid, time_us=t_us, position_m=np.zeros(3), yaw_rad=0.0,
                         world_from_local=np.eye(4), frame_known=known, battery_pct=80.0,
                         mode="GUIDED", armed=True, link_ok=True)


def test_own_frames_read_the_sigma_at_the_latest_keyframe_of_a_merged_frame() -> None:
    kf_us = np.array([1_000_000, 2_000_000, 3_000_000], dtype=np.int64)
    corr = np.stack([_rot_z(0.1, (1.0, 0.0, 0.0)), _rot_z(0.1, (2.0, 0.0, 0.0)),
                     _rot_z(0.1, (3.0, 0.0, 0.0))])
    kf_cov = np.stack([np.eye(3) * 0.01, np.eye(3) * 0.04, np.eye(3) * 0.36])
    merged = DroneFrame(corr[-1], kf_cov[-1], kf_us, corr, kf_cov)
    gps = DroneFrame(np.eye(4), np.eye(3) * 0.03**2)
    world = WorldModel(version=1, time_us=3_000_000, origin=ORIGIN,
                       drones={1: _drone(1, 3_000_000), 3: _drone(3, 2_900_000),
                               4: _drone(4, 3_000_000, known=False)})
    build = WorldBuild(world=world, world_from_local={1: np.eye(4), 3: corr[-1]}, merge=None,
                       frames={1: gps, 3: merged})
    frames = own_frames(build)
    assert sorted(frames) == [1, 3]  # drone 4's frame is not known
    assert frames[1].sigma_m == pytest.approx(0.03)
    assert frames[3].sigma_m == pytest.approx(0.6)  # the keyframe nearest its report
    np.testing.assert_allclose(frames[3].world_from_local, corr[-1])


# ---- closed loop: a GPS-denied chaser whose merged frame is off -------------------------
def _fly(frame_err_m: np.ndarray, sigma_m: float, seed: int, noise_m: float = 0.2,
         ) -> tuple[bool, float]:
    """A chaser flown in its own frame (a point mass, 1 m/s per metre of error) at a
    target tracked by the others (truth plus noise_m noise) while its merged frame is off
    by frame_err_m (2,): its world position (and so every aim) carries that error. Returns
    (arrival declared, true horizontal distance then, or the closest true distance)."""
    rng = np.random.default_rng(seed)
    est = OwnFrame(_rot_z(0.4, (10.0, -5.0, 0.0)), sigma_m)  # what the swarm believes
    truth = _rot_z(0.4, (10.0 + frame_err_m[0], -5.0 + frame_err_m[1], 0.0))
    target_m = np.array([30.0, 20.0, 0.0])
    vel = np.array([1.0, 0.5, 0.0])
    local = np.array([0.0, 0.0, FLY_Z])
    goal_local = local.copy()
    pur = Pursuit(3, 1, FLY_Z, PursuitConfig())
    closest = float("inf")
    for k in range(600):  # 60 s at 10 Hz
        t_us = k * 100_000
        tgt = target_m + vel * t_us / 1e6
        seen = TargetEstimate(1, t_us, tgt + rng.normal(0.0, noise_m, 3), vel, np.eye(6) * 0.04, 9)
        world = WorldModel(version=k, time_us=t_us, origin=ORIGIN, targets={1: seen})
        true_m = truth[:3, :3] @ local + truth[:3, 3]
        true_d = float(np.linalg.norm(true_m[:2] - tgt[:2]))
        closest = min(closest, true_d)
        step = pur.step(world, t_us, est.world_m(local), sigma_m)
        assert step is not None
        if step.arrived:
            return True, true_d
        if step.send:
            goal_local = est.local_m(step.aim.aim_m)
            pur.mark_sent(step, t_us)
        err = goal_local - local
        d = float(np.linalg.norm(err))
        if d > 1e-9:
            local = local + err / d * min(8.0, d) * 0.1
    return False, closest


@pytest.mark.parametrize("seed", range(4))
def test_a_precise_frame_arrives_within_the_radius(seed: int) -> None:
    arrived, true_m = _fly(np.array([0.02, -0.03]), 0.03, seed)
    assert arrived and true_m < 3.0, true_m


@pytest.mark.parametrize("seed", range(4))
def test_a_merged_frame_off_by_three_sigma_never_arrives_beyond_the_radius(seed: int) -> None:
    """sigma 1.5 m, the frame 4.5 m off (the default scenario's misses were 4.1 and 6.0 m):
    the estimate reaches the target, the truth is metres away; the sigma keeps it from
    saying so. With sigma 0 (the rule the mission had before) it says it arrived, and
    is wrong."""
    err = np.array([4.5, 0.0])
    arrived, _ = _fly(err, 1.5, seed)
    assert not arrived
    wrong, true_m = _fly(err, 0.0, seed)
    assert wrong and true_m > 3.0, true_m


@settings(derandomize=True, max_examples=25, deadline=None)
@given(sigma=st.floats(0.0, 0.99), frac=st.floats(0.0, 1.0), ang=st.floats(0, 2 * np.pi))
def test_an_arrival_is_within_the_radius_whenever_the_frame_is_off_by_at_most_3_sigma(
        sigma: float, frac: float, ang: float) -> None:
    """The guarantee: estimate + 3 sigma <= 3 m, so a frame error up to 3 sigma (a
    noiseless track) leaves the truth within 3 m at the declared arrival."""
    err = 3.0 * sigma * frac * np.array([np.cos(ang), np.sin(ang)])
    arrived, true_m = _fly(err, sigma, 0, noise_m=0.0)
    if arrived:
        assert true_m <= 3.0 + 1e-6, (sigma, err, true_m)


@pytest.mark.parametrize("seed", range(4))
def test_a_merged_frame_with_a_small_sigma_arrives_and_its_truth_is_within_the_radius(
        seed: int) -> None:
    """sigma 0.5 m, off by 2 sigma in a random direction: arrival needs the estimate
    within 3 - 1.5 = 1.5 m, and the truth is then within 1.5 + 1.0 m."""
    rng = np.random.default_rng(50 + seed)
    ang = rng.uniform(0, 2 * np.pi)
    arrived, true_m = _fly(1.0 * np.array([np.cos(ang), np.sin(ang)]), 0.5, seed)
    assert arrived and true_m < 3.0, true_m


def test_a_frame_sigma_that_is_not_a_number_is_refused() -> None:
    world = WorldModel(version=1, time_us=0, origin=ORIGIN, targets={
        1: TargetEstimate(1, 0, np.zeros(3), np.zeros(3), np.eye(6), 3)})
    with pytest.raises(PlanningError, match="frame_sigma_m"):
        Pursuit(3, 1, FLY_Z).step(world, 0, np.array([0.0, 0.0, FLY_Z]), float("nan"))
    never = Pursuit(3, 1, FLY_Z).step(world, 0, np.array([0.0, 0.0, FLY_Z]), float("inf"))
    assert never is not None and not never.arrived and never.frame_blocked
