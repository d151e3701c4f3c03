"""noise: the model's formulas, and that the real detector's errors agree with it."""

from __future__ import annotations

import math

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
    position_std_m,
    render_view,
    rendered_corner_std_px,
)
from droneswarm.perception.noise import DEPTH_GAIN, LATERAL_GAIN, apparent_size_px

from .conftest import PoseFactory


def test_on_the_optical_axis(camera: PinholeCamera) -> None:
    f, r, s, sigma = camera.fx_px, 20.0, 0.8, 0.1
    std = position_std_m(np.array([0.0, 0.0, r]), camera, sigma, s)
    lateral = LATERAL_GAIN * r * sigma / f
    depth = DEPTH_GAIN * r * r * sigma / (f * s)
    np.testing.assert_allclose(std, [lateral, lateral, depth])
    assert depth / lateral == pytest.approx(math.sqrt(2.0) * r / (f * s) * f)  # = sqrt2 r / s


def test_off_axis_covariance_is_rotated_along_the_ray(camera: PinholeCamera) -> None:
    p = np.array([6.0, -4.0, 15.0])
    cov = position_cov_m2(p, camera, 0.2, 1.0)
    np.testing.assert_allclose(cov, cov.T)
    values, vectors = np.linalg.eigh(cov)
    assert values[0] > 0.0
    np.testing.assert_allclose(values[0], values[1])  # the two lateral axes
    np.testing.assert_allclose(abs(vectors[:, 2] @ p) / np.linalg.norm(p), 1.0)  # depth = ray
    std = position_std_m(p, camera, 0.2, 1.0)
    np.testing.assert_allclose(std, np.sqrt(np.diag(cov)))


def test_scaling_with_range_and_pixel_noise(camera: PinholeCamera) -> None:
    near = position_std_m(np.array([0.0, 0.0, 10.0]), camera, 0.1, 1.0)
    far = position_std_m(np.array([0.0, 0.0, 20.0]), camera, 0.1, 1.0)
    np.testing.assert_allclose(far / near, [2.0, 2.0, 4.0])
    noisy = position_std_m(np.array([0.0, 0.0, 10.0]), camera, 0.3, 1.0)
    np.testing.assert_allclose(noisy / near, [3.0, 3.0, 3.0])


def test_rendered_corner_std_decreases_with_size() -> None:
    sizes = [12.0, 16.0, 20.0, 30.0, 60.0, 200.0]
    stds = [rendered_corner_std_px(s) for s in sizes]
    assert stds == sorted(stds, reverse=True)
    assert stds[-1] == pytest.approx(0.02, abs=0.001)


@pytest.mark.parametrize(
    ("args", "field"),
    [
        ((np.zeros(2), 0.1, 1.0), "position_cam_m"),
        ((np.array([0.0, 0.0, -5.0]), 0.1, 1.0), "position_cam_m"),
        ((np.array([0.0, 0.0, 5.0]), 0.0, 1.0), "pixel_std_px"),
        ((np.array([0.0, 0.0, 5.0]), 0.1, -1.0), "tag_size_m"),
    ],
)
def test_bad_input(camera: PinholeCamera, args: tuple, field: str) -> None:
    with pytest.raises(PerceptionError, match=field):
        position_std_m(args[0], camera, *args[1:])


def _spread_ratio(
    camera: PinholeCamera, drone_pose: PoseFactory, tag_px: float, aligned: bool, n: int
) -> tuple[float, float, int]:
    """RMS observed / RMS predicted, lateral and along the ray, over n rendered frames."""
    size_m = 0.6
    alt_m = camera.fx_px * size_m / tag_px
    rng = np.random.default_rng(int(tag_px * 10) + aligned)
    lateral, depth, predicted_lat, predicted_depth = [], [], [], []
    for _ in range(n):
        yaw = rng.integers(0, 4) * math.pi / 2 if aligned else rng.uniform(-math.pi, math.pi)
        w_m, h_m = camera.footprint_m(alt_m)
        pose = drone_pose(
            rng.uniform(-0.3, 0.3) * h_m,
            rng.uniform(-0.3, 0.3) * w_m,
            alt_m,
            *rng.normal(0.0, 0.03, size=2),
            yaw,
        )
        tag = TagPlacement(9, ground_tag_pose(0.0, 0.0, yaw_rad=0.0 if aligned else yaw), size_m)
        wc = camera_pose_world(pose)
        found = detect_tags(render_view(camera, wc, [tag], rng=rng), camera, size_m)
        if not found:
            continue
        truth = (np.linalg.inv(wc) @ tag.world_from_tag)[:3, 3]
        ray = truth / np.linalg.norm(truth)
        err = found[0].position_cam_m - truth
        along = float(err @ ray)
        lateral.append(float(np.sum((err - along * ray) ** 2)) / 2.0)  # per lateral axis
        depth.append(along**2)
        sigma = rendered_corner_std_px(apparent_size_px(truth, camera, size_m))
        cov = position_cov_m2(truth, camera, sigma, size_m)
        predicted_depth.append(float(ray @ cov @ ray))
        predicted_lat.append((float(np.trace(cov)) - predicted_depth[-1]) / 2.0)
    return (
        math.sqrt(np.mean(lateral) / np.mean(predicted_lat)),
        math.sqrt(np.mean(depth) / np.mean(predicted_depth)),
        len(depth),
    )


@pytest.mark.parametrize("tag_px", [16.0, 24.0, 40.0])
@pytest.mark.parametrize("aligned", [False, True])
def test_detector_errors_are_consistent_with_the_model(
    camera: PinholeCamera, drone_pose: PoseFactory, tag_px: float, aligned: bool
) -> None:
    """Monte Carlo over rendered frames (seeded), observed RMS / predicted RMS.

    Measured 0.5-1.0 for 14-30 px tags and 0.3-0.6 above (the model's 0.02 px floor).
    Bounds: above 1.35 the model would be over-confident, the failure that matters
    (fusion would reject good observations; 1.35 leaves ~3 standard errors of a
    50-frame RMS with these heavy tails); below 0.25 it would be uselessly cautious.
    """
    lateral, depth, n = _spread_ratio(camera, drone_pose, tag_px, aligned, 50)
    assert n >= 40
    assert 0.25 < lateral < 1.35
    assert 0.25 < depth < 1.35
