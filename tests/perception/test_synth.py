"""synth: the rendered view is where the camera model says, repeatable, and fast."""

from __future__ import annotations

import time

import numpy as np
import pytest

from droneswarm.perception import (
    PerceptionError,
    PinholeCamera,
    TagPlacement,
    camera_pose_world,
    ground_tag_pose,
    render_view,
)
from droneswarm.perception.detector import tag_object_points
from droneswarm.perception.synth import TAG_DARK_GRAY, TAG_LIGHT_GRAY

from .conftest import PoseFactory


def test_ground_tag_pose_faces_up_and_points_north() -> None:
    pose = ground_tag_pose(3.0, 4.0)
    np.testing.assert_allclose(pose[:3, 2], [0, 0, -1])  # out of the face = up
    np.testing.assert_allclose(pose[:3, 1], [1, 0, 0])  # marker top = north
    np.testing.assert_allclose(pose[:3, 0], [0, 1, 0])  # marker right = east
    np.testing.assert_allclose(pose[:3, 3], [3, 4, 0])
    np.testing.assert_allclose(np.linalg.det(pose[:3, :3]), 1.0)


def test_render_draws_the_tag_where_the_camera_projects_it(
    camera: PinholeCamera, drone_pose: PoseFactory
) -> None:
    tag = TagPlacement(11, ground_tag_pose(0.5, -0.3, yaw_rad=0.4), 1.0)
    wc = camera_pose_world(drone_pose(0.0, 0.0, 8.0, yaw_rad=0.2))
    image = render_view(camera, wc, [tag], blur_sigma_px=0.0)
    assert image.shape == (480, 640)
    assert image.dtype == np.uint8
    ct = np.linalg.inv(wc) @ tag.world_from_tag
    corners = camera.project(tag_object_points(1.0) @ ct[:3, :3].T + ct[:3, 3])
    centre = corners.mean(axis=0)
    for corner in corners:
        inside = corner + 0.1 * (centre - corner)  # in the black border
        outside = corner - 0.05 * (centre - corner)  # in the white quiet zone
        u, v = np.rint(inside).astype(int)
        assert image[v, u] == TAG_DARK_GRAY
        u, v = np.rint(outside).astype(int)
        assert image[v, u] == TAG_LIGHT_GRAY
    assert image[5, 5] == 128  # ground far from the tag


def test_render_is_repeatable_and_noise_has_the_asked_std(
    camera: PinholeCamera, drone_pose: PoseFactory
) -> None:
    wc = camera_pose_world(drone_pose(0.0, 0.0, 10.0))
    a = render_view(camera, wc, [], rng=np.random.default_rng(4), pixel_noise_std=3.0)
    b = render_view(camera, wc, [], rng=np.random.default_rng(4), pixel_noise_std=3.0)
    np.testing.assert_array_equal(a, b)
    diff = a.astype(float) - 128.0
    assert abs(diff.mean()) < 0.05
    assert diff.std() == pytest.approx(3.0, rel=0.05)
    clean = render_view(camera, wc, [])
    assert np.all(clean == 128)


def test_tags_behind_the_camera_or_seen_from_below_are_not_drawn(
    camera: PinholeCamera, drone_pose: PoseFactory
) -> None:
    wc = camera_pose_world(drone_pose(0.0, 0.0, 10.0))
    upside_down = ground_tag_pose(0.0, 0.0)
    upside_down[:3, :3] = upside_down[:3, :3] @ np.diag([1.0, -1.0, -1.0])  # face down
    above = ground_tag_pose(0.0, 0.0, down_m=-20.0)  # 10 m above the camera
    image = render_view(camera, wc, [TagPlacement(1, upside_down, 1.0), TagPlacement(2, above, 1)])
    assert np.all(image == 128)


def test_nearer_tag_covers_farther_one(camera: PinholeCamera, drone_pose: PoseFactory) -> None:
    wc = camera_pose_world(drone_pose(0.0, 0.0, 10.0))
    low = TagPlacement(1, ground_tag_pose(0.0, 0.0), 2.0)
    high = TagPlacement(2, ground_tag_pose(0.0, 0.0, down_m=-1.0), 1.0)
    a = render_view(camera, wc, [low, high], blur_sigma_px=0.0)
    b = render_view(camera, wc, [high, low], blur_sigma_px=0.0)
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"camera": "cam"}, "camera"),
        ({"world_from_camera": np.ones((4, 4))}, "world_from_camera"),
        ({"world_from_camera": np.eye(3)}, "world_from_camera"),
        ({"tags": [object()]}, "tags\\[0\\]"),
        ({"ground_gray": 300}, "ground_gray"),
        ({"pixel_noise_std": -1.0}, "pixel_noise_std"),
        ({"rng": 42}, "rng"),
    ],
)
def test_render_rejects_bad_input(camera: PinholeCamera, kwargs: dict, field: str) -> None:
    args: dict = {"camera": camera, "world_from_camera": np.eye(4), "tags": []}
    args.update(kwargs)
    with pytest.raises(PerceptionError, match=field):
        render_view(**args)


@pytest.mark.parametrize(
    ("args", "field"),
    [
        ((587, np.eye(4), 1.0), "tag_id"),
        ((-1, np.eye(4), 1.0), "tag_id"),
        ((1.5, np.eye(4), 1.0), "tag_id"),
        ((1, np.eye(4), 0.0), "size_m"),
        ((1, 2 * np.eye(4), 1.0), "world_from_tag"),
    ],
)
def test_tag_placement_validates(args: tuple, field: str) -> None:
    with pytest.raises(PerceptionError, match=field):
        TagPlacement(*args)


def test_render_is_fast(camera: PinholeCamera, drone_pose: PoseFactory) -> None:
    tags = [
        TagPlacement(i, ground_tag_pose(2.5 * (i % 4) - 4, 2.5 * (i // 4) - 3, yaw_rad=i), 0.6)
        for i in range(12)
    ]
    wc = camera_pose_world(drone_pose(0.0, 0.0, 12.0, yaw_rad=0.3))
    rng = np.random.default_rng(0)
    render_view(camera, wc, tags, rng=rng)
    times = []
    for _ in range(10):
        t0 = time.perf_counter()
        render_view(camera, wc, tags, rng=rng)
        times.append(time.perf_counter() - t0)
    # A few ms on an idle core; the bound leaves room for a loaded CI machine.
    assert float(np.median(times)) < 0.05
