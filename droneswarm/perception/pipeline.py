"""Render -> detect, and detection -> body frame: the two steps sitl and drones share.

`detect_in_render` is sitl's "render" camera mode in one call: draw the view with
synth.render_view (noise from `rng`), run the real detector on it. Tags that are not
fully inside the image are still drawn (the cut part falls outside) and the detector
drops them, as a real camera would. `detection_in_body`
turns a camera-frame TagDetection into the body FRD position and std a TARGET_RELATIVE
message carries (MAV_FRAME_BODY_FRD), using the camera mount (BODY_FROM_CAMERA_DOWN by
default) and the noise model of noise.py.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from droneswarm.perception._checks import float_array, positive_float, rotation_matrix
from droneswarm.perception.camera import BODY_FROM_CAMERA_DOWN, PinholeCamera
from droneswarm.perception.detector import TagDetection, detect_tags
from droneswarm.perception.errors import PerceptionError
from droneswarm.perception.noise import (
    apparent_size_px,
    position_cov_m2,
    rendered_corner_std_px,
)
from droneswarm.perception.synth import TagPlacement, render_view


def detect_in_render(
    camera: PinholeCamera,
    world_from_camera: np.ndarray,
    tags: Sequence[TagPlacement],
    tag_size_m: float | Mapping[int, float],
    rng: np.random.Generator | None,
    *,
    pixel_noise_std: float = 2.0,
) -> list[TagDetection]:
    """Detections in the rendered view from (4,4) world_from_camera, sorted by tag_id.

    tag_size_m: as detect_tags (one edge for all tags, or tag_id -> edge).
    """
    image = render_view(camera, world_from_camera, tags, rng=rng, pixel_noise_std=pixel_noise_std)
    return detect_tags(image, camera, tag_size_m)


@dataclass(frozen=True, eq=False)
class BodyDetection:
    """A tag detection in body FRD: (3,) position_body_m, (3,) pos_std_body_m, (3,3) cov."""

    tag_id: int
    position_body_m: np.ndarray
    pos_std_body_m: np.ndarray
    cov_body_m2: np.ndarray


def camera_to_body(
    position_cam_m: np.ndarray,
    body_from_camera: np.ndarray = BODY_FROM_CAMERA_DOWN,
    camera_offset_body_m: np.ndarray | None = None,
) -> np.ndarray:
    """(3,) camera-frame point -> (3,) body FRD point: R_body_from_camera p + lever arm."""
    p = float_array("position_cam_m", position_cam_m, (3,))
    rot = rotation_matrix("body_from_camera", body_from_camera)
    offset = (
        np.zeros(3)
        if camera_offset_body_m is None
        else float_array("camera_offset_body_m", camera_offset_body_m, (3,))
    )
    return rot @ p + offset


def detection_in_body(
    detection: TagDetection,
    camera: PinholeCamera,
    tag_size_m: float,
    *,
    pixel_std_px: float | None = None,
    body_from_camera: np.ndarray = BODY_FROM_CAMERA_DOWN,
    camera_offset_body_m: np.ndarray | None = None,
) -> BodyDetection:
    """A camera-frame detection -> body FRD position, per-axis std and covariance.

    pixel_std_px: the corner noise of the camera (noise.py). None uses
    noise.rendered_corner_std_px at the tag's apparent size, which is right for
    render_view images; a real camera should pass its own measured value.
    """
    if not isinstance(detection, TagDetection):
        raise PerceptionError(f"detection: expected a TagDetection, got {type(detection).__name__}")
    size = positive_float("tag_size_m", tag_size_m)
    rot = rotation_matrix("body_from_camera", body_from_camera)
    position = camera_to_body(detection.position_cam_m, rot, camera_offset_body_m)
    if pixel_std_px is None:
        pixel_std_px = rendered_corner_std_px(
            apparent_size_px(detection.position_cam_m, camera, size)
        )
    cov_cam = position_cov_m2(detection.position_cam_m, camera, pixel_std_px, size)
    cov_body = rot @ cov_cam @ rot.T
    cov_body = 0.5 * (cov_body + cov_body.T)
    return BodyDetection(detection.tag_id, position, np.sqrt(np.diag(cov_body)), cov_body)
