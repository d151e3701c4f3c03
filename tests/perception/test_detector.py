"""detector: rendered scenes from known poses give back the tags' ids and positions."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from droneswarm.perception import (
    PerceptionError,
    PinholeCamera,
    TagPlacement,
    camera_pose_world,
    detect_tags,
    ground_tag_pose,
    position_cov_m2,
    render_view,
    rendered_corner_std_px,
)
from droneswarm.perception.noise import apparent_size_px

from .conftest import PoseFactory

# 99.9 % quantile of chi-squared with 3 degrees of freedom.
CHI2_3DOF_999 = 16.27


def _grid(size_m: float, spacing_m: float, n: int = 3) -> list[TagPlacement]:
    """n x n tags around the origin, ids 3, 10, 17, ..., each at its own yaw."""
    half = 0.5 * (n - 1) * spacing_m
    return [
        TagPlacement(
            3 + 7 * k,
            ground_tag_pose(spacing_m * (k // n) - half, spacing_m * (k % n) - half, yaw_rad=k),
            size_m,
        )
        for k in range(n * n)
    ]


def _truth_cam(world_from_camera: np.ndarray, tag: TagPlacement) -> np.ndarray:
    return (np.linalg.inv(world_from_camera) @ tag.world_from_tag)[:3, 3]


def _fully_visible(camera: PinholeCamera, wc: np.ndarray, tag: TagPlacement) -> bool:
    ct = np.linalg.inv(wc) @ tag.world_from_tag
    h = 0.5 * tag.size_m * 10 / 8  # with the quiet zone
    pts = np.array([[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]]) @ ct[:3, :3].T + ct[:3, 3]
    return bool(np.all(camera.in_view(pts, margin_px=4.0)))


# (altitude, tag size, grid spacing): tags 15-45 px wide, all inside the view.
SCENES = [(5.0, 0.5, 1.0), (10.0, 0.6, 2.0), (15.0, 1.0, 3.0), (20.0, 1.0, 4.0), (30.0, 1.5, 6.0)]


@pytest.mark.parametrize(("alt_m", "size_m", "spacing_m"), SCENES)
def test_recovers_ids_and_positions_within_the_noise_model(
    camera: PinholeCamera, drone_pose: PoseFactory, alt_m: float, size_m: float, spacing_m: float
) -> None:
    rng = np.random.default_rng(int(alt_m * 10))
    tags = _grid(size_m, spacing_m)
    for trial in range(4):
        roll, pitch = rng.normal(0.0, 0.04, size=2)  # ~2 degrees: a hovering multicopter
        pose = drone_pose(*rng.normal(0.0, 0.3, size=2), alt_m, roll, pitch, trial * 1.3 - 2)
        wc = camera_pose_world(pose)
        visible = {t.tag_id for t in tags if _fully_visible(camera, wc, t)}
        assert len(visible) >= 4, "scene set-up: too few tags in view"
        found = detect_tags(render_view(camera, wc, tags, rng=rng), camera, size_m)
        ids = [d.tag_id for d in found]
        assert ids == sorted(ids)
        assert set(ids) <= {t.tag_id for t in tags}  # no made-up ids
        assert visible <= set(ids)  # every tag fully in view is found
        by_id = {t.tag_id: t for t in tags}
        for det in found:
            truth = _truth_cam(wc, by_id[det.tag_id])
            err = det.position_cam_m - truth
            sigma = rendered_corner_std_px(apparent_size_px(truth, camera, size_m))
            cov = position_cov_m2(truth, camera, sigma, size_m)
            assert float(err @ np.linalg.solve(cov, err)) < CHI2_3DOF_999, (det.tag_id, err)
            assert np.all(np.abs(err) < 3.0 * np.sqrt(np.diag(cov))), (det.tag_id, err)
            assert det.reprojection_error_px < 0.5
            # Orientation: the heading of the tag is sharp; its tilt is the weak part of
            # a small, nearly face-on square (IPPE's two-fold ambiguity), so only bound it.
            r_true = (np.linalg.inv(wc) @ by_id[det.tag_id].world_from_tag)[:3, :3]
            rel = r_true.T @ det.rotation_cam_from_tag
            assert abs(math.degrees(math.atan2(rel[1, 0], rel[0, 0]))) < 1.0
            tilt = math.degrees(math.acos(np.clip(rel[2, 2], -1.0, 1.0)))
            assert tilt < 15.0


def test_lateral_error_under_5_cm_at_10_m(camera: PinholeCamera, drone_pose: PoseFactory) -> None:
    rng = np.random.default_rng(10)
    tags = _grid(0.6, 2.0)
    lateral = []
    for trial in range(6):
        wc = camera_pose_world(drone_pose(0.0, 0.0, 10.0, *rng.normal(0, 0.03, 2), trial))
        for det in detect_tags(render_view(camera, wc, tags, rng=rng), camera, 0.6):
            err = det.position_cam_m - _truth_cam(
                wc, next(t for t in tags if t.tag_id == det.tag_id)
            )
            lateral.append(float(np.linalg.norm(err[:2])))
    assert len(lateral) >= 40
    assert max(lateral) < 0.05
    assert float(np.median(lateral)) < 0.01


def test_no_detections_without_tags(camera: PinholeCamera, drone_pose: PoseFactory) -> None:
    rng = np.random.default_rng(0)
    wc = camera_pose_world(drone_pose(0.0, 0.0, 10.0))
    assert detect_tags(render_view(camera, wc, [], rng=rng), camera, 1.0) == []
    assert detect_tags(np.zeros((480, 640), np.uint8), camera, 1.0) == []
    for _ in range(5):
        texture = rng.integers(0, 256, size=(480, 640), dtype=np.uint8)
        assert detect_tags(texture, camera, 1.0) == []
        blobs = cv2.GaussianBlur(texture, (0, 0), 3.0)
        blobs = cv2.normalize(blobs, None, 0, 255, cv2.NORM_MINMAX)
        assert detect_tags(blobs, camera, 1.0) == []


def test_tag_cut_by_the_image_border_is_dropped_or_right(
    camera: PinholeCamera, drone_pose: PoseFactory
) -> None:
    rng = np.random.default_rng(5)
    tag = TagPlacement(42, ground_tag_pose(0.0, 0.0), 1.0)
    footprint_w, footprint_h = camera.footprint_m(10.0)
    dropped = 0
    # Slide the tag across the right image border: from fully in to mostly out.
    for shift in np.linspace(-0.6, 0.6, 13):
        east = -(0.5 * footprint_w + shift)  # drone west of the tag -> tag near the right edge
        wc = camera_pose_world(drone_pose(0.0, east, 10.0))
        found = detect_tags(render_view(camera, wc, [tag], rng=rng), camera, 1.0)
        if not found:
            dropped += 1
            continue
        err = found[0].position_cam_m - _truth_cam(wc, tag)
        assert np.linalg.norm(err) < 0.05, (shift, err)
    assert dropped >= 5  # the cut positions are not reported
    assert footprint_h > 0


def test_distorted_camera(drone_pose: PoseFactory) -> None:
    camera = PinholeCamera(640, 480, 450.0, 452.0, 322.0, 236.0, dist_coeffs=(-0.25, 0.08, 0, 0))
    rng = np.random.default_rng(8)
    tags = _grid(1.0, 3.0)
    wc = camera_pose_world(drone_pose(0.2, -0.1, 12.0, 0.02, -0.01, 0.5))
    found = detect_tags(render_view(camera, wc, tags, rng=rng), camera, 1.0)
    assert len(found) >= 8
    for det in found:
        err = det.position_cam_m - _truth_cam(wc, next(t for t in tags if t.tag_id == det.tag_id))
        assert np.linalg.norm(err[:2]) < 0.03
        assert abs(err[2]) < 0.1
    # Ignoring the distortion makes the far-off-axis tags wrong by far more.
    plain = PinholeCamera(640, 480, 450.0, 452.0, 322.0, 236.0)
    naive = detect_tags(render_view(camera, wc, tags, rng=rng), plain, 1.0)
    worst = max(
        np.linalg.norm(
            d.position_cam_m - _truth_cam(wc, next(t for t in tags if t.tag_id == d.tag_id))
        )
        for d in naive
    )
    assert worst > 0.2


def test_colour_and_strided_input_is_accepted(
    camera: PinholeCamera, drone_pose: PoseFactory
) -> None:
    wc = camera_pose_world(drone_pose(0.0, 0.0, 8.0))
    gray = render_view(camera, wc, [TagPlacement(5, ground_tag_pose(0, 0), 1.0)])
    bgr = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    assert [d.tag_id for d in detect_tags(bgr, camera, 1.0)] == [5]
    framed = np.zeros((500, 700), np.uint8)
    framed[10:490, 20:660] = gray
    crop = framed[10:490, 20:660]  # a view with row padding
    assert [d.tag_id for d in detect_tags(crop, camera, 1.0)] == [5]
    assert [d.tag_id for d in detect_tags(np.asfortranarray(gray), camera, 1.0)] == [5]


@pytest.mark.parametrize(
    ("image", "field"),
    [
        (np.zeros((480, 640), np.float32), "dtype"),
        (np.zeros((480, 640, 4), np.uint8), "shape"),
        (np.zeros((240, 320), np.uint8), "does not match the camera"),
        ([[0, 1], [2, 3]], "numpy array"),
    ],
)
def test_bad_images_are_refused(camera: PinholeCamera, image: object, field: str) -> None:
    with pytest.raises(PerceptionError, match=field):
        detect_tags(image, camera, 1.0)  # type: ignore[arg-type]


def test_mixed_tag_sizes(camera: PinholeCamera, drone_pose: PoseFactory) -> None:
    tags = [
        TagPlacement(1, ground_tag_pose(-1.5, 0.0), 0.6),
        TagPlacement(2, ground_tag_pose(1.5, 0.0), 1.2),
        TagPlacement(3, ground_tag_pose(0.0, 2.5), 0.9),
    ]
    wc = camera_pose_world(drone_pose(0.0, 0.0, 10.0))
    image = render_view(camera, wc, tags, rng=np.random.default_rng(2))
    found = detect_tags(image, camera, {1: 0.6, 2: 1.2})
    assert [d.tag_id for d in found] == [1, 2]  # 3: size unknown, not reported
    for det in found:
        size_m = tags[det.tag_id - 1].size_m
        truth = _truth_cam(wc, tags[det.tag_id - 1])
        sigma = rendered_corner_std_px(apparent_size_px(truth, camera, size_m))
        std = np.sqrt(np.diag(position_cov_m2(truth, camera, sigma, size_m)))
        assert np.all(np.abs(det.position_cam_m - truth) < 3.0 * std)
    with pytest.raises(PerceptionError, match="tag_size_m\\[2\\]"):
        detect_tags(image, camera, {1: 0.6, 2: -1.0})


def test_bad_arguments_are_refused(camera: PinholeCamera) -> None:
    image = np.zeros((480, 640), np.uint8)
    with pytest.raises(PerceptionError, match="tag_size_m"):
        detect_tags(image, camera, 0.0)
    with pytest.raises(PerceptionError, match="dictionary"):
        detect_tags(image, camera, 1.0, dictionary=9999)
    with pytest.raises(PerceptionError, match="camera"):
        detect_tags(image, "camera", 1.0)  # type: ignore[arg-type]


@pytest.mark.parametrize(("tag_px", "min_rate"), [(14.0, 0.8), (18.0, 0.95)])
def test_small_tags_are_still_found(
    camera: PinholeCamera, drone_pose: PoseFactory, tag_px: float, min_rate: float
) -> None:
    """sitl's default survey (0.6 m tags from 20 m) puts tags at ~14 px: the 2x-crop
    second look (rescue.py) is what keeps most of them."""
    rng = np.random.default_rng(int(tag_px))
    size_m = 0.6
    alt_m = camera.fx_px * size_m / tag_px
    found = 0
    frames = 40
    for _ in range(frames):
        w_m, h_m = camera.footprint_m(alt_m)
        pose = drone_pose(
            rng.uniform(-0.3, 0.3) * h_m,
            rng.uniform(-0.3, 0.3) * w_m,
            alt_m,
            0.0,
            0.0,
            rng.uniform(-math.pi, math.pi),
        )
        tag = TagPlacement(21, ground_tag_pose(0.0, 0.0, yaw_rad=rng.uniform(-3, 3)), size_m)
        wc = camera_pose_world(pose)
        dets = detect_tags(render_view(camera, wc, [tag], rng=rng), camera, size_m)
        assert [d.tag_id for d in dets] in ([], [21])
        found += len(dets)
    assert found / frames >= min_rate
