"""AprilTag perception: camera model, synthetic views, detector, noise model, geometry.

A pure library on numpy and OpenCV (cv2.aruco, DICT_APRILTAG_36h11), shared by sitl's
"render" camera mode, the MAVLink adapters (detection -> local frame) and a real
companion computer. Modules, lowest first: camera (PinholeCamera, BODY_FROM_CAMERA_DOWN),
geometry (quaternions, body -> local with covariance, pose interpolation), synth
(render_view), edges + rescue (corner refinement, small-tag second look, used by the
detector), detector (detect_tags), noise (position_std_m), pipeline. Measured accuracy
and speed: `python tests/perception/accuracy_report.py`.
"""

from droneswarm.perception.camera import BODY_FROM_CAMERA_DOWN, PinholeCamera, camera_pose_world
from droneswarm.perception.detector import TagDetection, detect_tags
from droneswarm.perception.errors import PerceptionError
from droneswarm.perception.geometry import (
    body_to_local,
    interpolate_position,
    interpolate_yaw,
    matrix_to_quat_wxyz,
    quat_wxyz_to_matrix,
    yaw_matrix,
)
from droneswarm.perception.noise import (
    DEFAULT_PIXEL_STD_PX,
    apparent_size_px,
    position_cov_m2,
    position_std_m,
    rendered_corner_std_px,
)
from droneswarm.perception.pipeline import (
    BodyDetection,
    camera_to_body,
    detect_in_render,
    detection_in_body,
)
from droneswarm.perception.synth import TagPlacement, ground_tag_pose, render_view

__all__ = [
    "BODY_FROM_CAMERA_DOWN",
    "DEFAULT_PIXEL_STD_PX",
    "BodyDetection",
    "PerceptionError",
    "PinholeCamera",
    "TagDetection",
    "TagPlacement",
    "apparent_size_px",
    "body_to_local",
    "camera_pose_world",
    "camera_to_body",
    "detect_in_render",
    "detect_tags",
    "detection_in_body",
    "ground_tag_pose",
    "interpolate_position",
    "interpolate_yaw",
    "matrix_to_quat_wxyz",
    "position_cov_m2",
    "position_std_m",
    "quat_wxyz_to_matrix",
    "render_view",
    "rendered_corner_std_px",
    "yaw_matrix",
]
