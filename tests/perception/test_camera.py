"""camera: intrinsics, projection, field of view, and the downward mount."""

from __future__ import annotations

import math

import numpy as np
import pytest

from droneswarm.perception import (
    BODY_FROM_CAMERA_DOWN,
    PerceptionError,
    PinholeCamera,
    camera_pose_world,
)


def test_from_hfov_and_footprint() -> None:
    cam = PinholeCamera.from_hfov(640, 480, 90.0)
    assert cam.fx_px == pytest.approx(320.0)
    assert (cam.cx_px, cam.cy_px) == (319.5, 239.5)
    assert cam.hfov_deg == pytest.approx(90.0)
    w_m, h_m = cam.footprint_m(10.0)
    assert w_m == pytest.approx(20.0)
    assert h_m == pytest.approx(15.0)
    np.testing.assert_allclose(cam.matrix, [[320, 0, 319.5], [0, 320, 239.5], [0, 0, 1]])


def test_project_and_in_view() -> None:
    cam = PinholeCamera.from_hfov(640, 480, 90.0)
    pts = np.array([[0.0, 0.0, 5.0], [10.0, 0.0, 10.0], [0.0, 0.0, -1.0], [20.0, 0, 10.0]])
    uv = cam.project(pts)
    np.testing.assert_allclose(uv[0], [319.5, 239.5])
    np.testing.assert_allclose(uv[1], [639.5, 239.5])
    assert np.all(np.isnan(uv[2]))
    np.testing.assert_array_equal(cam.in_view(pts), [True, True, False, False])
    np.testing.assert_array_equal(cam.in_view(pts, margin_px=1.0), [True, False, False, False])


def test_distorted_projection_matches_opencv_convention() -> None:
    cam = PinholeCamera(640, 480, 400.0, 400.0, 320.0, 240.0, dist_coeffs=[-0.2, 0.05, 0, 0, 0])
    assert cam.is_distorted
    uv = cam.project(np.array([[1.0, 1.0, 2.0]]))
    x = y = 0.5
    r2 = x * x + y * y
    k = 1 - 0.2 * r2 + 0.05 * r2 * r2
    np.testing.assert_allclose(uv[0], [320 + 400 * x * k, 240 + 400 * y * k], atol=1e-9)
    assert not PinholeCamera(64, 48, 40.0, 40.0, 32.0, 24.0, dist_coeffs=np.zeros(5)).is_distorted
    assert hash(cam) == hash(
        PinholeCamera(640, 480, 400.0, 400.0, 320.0, 240.0, dist_coeffs=(-0.2, 0.05, 0, 0, 0))
    )


@pytest.mark.parametrize(
    ("args", "field"),
    [
        ((0, 480, 400.0, 400.0, 320.0, 240.0), "width_px"),
        ((640, 480.5, 400.0, 400.0, 320.0, 240.0), "height_px"),
        ((640, 480, -1.0, 400.0, 320.0, 240.0), "fx_px"),
        ((640, 480, 400.0, float("nan"), 320.0, 240.0), "fy_px"),
        ((640, 480, 400.0, 400.0, 320.0, 240.0, [0.1, 0.2]), "dist_coeffs"),
    ],
)
def test_bad_intrinsics_are_refused(args: tuple, field: str) -> None:
    with pytest.raises(PerceptionError, match=field):
        PinholeCamera(*args)
    with pytest.raises(PerceptionError, match="hfov_deg"):
        PinholeCamera.from_hfov(640, 480, 180.0)


def test_downward_camera_mount() -> None:
    r = BODY_FROM_CAMERA_DOWN
    np.testing.assert_allclose(r.T @ r, np.eye(3))
    assert np.linalg.det(r) == pytest.approx(1.0)
    np.testing.assert_allclose(r @ [0, 0, 1], [0, 0, 1])  # optical axis = body down
    np.testing.assert_allclose(r @ [0, -1, 0], [1, 0, 0])  # image top = forward
    np.testing.assert_allclose(r @ [1, 0, 0], [0, 1, 0])  # image right = body right


def test_camera_pose_world_for_a_drone_heading_east() -> None:
    yaw = math.pi / 2
    world_from_body = np.eye(4)
    world_from_body[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]  # heading east
    world_from_body[:3, 3] = (5.0, 6.0, -20.0)
    wc = camera_pose_world(world_from_body)
    assert yaw == pytest.approx(math.atan2(world_from_body[1, 0], world_from_body[0, 0]))
    # A ground point 3 m east (ahead) of the drone is in the top half of the image.
    p_cam = np.linalg.inv(wc) @ [5.0, 9.0, 0.0, 1.0]
    uv = PinholeCamera.from_hfov(640, 480, 70.0).project(p_cam[None, :3])[0]
    assert uv[1] < 239.5
    assert uv[0] == pytest.approx(319.5)
    with pytest.raises(PerceptionError, match="world_from_body"):
        camera_pose_world(np.ones((4, 4)))
