"""The downward camera: honest noise matches the std it reports, the liar is biased,
TARGET_RELATIVE frames reconstruct the true tag through the drone's local frame, and the
"render" mode runs the real detector end to end."""

from __future__ import annotations

import math
from collections.abc import AsyncIterator
from typing import Any

import numpy as np
import pytest

from sitl.camera import DownwardCamera
from sitl.fleet import SimFleet
from sitl.geometry import euler_to_matrix, quat_wxyz_to_matrix
from sitl.scenario import Camera, default_scenario_path, load_scenario, scenario_path
from sitl.world import World


def _normalized_errors(cam: DownwardCamera, n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    pos = np.array([16.0, 11.0, -18.0])
    r = euler_to_matrix(0.05, -0.03, 0.7)
    z, raw = [], []
    for k in range(n_frames):
        for d in cam.observe(pos, r, k * 200_000):
            if d.kind == "tag":
                err = d.position_body_m - d.truth_body_m
                raw.append(err)
                z.append(err / d.pos_std_m)
    return np.array(z), np.array(raw)


def test_honest_camera_noise_matches_reported_std() -> None:
    s = load_scenario(default_scenario_path())
    world = World(s)
    cam = DownwardCamera(s.vehicles[0].camera, world, s.tag_size_m, np.random.default_rng(11))
    z, _ = _normalized_errors(cam, 1500)
    n = len(z)
    assert n >= 1500  # at least one tag in view every frame
    assert np.all(np.abs(z.mean(axis=0)) < 4.5 / math.sqrt(n))
    var = z.var(axis=0, ddof=1)
    assert np.all(np.abs(var - 1.0) < 4.5 * math.sqrt(2.0 / n)), var


def test_lying_camera_is_biased_and_overconfident() -> None:
    s = load_scenario(default_scenario_path())
    liar = s.vehicles[1].camera
    cam = DownwardCamera(liar, World(s), s.tag_size_m, np.random.default_rng(12))
    z, raw = _normalized_errors(cam, 300)
    r = euler_to_matrix(0.05, -0.03, 0.7)
    bias = np.array(liar.bias_m)
    expected_body = bias if liar.bias_frame == "body" else r.T @ bias
    assert np.linalg.norm(raw.mean(axis=0) - expected_body) < 0.1
    assert np.linalg.norm(raw.mean(axis=0)) > 2.5
    assert np.linalg.norm(z.mean(axis=0)) > 20  # tens of reported sigmas off


def test_bias_frames_world_and_body() -> None:
    s = load_scenario(default_scenario_path())
    world = World(s)
    pos = np.array([16.0, 11.0, -18.0])
    bias = (2.0, 0.0, 0.0)
    for frame in ("world", "body"):
        spec = Camera(bias_m=bias, bias_frame=frame, std_xy_m=0, std_z_m=0, std_per_m=0)
        cam = DownwardCamera(spec, world, s.tag_size_m, np.random.default_rng(0))
        for yaw in (0.0, math.pi / 2):
            r = euler_to_matrix(0.0, 0.0, yaw)
            (d,) = [d for d in cam.observe(pos, r, 0) if d.object_id == 0]
            err_world = r @ (d.position_body_m - d.truth_body_m)
            expected = np.array(bias) if frame == "world" else r @ np.array(bias)
            assert np.allclose(err_world, expected, atol=1e-9), (frame, yaw)


def test_camera_sees_only_its_footprint() -> None:
    s = load_scenario(default_scenario_path())
    cam = DownwardCamera(Camera(), World(s), s.tag_size_m, np.random.default_rng(1))
    dets = cam.observe(np.array([15.0, 12.0, -10.0]), np.eye(3), 0)
    assert {d.object_id for d in dets if d.kind == "tag"} == {0}
    assert cam.observe(np.array([15.0, 12.0, -200.0]), np.eye(3), 0) == []  # beyond range
    assert cam.observe(np.array([15.0, 12.0, 5.0]), np.eye(3), 0) == []  # tag above lens


@pytest.fixture
async def default_fleet() -> AsyncIterator[SimFleet]:
    async with SimFleet(load_scenario(default_scenario_path()), speedup=0, base_port=0) as f:
        yield f


async def _hover_over(fleet: SimFleet, sysid: int, world_xy: tuple[float, float]) -> None:
    v = fleet.vehicle(sysid)
    ap = v.autopilot
    assert ap.arm() == 0 and ap.takeoff(20.0) == 0
    await fleet.step_until(fleet.sim_time_s + 10.0)
    target_local = v.odom.to_local(np.array([world_xy[0], world_xy[1], -20.0]))
    assert ap.goto_local(target_local) == 0
    await fleet.step_until(fleet.sim_time_s + 15.0)


def _tag_world_from_messages(
    msgs: list[Any], epoch_us: int, tag_id: int, world_from_local: np.ndarray
) -> np.ndarray:
    """(K,3) tag positions: LOCAL_POSITION_NED (interpolated) + R(q_sensor) xyz, into world."""
    locs = [m for m in msgs if m.get_type() == "LOCAL_POSITION_NED"]
    t = np.array([m.time_boot_ms for m in locs], dtype=float)
    p = np.array([[m.x, m.y, m.z] for m in locs])
    out = []
    for m in msgs:
        if m.get_type() != "TARGET_RELATIVE" or m.id != tag_id or m.type != 2:
            continue
        assert m.frame == 1  # TARGET_OBS_FRAME_BODY_FRD
        tm = (m.timestamp - epoch_us) / 1000.0
        if not t[0] <= tm <= t[-1]:
            continue
        pos_local = np.array([np.interp(tm, t, p[:, i]) for i in range(3)])
        r_local_body = quat_wxyz_to_matrix(np.array(m.q_sensor))
        tag_local = pos_local + r_local_body @ np.array([m.x, m.y, m.z])
        out.append(world_from_local[:3, :3] @ tag_local + world_from_local[:3, 3])
    return np.array(out)


async def test_target_relative_reconstructs_tags_through_the_local_frame(
    default_fleet: SimFleet, make_gcs: Any
) -> None:
    fleet = default_fleet
    g3 = await make_gcs(fleet.ports[3])
    g2 = await make_gcs(fleet.ports[2])
    tag1 = fleet.truth.tags[1]
    await _hover_over(fleet, 3, (tag1[0], tag1[1]))  # GPS-denied, local frame yawed 25 deg
    await _hover_over(fleet, 2, (tag1[0] + 1.0, tag1[1]))  # the liar
    epoch = fleet.scenario.epoch_unix_us
    est3 = _tag_world_from_messages(g3.received, epoch, 1, fleet.truth.world_from_local(3))
    assert len(est3) > 20  # 10% loss, 5 Hz camera, ~25 s over the tag
    err3 = np.linalg.norm(est3 - tag1, axis=1)
    drift = np.linalg.norm(fleet.truth.odometry_error_m(3))
    assert np.median(err3) < 0.3 + 2 * drift, (np.median(err3), drift)
    # ignoring the frame rotation gives metres of error: the yaw offset is real
    naive = _tag_world_from_messages(g3.received, epoch, 1, np.eye(4))
    naive += np.array(fleet.scenario.vehicles[2].start_ned_m)
    assert np.median(np.linalg.norm(naive - tag1, axis=1)) > 5.0
    est2 = _tag_world_from_messages(g2.received, epoch, 1, fleet.truth.world_from_local(2))
    err2 = np.linalg.norm(est2 - tag1, axis=1)
    assert 2.5 < np.median(err2) < 3.5  # confidently wrong by its bias
    std2 = [m.pos_std for m in g2.received if m.get_type() == "TARGET_RELATIVE" and m.id == 1]
    assert max(max(s) for s in std2) <= 0.051


async def test_moving_target_is_reported_as_vision_other(
    default_fleet: SimFleet, make_gcs: Any
) -> None:
    fleet = default_fleet
    g = await make_gcs(fleet.ports[1])
    tgt = fleet.truth.target_position_m(1, 25_000_000)  # where it will be when we get there
    await _hover_over(fleet, 1, (tgt[0], tgt[1]))
    seen = [m for m in g.received if m.get_type() == "TARGET_RELATIVE" and m.type == 3]
    assert seen and all(m.id == 1 for m in seen)
    t0 = fleet.truth.target_position_m(1, 0)
    t1 = fleet.truth.target_position_m(1, 10_000_000)
    assert np.linalg.norm(t1 - t0) == pytest.approx(15.0, abs=0.01)  # 1.5 m/s loop


async def test_render_mode_detects_tags_with_the_real_detector() -> None:
    pytest.importorskip("cv2")
    scenario = load_scenario(scenario_path("tiny"))
    async with SimFleet(scenario, speedup=0, base_port=0, camera_mode="render") as fleet:
        v = fleet.vehicle(1)
        ap = v.autopilot
        ap.arm()
        ap.takeoff(12.0)
        await fleet.step_until(6.0)
        ap.goto_local(v.odom.to_local(np.array([10.0, 10.0, -12.0])))
        dets = []
        while fleet.sim_time_s < 14.0:
            await fleet.step_until(fleet.sim_time_s + 0.2)
            dets.extend(d for d in v.detections if d.kind == "tag")
        assert len(dets) >= 10
        late = [d for d in dets if d.time_us > 12_000_000]
        assert late and all(d.object_id == 0 for d in late)
        errs = [np.linalg.norm(d.position_body_m - d.truth_body_m) for d in late]
        assert np.median(errs) < 0.25
        for d in late:
            z = np.abs(d.position_body_m - d.truth_body_m) / d.pos_std_m
            assert np.all(z < 8.0)
