"""pipeline: render -> detect -> body FRD -> local NED, the chain sitl and the adapters run."""

from __future__ import annotations

import math

import numpy as np
import pytest

from droneswarm.perception import (
    BODY_FROM_CAMERA_DOWN,
    PerceptionError,
    PinholeCamera,
    TagDetection,
    TagPlacement,
    body_to_local,
    camera_pose_world,
    camera_to_body,
    detect_in_render,
    detection_in_body,
    ground_tag_pose,
    matrix_to_quat_wxyz,
    yaw_matrix,
)

from .conftest import PoseFactory

CHI2_3DOF_999 = 16.27


def test_camera_to_body_hand_case() -> None:
    # 2 m right and 1 m up in the image, 10 m below: body = 1 m forward, 2 m right, 10 down.
    np.testing.assert_allclose(camera_to_body(np.array([2.0, -1.0, 10.0])), [1.0, 2.0, 10.0])
    lever = np.array([0.1, 0.0, 0.05])
    np.testing.assert_allclose(
        camera_to_body(np.array([0.0, 0.0, 10.0]), BODY_FROM_CAMERA_DOWN, lever), [0.1, 0, 10.05]
    )
    with pytest.raises(PerceptionError, match="body_from_camera"):
        camera_to_body(np.zeros(3), np.eye(3) * 2)


@pytest.mark.parametrize("local_yaw_offset_rad", [0.0, math.radians(25.0)])
def test_render_detect_body_local_recovers_the_tags(
    camera: PinholeCamera, drone_pose: PoseFactory, local_yaw_offset_rad: float
) -> None:
    """A drone at 15 m over 0.6 m tags sees them where they are, in its own local frame.

    A GPS-denied drone's local frame is the world turned by an unknown yaw about its
    start point: local = R_lw (world - start). Here R_lw is known, to check the frames.
    """
    rng = np.random.default_rng(3)
    tags = [
        TagPlacement(i, ground_tag_pose(2.5 * (i % 3) - 2.5, 3.0 * (i // 3) - 3.0, yaw_rad=i), 0.6)
        for i in range(9)
    ]
    start_world = np.array([-40.0, 12.0, 0.0])
    r_lw = yaw_matrix(local_yaw_offset_rad)
    seen = 0
    for _ in range(5):
        world_from_body = drone_pose(
            *rng.normal(0.0, 0.5, 2), 15.0, *rng.normal(0.0, 0.04, 2), rng.uniform(-3, 3)
        )
        dets = detect_in_render(camera, camera_pose_world(world_from_body), tags, 0.6, rng)
        assert [d.tag_id for d in dets] == sorted(d.tag_id for d in dets)
        q_local_from_body = matrix_to_quat_wxyz(r_lw @ world_from_body[:3, :3])
        drone_local = r_lw @ (world_from_body[:3, 3] - start_world)
        for det in dets:
            body = detection_in_body(det, camera, 0.6)
            assert body.tag_id == det.tag_id
            np.testing.assert_allclose(body.cov_body_m2, body.cov_body_m2.T)
            pos, cov = body_to_local(
                body.position_body_m,
                body.pos_std_body_m,
                q_local_from_body,
                drone_local,
                np.diag([1e-6, 1e-6, 1e-6]),
                0.0,
            )
            truth = r_lw @ (tags[det.tag_id].position_m - start_world)
            err = pos - truth
            assert float(err @ np.linalg.solve(cov, err)) < CHI2_3DOF_999, (det.tag_id, err)
            assert np.linalg.norm(err[:2]) < 0.1
            seen += 1
    assert seen >= 30


def test_detection_in_body_uses_the_size_aware_model(camera: PinholeCamera) -> None:
    det = TagDetection(4, np.zeros((4, 2)), np.array([0.0, 0.0, 20.0]), np.eye(3), 0.01)
    default = detection_in_body(det, camera, 0.6)
    explicit = detection_in_body(det, camera, 0.6, pixel_std_px=0.5)
    # Body axes are the camera's permuted: body x = -camera y, body y = camera x.
    assert default.pos_std_body_m[0] == pytest.approx(default.pos_std_body_m[1])
    assert default.pos_std_body_m[2] > default.pos_std_body_m[0]
    assert np.all(explicit.pos_std_body_m > default.pos_std_body_m)
    np.testing.assert_allclose(default.position_body_m, [0.0, 0.0, 20.0])
    with pytest.raises(PerceptionError, match="detection"):
        detection_in_body("det", camera, 0.6)  # type: ignore[arg-type]
