"""AprilTag 36h11 detection and pose: cv2.aruco.ArucoDetector, then cv2.solvePnP.

The same code runs on sitl's rendered images and on a real companion computer's camera
frames. Steps:
1. ArucoDetector finds marker quads and decodes their ids, with sub-pixel corner
   refinement (CORNER_REFINE_SUBPIX; its window shrinks with the marker's cell size).
   Small tags (12-24 px) whose bits it could not read get a second look on a 2x
   upsampled crop (rescue.py).
2. edges.refine_corners moves those corners onto the four fitted outer edges (cornerSubPix
   alone leaves them 0.15-0.5 px inside the square: a range bias of up to 5 %). A tag
   whose edges cannot be refined (smaller than ~10 px, blurred away, cut by the image
   border) is dropped rather than reported with a biased pose.
3. solvePnP with SOLVEPNP_IPPE_SQUARE (the planar-square solver) gives the tag pose in
   the camera frame from the four refined, undistorted corners.
4. A detection whose corner reprojection error (RMS) exceeds
   `max_reprojection_error_px`, or whose tag centre is not in front of the lens, is
   dropped: a quad that does not fit a square tag is not reported with a wrong pose.

Frames: camera = OpenCV (x right, y down, z out of the lens); tag = x right of the marker
image, y to its top, z out of its face. `tag_size_m` is the black square's edge.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import dataclass

import cv2
import numpy as np

from droneswarm.perception._checks import finite_float, positive_float
from droneswarm.perception.camera import PinholeCamera
from droneswarm.perception.edges import distort_pixels, refine_corners_batch
from droneswarm.perception.errors import PerceptionError
from droneswarm.perception.rescue import rescue_small_tags

DICT_APRILTAG_36h11: int = cv2.aruco.DICT_APRILTAG_36h11
DEFAULT_MAX_REPROJECTION_ERROR_PX = 1.5
_KNOWN_DICTIONARIES = frozenset(
    int(getattr(cv2.aruco, name)) for name in dir(cv2.aruco) if name.startswith("DICT_")
)


@dataclass(frozen=True, eq=False)
class TagDetection:
    """One decoded tag and its pose in the camera frame.

    corners_px: (4,2) image corners of the black square, in the marker's own order
    (top-left, top-right, bottom-right, bottom-left of the marker image).
    position_cam_m: (3,) tag centre in the camera frame.
    rotation_cam_from_tag: (3,3) rotation tag frame -> camera frame.
    reprojection_error_px: RMS distance of the four corners from the fitted pose.
    """

    tag_id: int
    corners_px: np.ndarray
    position_cam_m: np.ndarray
    rotation_cam_from_tag: np.ndarray
    reprojection_error_px: float

    def __post_init__(self) -> None:
        for name in ("corners_px", "position_cam_m", "rotation_cam_from_tag"):
            value = np.array(getattr(self, name), dtype=np.float64)
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @property
    def range_m(self) -> float:
        """Distance from the lens to the tag centre."""
        return float(np.linalg.norm(self.position_cam_m))

    @property
    def camera_from_tag(self) -> np.ndarray:
        """(4,4) pose of the tag in the camera frame."""
        pose = np.eye(4)
        pose[:3, :3] = self.rotation_cam_from_tag
        pose[:3, 3] = self.position_cam_m
        return pose


@functools.lru_cache(maxsize=8)
def _detector(dictionary: int) -> cv2.aruco.ArucoDetector:
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    params.cornerRefinementMaxIterations = 50
    params.cornerRefinementMinAccuracy = 0.01
    # Sample each bit cell more densely, and ignore more of its blurred margin: this
    # decodes small (14-20 px) tags noticeably more often than the defaults (4, 0.13).
    params.perspectiveRemovePixelPerCell = 8
    params.perspectiveRemoveIgnoredMarginPerCell = 0.2
    return cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(dictionary), params)


def tag_object_points(tag_size_m: float) -> np.ndarray:
    """(4,3) tag-frame corners in the order SOLVEPNP_IPPE_SQUARE and aruco use."""
    h = 0.5 * tag_size_m
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


def _tag_sizes(tag_size_m: object) -> float | dict[int, float]:
    if isinstance(tag_size_m, Mapping):
        return {int(k): positive_float(f"tag_size_m[{k!r}]", v) for k, v in tag_size_m.items()}
    return positive_float("tag_size_m", tag_size_m)


def _gray_image(image: object, camera: PinholeCamera) -> np.ndarray:
    if not isinstance(image, np.ndarray):
        raise PerceptionError(f"image: expected a numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise PerceptionError(f"image: expected dtype uint8, got {image.dtype}")
    if image.ndim == 3 and image.shape[2] == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    elif image.ndim != 2:
        raise PerceptionError(f"image: expected shape (H, W) or (H, W, 3), got {image.shape}")
    if image.shape != (camera.height_px, camera.width_px):
        raise PerceptionError(
            f"image: shape {image.shape[:2]} does not match the camera "
            f"({camera.height_px}, {camera.width_px})"
        )
    return np.ascontiguousarray(image)


def detect_tags(
    image: np.ndarray,
    camera: PinholeCamera,
    tag_size_m: float | Mapping[int, float],
    *,
    dictionary: int = DICT_APRILTAG_36h11,
    max_reprojection_error_px: float = DEFAULT_MAX_REPROJECTION_ERROR_PX,
) -> list[TagDetection]:
    """Tags in `image` ((H,W) uint8 grey or (H,W,3) uint8 BGR), sorted by tag_id.

    tag_size_m: the black-square edge of every tag, or a mapping tag_id -> edge for a
    field of mixed sizes (tags whose id it lacks are not reported: no size, no range).
    """
    if not isinstance(camera, PinholeCamera):
        raise PerceptionError(f"camera: expected a PinholeCamera, got {type(camera).__name__}")
    gray = _gray_image(image, camera)
    sizes_m = _tag_sizes(tag_size_m)
    max_err = finite_float("max_reprojection_error_px", max_reprojection_error_px, min_value=0.0)
    if isinstance(dictionary, bool) or dictionary not in _KNOWN_DICTIONARIES:
        raise PerceptionError(f"dictionary: unknown aruco dictionary {dictionary!r}")
    detector = _detector(int(dictionary))
    corners_list, ids, rejected = detector.detectMarkers(gray)
    aruco_corners = np.asarray(corners_list, dtype=np.float64).reshape(-1, 4, 2)
    aruco_ids = np.zeros(0, dtype=int) if ids is None else np.asarray(ids, dtype=int).ravel()
    small_corners, small_ids = rescue_small_tags(
        gray, rejected, detector, aruco_corners.mean(axis=1)
    )
    aruco_corners = np.concatenate([aruco_corners, small_corners])
    aruco_ids = np.concatenate([aruco_ids, small_ids])
    if aruco_ids.size == 0:
        return []
    dist = camera.dist_array if camera.is_distorted else None
    refined, refined_ok = refine_corners_batch(gray, aruco_corners, camera.matrix, dist)
    out: list[TagDetection] = []
    for k, tag_id in enumerate(aruco_ids):
        size_m = sizes_m.get(int(tag_id)) if isinstance(sizes_m, dict) else sizes_m
        if size_m is None or not refined_ok[k]:
            continue  # unknown size; or aruco's own corners, biased inwards (edges.py)
        object_points = tag_object_points(size_m)
        detection = _pose(refined[k], camera, object_points, int(tag_id), max_err)
        if detection is not None:
            out.append(detection)
    out.sort(key=lambda d: (d.tag_id, float(d.corners_px[:, 0].mean())))
    return out


def _pose(
    ideal_px: np.ndarray,
    camera: PinholeCamera,
    object_points: np.ndarray,
    tag_id: int,
    max_err: float,
) -> TagDetection | None:
    """Pose from (4,2) refined, undistorted corners; None if it does not fit a square."""
    k = camera.matrix
    no_dist = np.zeros(5)
    ok, rvec, tvec = cv2.solvePnP(
        object_points, ideal_px, k, no_dist, flags=cv2.SOLVEPNP_IPPE_SQUARE
    )
    if not ok:
        return None
    position = np.asarray(tvec, dtype=np.float64).reshape(3)
    if not np.all(np.isfinite(position)) or position[2] <= 0.0:
        return None
    reproj, _ = cv2.projectPoints(object_points, rvec, tvec, k, no_dist)
    err = float(np.sqrt(np.mean(np.sum((reproj.reshape(4, 2) - ideal_px) ** 2, axis=1))))
    if err > max_err:
        return None
    rotation, _ = cv2.Rodrigues(rvec)
    corners_px = (
        ideal_px if not camera.is_distorted else distort_pixels(ideal_px, k, camera.dist_array)
    )
    return TagDetection(tag_id, corners_px, position, rotation, err)
